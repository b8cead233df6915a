// A headless OpenGL 4.5 core context through EGL, without any window system:
// Mesa's surfaceless platform (llvmpipe on machines without a GPU) or the EGL
// device platform (NVIDIA), chosen automatically or by configuration.
#pragma once

#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace volstream::render {

enum class EglPlatform {
  /// A hardware EGL device if one is enumerated, else Mesa surfaceless, else
  /// any EGL device (a software one). The environment variable
  /// VOLSTREAM_EGL_PLATFORM (surfaceless|device) overrides kAuto.
  kAuto,
  kSurfaceless,  ///< EGL_PLATFORM_SURFACELESS_MESA
  kDevice,       ///< EGL_PLATFORM_DEVICE_EXT over EGL_EXT_device_enumeration
};

/// "auto", "surfaceless", "device".
std::string_view toString(EglPlatform platform);
std::optional<EglPlatform> parseEglPlatform(std::string_view s);

struct GlContextOptions {
  EglPlatform platform = EglPlatform::kAuto;
  /// With kDevice: the index among enumerated EGL devices; -1 picks the first
  /// hardware device (else the first device).
  int deviceIndex = -1;
  /// A debug context with KHR_debug output; messages of type error are
  /// collected (debugErrors()) and all messages logged at debug level.
  bool debug = false;
};

/// Owns an EGL display and an OpenGL 4.5 core context, current on the thread
/// that created it (a GL context belongs to one render thread). Not copyable.
class GlContext {
 public:
  /// Creates the context and makes it current. Throws Error(kNoDisplay) when no
  /// EGL display can be initialised and Error(kNoGl45) when no 4.5 core context
  /// can be created, each with one line saying what was tried. Logs the GL
  /// renderer string (spdlog, info).
  explicit GlContext(const GlContextOptions& options = {});
  ~GlContext();
  GlContext(const GlContext&) = delete;
  GlContext& operator=(const GlContext&) = delete;

  /// Makes the context current on the calling thread.
  void makeCurrent();

  /// GL_RENDERER, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)".
  const std::string& renderer() const;
  /// GL_VERSION.
  const std::string& version() const;
  /// How the display was obtained: "surfaceless" or "device 0".
  const std::string& platformDescription() const;
  bool debugEnabled() const;
  /// Error-type debug messages collected since the last takeDebugErrors().
  std::vector<std::string> takeDebugErrors();
  /// Total error-type debug messages so far.
  std::size_t debugErrorCount() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::render
