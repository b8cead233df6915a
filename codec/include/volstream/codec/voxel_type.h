// The voxel types volstream stores, shared by every module above codec/.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace volstream::codec {

/// Scalar voxel types. The numeric values are stored on disk (brickstore/FORMAT.md):
/// never renumber them.
enum class VoxelType : std::uint8_t { kU8 = 0, kU16 = 1, kI16 = 2, kF32 = 3 };

inline constexpr std::size_t bytesPerVoxel(VoxelType t) {
  switch (t) {
    case VoxelType::kU8: return 1;
    case VoxelType::kU16: return 2;
    case VoxelType::kI16: return 2;
    case VoxelType::kF32: return 4;
  }
  return 0;
}

/// "u8", "u16", "i16", "f32".
inline std::string_view toString(VoxelType t) {
  switch (t) {
    case VoxelType::kU8: return "u8";
    case VoxelType::kU16: return "u16";
    case VoxelType::kI16: return "i16";
    case VoxelType::kF32: return "f32";
  }
  return "?";
}

/// Parses "u8", "u16", "i16", "f32"; nullopt for anything else.
inline std::optional<VoxelType> parseVoxelType(std::string_view s) {
  if (s == "u8") return VoxelType::kU8;
  if (s == "u16") return VoxelType::kU16;
  if (s == "i16") return VoxelType::kI16;
  if (s == "f32") return VoxelType::kF32;
  return std::nullopt;
}

/// Maps a stored byte to a VoxelType; nullopt for values no version defines.
inline std::optional<VoxelType> voxelTypeFromByte(std::uint8_t b) {
  if (b <= 3) return static_cast<VoxelType>(b);
  return std::nullopt;
}

template <VoxelType T>
struct VoxelTraits;
template <>
struct VoxelTraits<VoxelType::kU8> {
  using type = std::uint8_t;
};
template <>
struct VoxelTraits<VoxelType::kU16> {
  using type = std::uint16_t;
};
template <>
struct VoxelTraits<VoxelType::kI16> {
  using type = std::int16_t;
};
template <>
struct VoxelTraits<VoxelType::kF32> {
  using type = float;
};

/// Calls f.template operator()<T>() with T the C++ type of `t`:
///   visitVoxelType(t, [&]<typename T>() { ... });
template <typename F>
decltype(auto) visitVoxelType(VoxelType t, F&& f) {
  switch (t) {
    case VoxelType::kU8: return f.template operator()<std::uint8_t>();
    case VoxelType::kU16: return f.template operator()<std::uint16_t>();
    case VoxelType::kI16: return f.template operator()<std::int16_t>();
    case VoxelType::kF32: break;
  }
  return f.template operator()<float>();
}

}  // namespace volstream::codec
