#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {

class Category final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.brickstore"; }
  std::string message(int value) const override {
    switch (static_cast<Errc>(value)) {
      case Errc::kIo: return "I/O error";
      case Errc::kTruncated: return "file is truncated";
      case Errc::kBadHeader: return "malformed header";
      case Errc::kUnsupportedType: return "unsupported data type";
      case Errc::kSizeMismatch: return "file size does not match dimensions and type";
      case Errc::kDimensionsTooLarge: return "dimensions too large";
      case Errc::kMissingSlice: return "slice missing from stack";
      case Errc::kNoFloatGrid: return "no float grid in OpenVDB file";
      case Errc::kInvalidArgument: return "invalid argument";
      case Errc::kUnknownFormat: return "unknown input format";
      case Errc::kCorruptCompression: return "corrupt compressed stream";
      case Errc::kInconsistentSlices: return "slices of the stack are inconsistent";
      case Errc::kBadMagic: return "not a volstream store (bad magic)";
      case Errc::kUnsupportedVersion: return "unsupported store version";
      case Errc::kChecksumMismatch: return "checksum mismatch";
      case Errc::kIndexOutOfRange: return "index entry out of range";
      case Errc::kCorruptStore: return "corrupt store";
      case Errc::kNoSuchBrick: return "no such brick";
      case Errc::kDecodeFailed: return "brick payload failed to decode";
      case Errc::kCancelled: return "cancelled";
    }
    return "unknown brickstore error";
  }
};

}  // namespace

const std::error_category& errorCategory() noexcept {
  static const Category category;
  return category;
}

}  // namespace volstream::brickstore
