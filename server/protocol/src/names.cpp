// Wire spellings of the small enums.
#include <array>

#include <volstream/protocol/messages.h>

namespace volstream::protocol {
namespace {
constexpr std::array<std::string_view, kViewCount> kViews{"3d", "axial", "coronal", "sagittal"};
}  // namespace

std::string_view toString(ViewKind view) {
  const auto i = static_cast<std::size_t>(view);
  return i < kViews.size() ? kViews[i] : std::string_view("unknown");
}

std::optional<ViewKind> parseViewKind(std::string_view s) {
  for (std::size_t i = 0; i < kViews.size(); ++i) {
    if (kViews[i] == s) return static_cast<ViewKind>(i);
  }
  return std::nullopt;
}

std::string_view toString(Mode mode) {
  switch (mode) {
    case Mode::kDvr:
      return "dvr";
    case Mode::kMip:
      return "mip";
    case Mode::kIso:
      return "iso";
  }
  return "unknown";
}

std::string_view toString(FrameKind kind) {
  switch (kind) {
    case FrameKind::kInteraction:
      return "interaction";
    case FrameKind::kRefinement:
      return "refinement";
    case FrameKind::kFinal:
      return "final";
  }
  return "unknown";
}

std::string_view toString(Encoding encoding) {
  switch (encoding) {
    case Encoding::kJpeg:
      return "jpeg";
    case Encoding::kPng:
      return "png";
  }
  return "unknown";
}

}  // namespace volstream::protocol
