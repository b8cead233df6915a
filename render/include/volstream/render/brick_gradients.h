// Pre-computed gradients of one brick (course notes ch. 5 "Gradient
// Estimation": central differences once per voxel instead of six extra
// samples per shaded sample): the unit gradient direction per stored voxel,
// 8-bit signed, for an RGBA8_SNORM atlas beside the voxel atlas. The shader
// interpolates the directions trilinearly and normalises again.
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include <volstream/codec/voxel_type.h>

namespace volstream::render {

/// out[4 * i + 0..2] = round(127 * g / |g|) for stored voxel i (x fastest),
/// g the central difference in world units (the neighbours along each axis,
/// clamped to the brick: one-sided on its outermost layer), scaled by
/// 1 / spacing; out[4 * i + 3] = 127 where |g| > 0, else 0 (and the
/// direction 0). A NaN neighbour gives a zero gradient.
void brickGradients(std::span<const std::byte> brick, codec::VoxelType type,
                    std::uint32_t storedEdge, const std::array<double, 3>& spacing,
                    std::vector<std::int8_t>& out);

}  // namespace volstream::render
