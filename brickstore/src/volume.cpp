#include <volstream/brickstore/volume.h>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {

std::string Dims::toString() const { return fmt::format("{}x{}x{}", x, y, z); }

void validateDims(const Dims& dims, const std::string& what) {
  if (dims.x == 0 || dims.y == 0 || dims.z == 0)
    throw Error(Errc::kInvalidArgument,
                fmt::format("{}: dimensions {} have a zero extent", what, dims.toString()));
  if (dims.x > kMaxAxisVoxels || dims.y > kMaxAxisVoxels || dims.z > kMaxAxisVoxels)
    throw Error(Errc::kDimensionsTooLarge,
                fmt::format("{}: dimensions {} exceed the limit of {} voxels per axis", what,
                            dims.toString(), kMaxAxisVoxels));
  // Each factor is <= 2^20, so the product cannot overflow 64 bits.
  if (dims.voxelCount() > kMaxTotalVoxels)
    throw Error(Errc::kDimensionsTooLarge,
                fmt::format("{}: dimensions {} exceed the limit of 2^46 voxels in total", what,
                            dims.toString()));
}

std::string VolumeDesc::toString() const {
  return fmt::format("{} {} spacing {}x{}x{} ({}: {})", dims.toString(), codec::toString(type),
                     spacing[0], spacing[1], spacing[2], format, source);
}

}  // namespace volstream::brickstore
