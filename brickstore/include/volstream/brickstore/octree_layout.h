// Geometry of the brick octree: levels, bricks per level, keys, parent/child.
// The formulas are the ones brickstore/FORMAT.md states (section "Geometry").
#pragma once

#include <array>
#include <compare>
#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <volstream/brickstore/volume.h>

namespace volstream::brickstore {

/// (level, i, j, k): brick i along x, j along y, k along z of level `level`.
struct BrickKey {
  std::uint32_t level = 0, i = 0, j = 0, k = 0;

  auto operator<=>(const BrickKey&) const = default;
  /// "L2(3,1,0)".
  std::string toString() const;
};

struct BrickKeyHash {
  std::size_t operator()(const BrickKey& key) const noexcept {
    std::uint64_t h = (std::uint64_t(key.level) << 60) ^ (std::uint64_t(key.k) << 40) ^
                      (std::uint64_t(key.j) << 20) ^ key.i;
    h ^= h >> 33;
    h *= 0xFF51AFD7ED558CCDull;
    return std::size_t(h ^ (h >> 33));
  }
};

/// Half-open integer box [lo, hi) in one level's voxel coordinates.
struct VoxelBox {
  std::array<std::uint64_t, 3> lo{}, hi{};
  std::uint64_t voxelCount() const { return (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]); }
  bool empty() const { return hi[0] <= lo[0] || hi[1] <= lo[1] || hi[2] <= lo[2]; }
};

/// Limits a valid layout respects (FORMAT.md "Limits").
inline constexpr std::uint32_t kMinBrickSize = 4;
inline constexpr std::uint32_t kMaxBrickSize = 256;
inline constexpr std::uint32_t kMaxApron = 8;
inline constexpr int kMaxLevels = 32;

/// The octree for a volume of `dims` cut into bricks of B^3 interior voxels with an
/// apron of A voxels. Level 0 is full resolution; level L+1 has ceil(d/2) voxels
/// per axis; a level has ceil(d_L / B) bricks per axis; the last level is the
/// first with one brick. Immutable, cheap to copy.
class OctreeLayout {
 public:
  /// Throws Error(kInvalidArgument) unless B is a power of two in
  /// [kMinBrickSize, kMaxBrickSize] and A <= min(kMaxApron, B/2); dims are validated.
  OctreeLayout(Dims dims, std::uint32_t brickSize, std::uint32_t apron);

  const Dims& dims() const { return levelDims_[0]; }
  std::uint32_t brickSize() const { return brickSize_; }
  std::uint32_t apron() const { return apron_; }
  /// Edge of a stored brick: B + 2A.
  std::uint32_t storedEdge() const { return brickSize_ + 2 * apron_; }
  std::uint64_t storedVoxels() const {
    return std::uint64_t(storedEdge()) * storedEdge() * storedEdge();
  }

  int levelCount() const { return int(levelDims_.size()); }
  const Dims& levelDims(int level) const { return levelDims_.at(std::size_t(level)); }
  const std::array<std::uint32_t, 3>& bricksPerAxis(int level) const {
    return bricks_.at(std::size_t(level));
  }
  std::uint64_t brickCount(int level) const;
  std::uint64_t totalBricks() const { return firstIndex_.back(); }

  bool contains(const BrickKey& key) const;
  /// Position of `key` in the dense brick index (levels in order, then k, j, i).
  std::uint64_t linearIndex(const BrickKey& key) const;
  BrickKey keyAt(std::uint64_t linearIndex) const;
  std::uint64_t firstIndexOfLevel(int level) const { return firstIndex_.at(std::size_t(level)); }
  /// firstIndexOfLevel of every level, then totalBricks().
  std::span<const std::uint64_t> levelStarts() const { return firstIndex_; }

  /// The parent (level + 1, i/2, j/2, k/2), or nullopt at the root.
  std::optional<BrickKey> parent(const BrickKey& key) const;
  /// The up to 8 children at level - 1 that exist; empty at level 0.
  std::vector<BrickKey> children(const BrickKey& key) const;
  /// Interior voxels of the brick in its level's coordinates, clipped to the level.
  VoxelBox interiorBox(const BrickKey& key) const;
  /// Level-0 voxels the brick's interior stands for: interiorBox scaled by 2^level,
  /// clipped to the volume.
  VoxelBox footprint(const BrickKey& key) const;

 private:
  std::uint32_t brickSize_, apron_;
  std::vector<Dims> levelDims_;
  std::vector<std::array<std::uint32_t, 3>> bricks_;
  std::vector<std::uint64_t> firstIndex_;  // levelCount()+1 prefix sums
};

}  // namespace volstream::brickstore
