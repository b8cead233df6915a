// A headless OpenGL 4.5 core context through EGL, without any window system:
// Mesa's surfaceless platform (llvmpipe on machines without a GPU) or the EGL
// device platform (NVIDIA), chosen automatically or by configuration.
#pragma once

#include <cstddef>
#include <cstdint>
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

/// What the GL implementation can hold, queried once when the context is
/// made. Requests above these are refused before anything is allocated.
struct GlLimits {
  int maxTextureSize = 0;    ///< GL_MAX_TEXTURE_SIZE: the edge of a 2D texture
  int max3dTextureSize = 0;  ///< GL_MAX_3D_TEXTURE_SIZE
  int maxViewportWidth = 0, maxViewportHeight = 0;        ///< GL_MAX_VIEWPORT_DIMS
  int maxFramebufferWidth = 0, maxFramebufferHeight = 0;  ///< GL_MAX_FRAMEBUFFER_WIDTH/HEIGHT
  /// The GPU's memory where the driver reports it (GL_NVX_gpu_memory_info's
  /// total available memory, else GL_ATI_meminfo's free texture memory when
  /// the context was made); for a software rasteriser (llvmpipe, softpipe)
  /// the host's total memory; else 0.
  std::uint64_t gpuMemoryBytes = 0;
  /// The extension gpuMemoryBytes came from; empty when unknown.
  std::string gpuMemorySource;

  /// The widest image the renderer can draw (its colour target is a 2D
  /// texture attached to a framebuffer and drawn through the viewport), and
  /// the name of the limit that binds (for messages).
  int maxImageWidth() const;
  int maxImageHeight() const;
  std::string_view imageLimitName(bool width) const;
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
  /// The implementation's limits (queried at creation).
  const GlLimits& limits() const;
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
