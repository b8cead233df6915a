#include <volstream/brickstore/volume_stats.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include <gtest/gtest.h>

#include "brickstore_testing.h"

namespace volstream::brickstore {
namespace {

using testing::MemorySource;

TEST(VolumeStats, CountsNanAndInfSeparatelyFromFiniteValues) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  MemorySource<float> src({3, 2, 1}, VoxelType::kF32, {1.0f, nan, -inf, 3.0f, inf, 2.0f});
  VolumeStats s = computeVolumeStats(src);
  EXPECT_EQ(s.nanCount, 1u);
  EXPECT_EQ(s.infCount, 2u);
  EXPECT_EQ(s.finiteCount, 3u);
  EXPECT_EQ(s.min, 1.0);
  EXPECT_EQ(s.max, 3.0);
  EXPECT_DOUBLE_EQ(s.mean, 2.0);
  std::uint64_t histTotal = 0;
  for (auto c : s.histogram) histTotal += c;
  EXPECT_EQ(histTotal, 3u);
}

TEST(VolumeStats, AllNanVolumeHasNoFiniteRange) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  MemorySource<float> src({2, 1, 1}, VoxelType::kF32, {nan, nan});
  VolumeStats s = computeVolumeStats(src);
  EXPECT_EQ(s.nanCount, 2u);
  EXPECT_EQ(s.finiteCount, 0u);
  EXPECT_EQ(s.min, 0.0);
  EXPECT_EQ(s.max, 0.0);
}

TEST(VolumeStats, SignedIntegersUseTheirFullRange) {
  MemorySource<std::int16_t> src({4, 1, 1}, VoxelType::kI16, {-32768, -1, 0, 32767});
  VolumeStats s = computeVolumeStats(src);
  EXPECT_EQ(s.min, -32768.0);
  EXPECT_EQ(s.max, 32767.0);
  EXPECT_EQ(s.histogram.front(), 1u);
  EXPECT_EQ(s.histogram.back(), 1u);
}

TEST(VolumeStats, ResultIsIndependentOfTheSlabBudget) {
  std::vector<std::uint16_t> v(7 * 5 * 9);
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = std::uint16_t((i * 7919) % 4001);
  MemorySource<std::uint16_t> src({7, 5, 9}, VoxelType::kU16, v);
  VolumeStats a = computeVolumeStats(src, 1);
  VolumeStats b = computeVolumeStats(src, 1 << 20);
  EXPECT_EQ(a.min, b.min);
  EXPECT_EQ(a.max, b.max);
  EXPECT_DOUBLE_EQ(a.mean, b.mean);
  EXPECT_EQ(a.histogram, b.histogram);
}

TEST(VolumeStats, QuantilesComeFromTheHistogram) {
  std::vector<std::uint8_t> v(100);
  for (int i = 0; i < 100; ++i) v[std::size_t(i)] = i < 90 ? 0 : 255;
  MemorySource<std::uint8_t> src({100, 1, 1}, VoxelType::kU8, v);
  VolumeStats s = computeVolumeStats(src);
  EXPECT_LT(s.quantile(0.5), 5.0);
  EXPECT_GT(s.quantile(0.95), 250.0);
}

}  // namespace
}  // namespace volstream::brickstore
