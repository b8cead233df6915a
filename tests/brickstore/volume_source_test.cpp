#include <volstream/brickstore/volume_source.h>

#include <gtest/gtest.h>

#include <volstream/brickstore/phantom.h>

#include "test_dir.h"

namespace volstream::brickstore {
namespace {

// Slab iteration over awkward sizes yields exactly the voxels of one whole read.
class SlabIteration : public ::testing::TestWithParam<Dims> {};

TEST_P(SlabIteration, ConcatenatedSlabsEqualAWholeRead) {
  const Dims dims = GetParam();
  auto source = makePhantomSource({PhantomKind::kMarschnerLobb, dims, VoxelType::kU16});
  const auto whole = testing::readWhole(*source);
  for (std::uint64_t budget : {std::uint64_t(1), source->desc().sliceBytes() * 3 + 1,
                               std::uint64_t(1) << 30}) {
    std::vector<std::byte> joined;
    std::uint64_t expectZ = 0;
    forEachSlab(*source, budget, [&](std::uint64_t z0, std::uint64_t count, auto bytes) {
      EXPECT_EQ(z0, expectZ);
      EXPECT_EQ(bytes.size(), count * source->desc().sliceBytes());
      expectZ += count;
      joined.insert(joined.end(), bytes.begin(), bytes.end());
    });
    EXPECT_EQ(expectZ, dims.z);
    EXPECT_EQ(joined, whole) << "budget " << budget;
  }
}

INSTANTIATE_TEST_SUITE_P(OddSizes, SlabIteration,
                         ::testing::Values(Dims{1, 1, 1}, Dims{1, 1, 17}, Dims{17, 1, 1},
                                           Dims{3, 5, 7}, Dims{33, 31, 29}),
                         [](const auto& info) { return info.param.toString(); });

TEST(SlabIteration, RandomOrderReadsMatchSequentialOnes) {
  auto source = makePhantomSource({PhantomKind::kSheppLogan, {20, 18, 16}, VoxelType::kU8});
  const auto whole = testing::readWhole(*source);
  const std::uint64_t slice = source->desc().sliceBytes();
  for (std::uint64_t z0 : {15u, 3u, 0u, 9u}) {
    std::vector<std::byte> part(slice * (16 - z0 > 4 ? 4 : 16 - z0));
    source->readSlab(z0, part.size() / slice, part);
    EXPECT_TRUE(std::equal(part.begin(), part.end(), whole.begin() + std::ptrdiff_t(z0 * slice)));
  }
}

}  // namespace
}  // namespace volstream::brickstore
