// Private: where UTF-8 validation fails (for the error message's byte offset).
#pragma once

#include <cstddef>
#include <string_view>

namespace volstream::protocol {

inline constexpr std::size_t kUtf8Valid = static_cast<std::size_t>(-1);

/// Offset of the first byte of the first ill-formed sequence, or kUtf8Valid.
std::size_t firstInvalidUtf8(std::string_view text) noexcept;

}  // namespace volstream::protocol
