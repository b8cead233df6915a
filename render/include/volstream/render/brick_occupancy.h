// Value ranges of sub-blocks of a brick, for empty-space skipping finer than
// the brick grid (course notes ch. 6 "Empty-Space Skipping": a min/max grid
// classified against the transfer function; ch. 50.2), and how fast the data
// varies inside each, for adaptive sampling (ch. 20). The renderer computes
// them once per uploaded brick and re-classifies them only when the transfer
// function changes; rays then leap every sub-block whose range is invisible
// and cross homogeneous ones in longer steps (adaptive_sampling.h).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <utility>
#include <vector>

#include <volstream/codec/voxel_type.h>

namespace volstream::render {

/// A brick of B interior voxels per axis split into `perAxis`^3 sub-blocks of
/// `edge` voxels.
struct SubBlockGrid {
  std::uint32_t edge = 1;
  std::uint32_t perAxis = 1;
  std::uint32_t count() const { return perAxis * perAxis * perAxis; }
  /// The visibility mask with every sub-block set.
  std::uint64_t all() const {
    return count() >= 64 ? ~std::uint64_t{0} : (std::uint64_t{1} << count()) - 1;
  }
};

/// 4^3 sub-blocks of B/4 voxels when B is a multiple of 4 (and >= 8), else 2^3
/// when B is even (and >= 4), else one: at most 64, so that one 64-bit mask
/// per brick says which are visible.
SubBlockGrid subBlockGrid(std::uint32_t brickSize);

/// For each sub-block s (x fastest), the [min, max] of the finite voxels that a
/// trilinear sample inside it can read: interior voxels [s*edge - 1, (s+1)*edge]
/// per axis (the apron supplies the outer ones), clamped to the stored brick.
/// A sub-block without finite voxels gets min > max (nothing to see: NaN
/// samples are skipped). `brick` holds storedEdge^3 voxels of `type`, x fastest.
void subBlockRanges(std::span<const std::byte> brick, codec::VoxelType type,
                    std::uint32_t storedEdge, std::uint32_t apron, const SubBlockGrid& grid,
                    std::vector<std::pair<float, float>>& out);

/// For each sub-block s (x fastest), a bound on how much a trilinear sample
/// inside it changes per unit of ray length, the unit being one voxel of the
/// brick's level along the smallest spacing: |w| with w_a = g_a * axisScale[a],
/// g_a the largest |difference| of neighbouring voxels along axis a among the
/// voxels subBlockRanges reads for s, and axisScale[a] = smallest spacing /
/// spacing[a] (a trilinear field's derivative along axis a lies between its
/// neighbour differences, so |d . grad| <= sum |d_a| g_a / spacing_a <= |w| /
/// smallest spacing for a unit direction d). +infinity when s reads a
/// non-finite voxel (a skipped sample must not stand for a longer step); 0 for
/// a constant sub-block.
void subBlockVariation(std::span<const std::byte> brick, codec::VoxelType type,
                       std::uint32_t storedEdge, std::uint32_t apron, const SubBlockGrid& grid,
                       const std::array<double, 3>& axisScale, std::vector<float>& out);

}  // namespace volstream::render
