#include <volstream/codec/errc.h>

#include <string>

namespace volstream::codec {
namespace {

class Category final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.codec"; }
  std::string message(int value) const override {
    switch (static_cast<Errc>(value)) {
      case Errc::kTruncatedPayload: return "payload is truncated";
      case Errc::kTrailingBytes: return "payload has trailing bytes";
      case Errc::kBadPayloadHeader: return "payload header is invalid";
      case Errc::kSizeMismatch: return "decoded size does not match the brick";
      case Errc::kCorruptEntropy: return "entropy-coded stream is corrupt";
      case Errc::kUnknownCodec: return "unknown codec";
      case Errc::kBadParameter: return "bad codec parameter";
      case Errc::kLimitExceeded: return "decoding exceeds the allocation limit";
      case Errc::kBadCodecState: return "codec state is invalid";
      case Errc::kMissingCodecState: return "codec has no trained state";
    }
    return "unknown codec error";
  }
};

}  // namespace

const std::error_category& errorCategory() noexcept {
  static const Category category;
  return category;
}

}  // namespace volstream::codec
