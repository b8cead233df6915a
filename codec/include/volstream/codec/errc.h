// Error codes of the codec module.
#pragma once

#include <system_error>

namespace volstream::codec {

/// Why a codec call failed. Values are never renumbered.
enum class Errc : int {
  kTruncatedPayload = 1,    ///< payload shorter than its own header says
  kTrailingBytes = 2,       ///< payload longer than its content
  kBadPayloadHeader = 3,    ///< magic, reserved bits or a field out of range
  kSizeMismatch = 4,        ///< decoded size differs from the brick's
  kCorruptEntropy = 5,      ///< the entropy stage (zstd) rejected the stream
  kUnknownCodec = 6,        ///< no codec registered under that id
  kBadParameter = 7,        ///< unknown parameter name or value out of range
  kLimitExceeded = 8,       ///< decoding would allocate beyond the caller's limit
  kBadCodecState = 9,       ///< trained codec state (e.g. vq codebooks) is invalid
  kMissingCodecState = 10,  ///< a trainable codec was used before training / without its state
};

const std::error_category& errorCategory() noexcept;

inline std::error_code make_error_code(Errc e) noexcept {
  return {static_cast<int>(e), errorCategory()};
}

}  // namespace volstream::codec

template <>
struct std::is_error_code_enum<volstream::codec::Errc> : std::true_type {};
