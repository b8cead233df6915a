#include <volstream/brickstore/octree_layout.h>

#include <algorithm>
#include <bit>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/codec/check.h>

namespace volstream::brickstore {

std::string BrickKey::toString() const { return fmt::format("L{}({},{},{})", level, i, j, k); }

namespace {
std::uint64_t ceilDiv(std::uint64_t a, std::uint64_t b) { return (a + b - 1) / b; }
}  // namespace

OctreeLayout::OctreeLayout(Dims dims, std::uint32_t brickSize, std::uint32_t apron)
    : brickSize_(brickSize), apron_(apron) {
  validateDims(dims, "volume");
  if (brickSize < kMinBrickSize || brickSize > kMaxBrickSize || !std::has_single_bit(brickSize))
    throw Error(Errc::kInvalidArgument,
                fmt::format("brick size {} is not a power of two in {}..{}", brickSize,
                            kMinBrickSize, kMaxBrickSize));
  if (apron > kMaxApron || 2 * apron > brickSize)
    throw Error(Errc::kInvalidArgument,
                fmt::format("apron {} is out of range 0..{} (and at most half the brick size {})",
                            apron, kMaxApron, brickSize));
  Dims d = dims;
  firstIndex_.push_back(0);
  for (;;) {
    const std::array<std::uint32_t, 3> n{std::uint32_t(ceilDiv(d.x, brickSize)),
                                         std::uint32_t(ceilDiv(d.y, brickSize)),
                                         std::uint32_t(ceilDiv(d.z, brickSize))};
    levelDims_.push_back(d);
    bricks_.push_back(n);
    firstIndex_.push_back(firstIndex_.back() + std::uint64_t(n[0]) * n[1] * n[2]);
    if (n[0] == 1 && n[1] == 1 && n[2] == 1) break;
    d = {ceilDiv(d.x, 2), ceilDiv(d.y, 2), ceilDiv(d.z, 2)};
  }
  VS_CHECK_LE(levelCount(), kMaxLevels);
}

std::uint64_t OctreeLayout::brickCount(int level) const {
  const auto& n = bricksPerAxis(level);
  return std::uint64_t(n[0]) * n[1] * n[2];
}

bool OctreeLayout::contains(const BrickKey& key) const {
  if (key.level >= std::uint32_t(levelCount())) return false;
  const auto& n = bricks_[key.level];
  return key.i < n[0] && key.j < n[1] && key.k < n[2];
}

std::uint64_t OctreeLayout::linearIndex(const BrickKey& key) const {
  VS_DCHECK(contains(key));
  const auto& n = bricks_[key.level];
  return firstIndex_[key.level] + (std::uint64_t(key.k) * n[1] + key.j) * n[0] + key.i;
}

BrickKey OctreeLayout::keyAt(std::uint64_t linearIndex) const {
  VS_CHECK_LT(linearIndex, totalBricks());
  const auto it = std::upper_bound(firstIndex_.begin(), firstIndex_.end(), linearIndex);
  const auto level = std::uint32_t(it - firstIndex_.begin() - 1);
  const auto& n = bricks_[level];
  std::uint64_t r = linearIndex - firstIndex_[level];
  BrickKey key{level, 0, 0, 0};
  key.i = std::uint32_t(r % n[0]);
  r /= n[0];
  key.j = std::uint32_t(r % n[1]);
  key.k = std::uint32_t(r / n[1]);
  return key;
}

std::optional<BrickKey> OctreeLayout::parent(const BrickKey& key) const {
  if (int(key.level) + 1 >= levelCount()) return std::nullopt;
  return BrickKey{key.level + 1, key.i / 2, key.j / 2, key.k / 2};
}

std::vector<BrickKey> OctreeLayout::children(const BrickKey& key) const {
  std::vector<BrickKey> out;
  if (key.level == 0) return out;
  for (std::uint32_t dk = 0; dk < 2; ++dk)
    for (std::uint32_t dj = 0; dj < 2; ++dj)
      for (std::uint32_t di = 0; di < 2; ++di) {
        BrickKey c{key.level - 1, 2 * key.i + di, 2 * key.j + dj, 2 * key.k + dk};
        if (contains(c)) out.push_back(c);
      }
  return out;
}

VoxelBox OctreeLayout::interiorBox(const BrickKey& key) const {
  const Dims& d = levelDims(int(key.level));
  const std::array<std::uint64_t, 3> idx{key.i, key.j, key.k}, dim{d.x, d.y, d.z};
  VoxelBox box;
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = std::min(idx[a] * brickSize_, dim[a]);
    box.hi[a] = std::min((idx[a] + 1) * brickSize_, dim[a]);
  }
  return box;
}

VoxelBox OctreeLayout::footprint(const BrickKey& key) const {
  VoxelBox box = interiorBox(key);
  const Dims& d = dims();
  const std::array<std::uint64_t, 3> dim{d.x, d.y, d.z};
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = std::min(box.lo[a] << key.level, dim[a]);
    box.hi[a] = std::min(box.hi[a] << key.level, dim[a]);
  }
  return box;
}

}  // namespace volstream::brickstore
