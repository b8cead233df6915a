#include <volstream/brickstore/octree_layout.h>

#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {

TEST(OctreeLayout, HalvesEachLevelRoundingUpUntilOneBrick) {
  OctreeLayout l({301, 370, 316}, 32, 2);
  ASSERT_EQ(l.levelCount(), 5);
  EXPECT_EQ(l.levelDims(1), (Dims{151, 185, 158}));
  EXPECT_EQ(l.levelDims(4), (Dims{19, 24, 20}));
  EXPECT_EQ(l.bricksPerAxis(0), (std::array<std::uint32_t, 3>{10, 12, 10}));
  EXPECT_EQ(l.bricksPerAxis(4), (std::array<std::uint32_t, 3>{1, 1, 1}));
  EXPECT_EQ(l.storedEdge(), 36u);
}

TEST(OctreeLayout, ThinVolumesHaveOneBrickAcrossTheirThinAxes) {
  OctreeLayout l({1, 1, 70}, 8, 2);
  EXPECT_EQ(l.levelCount(), 5);  // 70 -> 35 -> 18 -> 9 -> 5
  EXPECT_EQ(l.levelDims(4), (Dims{1, 1, 5}));
  OctreeLayout single({1, 1, 1}, 32, 2);
  EXPECT_EQ(single.levelCount(), 1);
  EXPECT_EQ(single.totalBricks(), 1u);
}

TEST(OctreeLayout, LinearIndexAndKeyAreInverse) {
  OctreeLayout l({100, 37, 65}, 8, 1);
  for (std::uint64_t n = 0; n < l.totalBricks(); ++n) {
    const BrickKey k = l.keyAt(n);
    ASSERT_TRUE(l.contains(k));
    ASSERT_EQ(l.linearIndex(k), n);
  }
}

TEST(OctreeLayout, ChildrenCoverTheParentsFootprintExactly) {
  OctreeLayout l({100, 37, 65}, 8, 1);
  for (std::uint64_t n = l.firstIndexOfLevel(1); n < l.totalBricks(); ++n) {
    const BrickKey k = l.keyAt(n);
    const VoxelBox parent = l.footprint(k);
    std::uint64_t covered = 0;
    for (const BrickKey& c : l.children(k)) {
      EXPECT_EQ(l.parent(c), k);
      const VoxelBox cb = l.footprint(c);
      for (int a = 0; a < 3; ++a) {
        EXPECT_GE(cb.lo[a], parent.lo[a]);
        EXPECT_LE(cb.hi[a], parent.hi[a]);
      }
      covered += cb.voxelCount();
    }
    EXPECT_EQ(covered, parent.voxelCount()) << k.toString();
  }
  EXPECT_FALSE(l.parent(l.keyAt(l.totalBricks() - 1)));
}

TEST(OctreeLayout, RejectsBadBrickSizesAndAprons) {
  EXPECT_THROW(OctreeLayout({8, 8, 8}, 24, 2), Error);
  EXPECT_THROW(OctreeLayout({8, 8, 8}, 512, 2), Error);
  EXPECT_THROW(OctreeLayout({8, 8, 8}, 8, 5), Error);
  EXPECT_THROW(OctreeLayout({0, 8, 8}, 8, 2), Error);
}

}  // namespace
}  // namespace volstream::brickstore
