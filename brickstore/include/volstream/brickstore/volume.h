// What a volume is: dims, voxel type, spacing (DESIGN.md "Core concepts").
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>

#include <volstream/codec/voxel_type.h>

namespace volstream::brickstore {

using codec::VoxelType;

/// Largest extent accepted on one axis, and in total. A header claiming more is
/// rejected (Errc::kDimensionsTooLarge) before anything is allocated.
inline constexpr std::uint64_t kMaxAxisVoxels = std::uint64_t{1} << 20;
inline constexpr std::uint64_t kMaxTotalVoxels = std::uint64_t{1} << 46;

/// Extent of a volume in voxels; x varies fastest in memory, then y, then z.
struct Dims {
  std::uint64_t x = 0, y = 0, z = 0;

  std::uint64_t voxelCount() const { return x * y * z; }
  bool operator==(const Dims&) const = default;
  /// "301x370x316".
  std::string toString() const;
};

/// Throws Error(kInvalidArgument) for a zero extent and Error(kDimensionsTooLarge)
/// beyond the limits; `what` names the input in the message.
void validateDims(const Dims& dims, const std::string& what);

/// Everything known about a volume before its voxels are read.
struct VolumeDesc {
  Dims dims;
  VoxelType type = VoxelType::kU8;
  std::array<double, 3> spacing{1.0, 1.0, 1.0};  ///< voxel size per axis (e.g. mm)
  std::string source;  ///< path or phantom spec, used in messages
  std::string format;  ///< importer id: "raw", "nifti", "vdb", "image-stack", "phantom"
  /// Value of the space outside the data, when the format defines one (OpenVDB background).
  std::optional<double> background;

  std::uint64_t sliceVoxels() const { return dims.x * dims.y; }
  std::uint64_t sliceBytes() const { return sliceVoxels() * codec::bytesPerVoxel(type); }
  std::uint64_t totalBytes() const { return sliceBytes() * dims.z; }
  /// "301x370x316 u8 spacing 0.5x0.5x0.5 (nifti: ch2better.nii.gz)".
  std::string toString() const;
};

}  // namespace volstream::brickstore
