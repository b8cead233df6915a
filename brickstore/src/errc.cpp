#include <volstream/brickstore/errc.h>

#include <volstream/codec/errc.h>

namespace volstream::brickstore {
namespace {

class Category final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.brickstore"; }
  std::string message(int value) const override {
    switch (static_cast<Errc>(value)) {
      case Errc::kIo:
        return "I/O error";
      case Errc::kTruncated:
        return "file is truncated";
      case Errc::kBadHeader:
        return "malformed header";
      case Errc::kUnsupportedType:
        return "unsupported data type";
      case Errc::kSizeMismatch:
        return "file size does not match dimensions and type";
      case Errc::kDimensionsTooLarge:
        return "dimensions too large";
      case Errc::kMissingSlice:
        return "slice missing from stack";
      case Errc::kNoFloatGrid:
        return "no float grid in OpenVDB file";
      case Errc::kInvalidArgument:
        return "invalid argument";
      case Errc::kUnknownFormat:
        return "unknown input format";
      case Errc::kCorruptCompression:
        return "corrupt compressed stream";
      case Errc::kInconsistentSlices:
        return "slices of the stack are inconsistent";
      case Errc::kBadMagic:
        return "not a volstream store (bad magic)";
      case Errc::kUnsupportedVersion:
        return "unsupported store version";
      case Errc::kChecksumMismatch:
        return "checksum mismatch";
      case Errc::kIndexOutOfRange:
        return "index entry out of range";
      case Errc::kCorruptStore:
        return "corrupt store";
      case Errc::kNoSuchBrick:
        return "no such brick";
      case Errc::kDecodeFailed:
        return "brick payload failed to decode";
      case Errc::kCancelled:
        return "cancelled";
      case Errc::kNotFound:
        return "not found (HTTP 404)";
      case Errc::kAccessDenied:
        return "access denied (HTTP 401/403)";
      case Errc::kRangeRejected:
        return "range not satisfiable (HTTP 416): the object is shorter than when opened";
      case Errc::kSourceChanged:
        return "the store changed since it was opened (size or ETag differs)";
    }
    return "unknown brickstore error";
  }
};

class ConditionCategory final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.brickstore.condition"; }
  std::string message(int value) const override {
    switch (static_cast<Condition>(value)) {
      case Condition::kIoFailed:
        return "the bytes could not be read";
      case Condition::kCorruptData:
        return "the bytes read are corrupt";
      case Condition::kDecodeFailed:
        return "the codec rejected the payload";
    }
    return "unknown brickstore condition";
  }
  bool equivalent(const std::error_code& code, int condition) const noexcept override {
    const auto& cat = code.category();
    switch (static_cast<Condition>(condition)) {
      case Condition::kIoFailed:
        if (cat == std::system_category() || cat == std::generic_category())
          return code.value() != 0;
        return cat == errorCategory() &&
               (code.value() == int(Errc::kIo) || code.value() == int(Errc::kTruncated) ||
                code.value() == int(Errc::kNotFound) || code.value() == int(Errc::kAccessDenied) ||
                code.value() == int(Errc::kRangeRejected) ||
                code.value() == int(Errc::kSourceChanged));
      case Condition::kCorruptData:
        return cat == errorCategory() &&
               (code.value() == int(Errc::kChecksumMismatch) ||
                code.value() == int(Errc::kIndexOutOfRange) ||
                code.value() == int(Errc::kCorruptStore) || code.value() == int(Errc::kBadMagic));
      case Condition::kDecodeFailed:
        return cat == codec::errorCategory() ||
               (cat == errorCategory() && code.value() == int(Errc::kDecodeFailed));
    }
    return false;
  }
};

}  // namespace

const std::error_category& errorCategory() noexcept {
  static const Category category;
  return category;
}

const std::error_category& conditionCategory() noexcept {
  static const ConditionCategory category;
  return category;
}

Errc toErrc(const std::error_code& ec) noexcept {
  if (ec.category() == errorCategory()) return Errc(ec.value());
  if (ec == Condition::kDecodeFailed) return Errc::kDecodeFailed;
  if (ec == Condition::kIoFailed) return Errc::kIo;
  return Errc::kCorruptStore;
}

}  // namespace volstream::brickstore
