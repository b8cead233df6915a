// Sub-block value ranges (empty-space skipping inside bricks) against brute force.
#include <volstream/render/brick_occupancy.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <random>

#include <gtest/gtest.h>

namespace volstream::render {
namespace {

TEST(BrickOccupancy, GridHasAtMost64SubBlocks) {
  EXPECT_EQ(subBlockGrid(32).perAxis, 4u);
  EXPECT_EQ(subBlockGrid(32).edge, 8u);
  EXPECT_EQ(subBlockGrid(64).edge, 16u);
  EXPECT_EQ(subBlockGrid(16).edge, 4u);
  EXPECT_EQ(subBlockGrid(6).perAxis, 2u);
  EXPECT_EQ(subBlockGrid(5).perAxis, 1u);
  EXPECT_EQ(subBlockGrid(1).perAxis, 1u);
  for (std::uint32_t b = 1; b <= 128; ++b) {
    const SubBlockGrid g = subBlockGrid(b);
    EXPECT_EQ(g.edge * g.perAxis, b);
    EXPECT_LE(g.count(), 64u);
  }
}

// Every trilinear sample inside sub-block s reads voxels within s's range.
TEST(BrickOccupancy, RangesCoverEveryVoxelATrilinearSampleReads) {
  std::mt19937 rng(7);
  for (std::uint32_t apron : {1u, 2u}) {
    const std::uint32_t B = 16, E = B + 2 * apron;
    const SubBlockGrid grid = subBlockGrid(B);
    std::vector<float> voxels(std::size_t(E) * E * E);
    std::uniform_real_distribution<float> u(-5, 5);
    for (float& v : voxels) v = u(rng);
    voxels[5] = std::numeric_limits<float>::quiet_NaN();  // NaN never widens a range
    std::vector<std::byte> bytes(voxels.size() * 4);
    std::memcpy(bytes.data(), voxels.data(), bytes.size());
    std::vector<std::pair<float, float>> ranges;
    subBlockRanges(bytes, codec::VoxelType::kF32, E, apron, grid, ranges);
    ASSERT_EQ(ranges.size(), grid.count());
    std::uniform_real_distribution<double> pos(0, double(B));
    for (int trial = 0; trial < 20000; ++trial) {
      const double p[3] = {pos(rng), pos(rng), pos(rng)};  // interior coordinates
      std::uint32_t sub[3];
      std::int64_t lo[3];
      for (int a = 0; a < 3; ++a) {
        sub[a] = std::min(grid.perAxis - 1, std::uint32_t(p[a] / grid.edge));
        lo[a] = std::int64_t(std::floor(p[a] - 0.5)) + apron;  // stored index of the lower tap
      }
      const auto [mn, mx] = ranges[(sub[2] * grid.perAxis + sub[1]) * grid.perAxis + sub[0]];
      for (int dz = 0; dz < 2; ++dz)
        for (int dy = 0; dy < 2; ++dy)
          for (int dx = 0; dx < 2; ++dx) {
            const float v = voxels[std::size_t(((lo[2] + dz) * E + lo[1] + dy) * E + lo[0] + dx)];
            if (std::isnan(v)) continue;
            ASSERT_GE(v, mn);
            ASSERT_LE(v, mx);
          }
    }
  }
}

TEST(BrickOccupancy, AllNaNSubBlockIsEmptyAndIntegerTypesWork) {
  const std::uint32_t B = 8, A = 1, E = B + 2 * A;
  const SubBlockGrid grid = subBlockGrid(B);
  std::vector<float> nan(std::size_t(E) * E * E, std::numeric_limits<float>::quiet_NaN());
  std::vector<std::byte> bytes(nan.size() * 4);
  std::memcpy(bytes.data(), nan.data(), bytes.size());
  std::vector<std::pair<float, float>> ranges;
  subBlockRanges(bytes, codec::VoxelType::kF32, E, A, grid, ranges);
  for (const auto& [mn, mx] : ranges) EXPECT_GT(mn, mx);

  std::vector<std::int16_t> i16(std::size_t(E) * E * E, -300);
  i16[std::size_t((E - 1) * E * E + (E - 1) * E + E - 1)] = 1234;  // the far corner (apron)
  std::vector<std::byte> ib(i16.size() * 2);
  std::memcpy(ib.data(), i16.data(), ib.size());
  subBlockRanges(ib, codec::VoxelType::kI16, E, A, grid, ranges);
  const std::size_t last = grid.count() - 1;
  EXPECT_EQ(ranges[last].first, -300.0f);
  EXPECT_EQ(ranges[last].second, 1234.0f);  // the apron voxel a sample in the corner reads
  EXPECT_EQ(ranges[0].second, -300.0f);
}

}  // namespace
}  // namespace volstream::render
