// Error codes of the render module (EGL/GL context, shaders, cameras, transfer
// functions, renderer options).
#pragma once

#include <stdexcept>
#include <string>
#include <system_error>

namespace volstream::render {

/// Why a render operation failed. Values are never renumbered; each has a
/// distinct message (errorCategory().message(value)).
enum class Errc : int {
  kNoDisplay = 1,            ///< no EGL display could be opened or initialised
  kNoGl45 = 2,               ///< no OpenGL 4.5 core context could be created
  kShaderCompile = 3,        ///< a GLSL shader failed to compile or link
  kBadCamera = 4,            ///< camera with NaN/Inf, zero up, eye == target, bad fov
  kBadTransferFunction = 5,  ///< malformed transfer function (file or JSON)
  kUnknownPreset = 6,        ///< a transfer-function preset name that does not exist
  kInvalidArgument = 7,      ///< an option the caller gave is out of range
  kGlError = 8,              ///< the GL reported an error (debug output or glGetError)
  kImageMismatch = 9,        ///< two images compared have different sizes
  kOverLimit = 10,           ///< a size or budget the GL implementation or memory cannot hold
  kImageWrite = 11,          ///< an image could not be encoded or its file written
};

/// The category behind Errc; name() is "volstream.render".
const std::error_category& errorCategory() noexcept;

inline std::error_code make_error_code(Errc e) noexcept {
  return {static_cast<int>(e), errorCategory()};
}

/// The exception cold paths (context creation, shader compile, parsing) throw.
/// what() is one line naming the input and the problem.
class Error : public std::runtime_error {
 public:
  Error(Errc code, const std::string& message) : std::runtime_error(message), code_(code) {}
  Errc errc() const noexcept { return code_; }
  std::error_code code() const noexcept { return make_error_code(code_); }

 private:
  Errc code_;
};

}  // namespace volstream::render

template <>
struct std::is_error_code_enum<volstream::render::Errc> : std::true_type {};
