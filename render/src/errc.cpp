#include <volstream/render/errc.h>

namespace volstream::render {
namespace {

class Category final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.render"; }
  std::string message(int value) const override {
    switch (static_cast<Errc>(value)) {
      case Errc::kNoDisplay:
        return "no EGL display available";
      case Errc::kNoGl45:
        return "no OpenGL 4.5 core context available";
      case Errc::kShaderCompile:
        return "GLSL shader failed to compile or link";
      case Errc::kBadCamera:
        return "invalid camera";
      case Errc::kBadTransferFunction:
        return "invalid transfer function";
      case Errc::kUnknownPreset:
        return "unknown transfer-function preset";
      case Errc::kInvalidArgument:
        return "invalid argument";
      case Errc::kGlError:
        return "OpenGL error";
      case Errc::kImageMismatch:
        return "images differ in size";
      case Errc::kOverLimit:
        return "over a limit of the GL implementation or of memory";
      case Errc::kImageWrite:
        return "image could not be written";
    }
    return "unknown render error";
  }
};

}  // namespace

const std::error_category& errorCategory() noexcept {
  static const Category category;
  return category;
}

}  // namespace volstream::render
