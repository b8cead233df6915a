// Multi-resolution selection on real stores: full resolution at tolerance 0,
// coarser as the tolerance grows, empty-space and frustum culling that never
// drop a visible brick, the brick cap.
#include <volstream/render/lod_selection.h>

#include <cmath>
#include <set>

#include <gtest/gtest.h>

#include <volstream/render/render_settings.h>

#include "render_testing.h"

namespace volstream::render {
namespace {

using brickstore::BrickKey;
using testing::buildPhantomStore;
using volstream::testing::TestDir;

struct Fixture {
  TestDir dir;
  std::shared_ptr<const brickstore::Store> store =
      buildPhantomStore(dir, "cloud", "phantom:cloud:64x64x64:u8", 8);
  TransferFunction tf =
      bindToStore(*TransferFunctionPresets::builtin().find("cloud"), store->header());
  CameraFrame view{orbitCamera(worldBox(store->header()), 0, 8), 64, 64};
};

// Every level-0 brick inside the frustum with a visible range must lie under a
// selected drawn node (culling never drops a visible brick).
void expectCoversVisibleBricks(const LodSelector& selector, const Selection& sel,
                               const TransferFunction& tf, const CameraFrame& view) {
  const auto& layout = selector.store().layout();
  std::set<BrickKey> drawn;
  for (const auto& n : sel.nodes)
    if (!n.empty) drawn.insert(n.key);
  const auto& nb = layout.bricksPerAxis(0);
  for (std::uint32_t k = 0; k < nb[2]; ++k)
    for (std::uint32_t j = 0; j < nb[1]; ++j)
      for (std::uint32_t i = 0; i < nb[0]; ++i) {
        const BrickKey key{0, i, j, k};
        const auto* info = selector.store().find(key);
        if (!tf.anyVisible(info->min, info->max) || !view.mayBeVisible(selector.nodeBox(key)))
          continue;
        bool covered = false;
        for (std::optional<BrickKey> a = key; a && !covered; a = layout.parent(*a))
          covered = drawn.count(*a) > 0;
        EXPECT_TRUE(covered) << key.toString() << " is visible but not drawn";
      }
}

TEST(LodSelector, ToleranceZeroSelectsLevelZero) {
  Fixture f;
  const LodSelector selector(*f.store);
  SelectionSettings s;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  const Selection sel = selector.select(f.view, f.tf, s);
  ASSERT_GT(sel.drawn, 0u);
  for (const auto& n : sel.nodes)
    if (!n.empty) {
      EXPECT_EQ(n.key.level, 0u) << n.key.toString();
    }
  EXPECT_GT(sel.culledEmpty, 0u);  // the cloud is sparse
  EXPECT_FALSE(sel.budgetLimited);
  expectCoversVisibleBricks(selector, sel, f.tf, f.view);
}

TEST(LodSelector, LargerToleranceSelectsFewerCoarserBricks) {
  Fixture f;
  const LodSelector selector(*f.store);
  std::size_t previous = SIZE_MAX;
  for (double tol : {0.0, 1.5, 3.0, 6.0, 100.0}) {
    SelectionSettings s;
    s.lodTolerancePx = tol;
    s.errorBudget = -1;
    const Selection sel = selector.select(f.view, f.tf, s);
    EXPECT_LE(sel.drawn, previous) << "tolerance " << tol;
    previous = sel.drawn;
    expectCoversVisibleBricks(selector, sel, f.tf, f.view);
  }
  EXPECT_EQ(previous, 1u);  // huge tolerance: the root alone
}

TEST(LodSelector, WithoutCullingCoversTheWholeFrustum) {
  Fixture f;
  const LodSelector selector(*f.store);
  SelectionSettings s;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  s.emptySpaceCulling = false;
  const Selection sel = selector.select(f.view, f.tf, s);
  EXPECT_EQ(sel.culledEmpty, 0u);
  EXPECT_EQ(sel.drawn, f.store->layout().brickCount(0));  // the whole volume is in view
}

TEST(LodSelector, RespectsTheBrickCap) {
  Fixture f;
  const LodSelector selector(*f.store);
  SelectionSettings s;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  s.maxBricks = 20;
  const Selection sel = selector.select(f.view, f.tf, s);
  EXPECT_LE(sel.drawn, 20u);
  EXPECT_TRUE(sel.budgetLimited);
  expectCoversVisibleBricks(selector, sel, f.tf, f.view);
}

// DESIGN.md's rule: refine while the footprint exceeds the tolerance OR the
// stored error exceeds the budget. At a tolerance that alone keeps the root,
// a budget refines exactly the nodes whose error is above it: every drawn node
// is within the budget or at level 0, a smaller budget draws more and finer
// nodes, and a budget above every error (or a negative one) changes nothing.
TEST(LodSelector, ErrorBudgetRefinesBricksWhoseStoredErrorExceedsItWhateverTheFootprint) {
  Fixture f;
  const LodSelector selector(*f.store);
  const auto& layout = f.store->layout();
  float maxError = 0;
  for (std::uint64_t n = 0; n < layout.totalBricks(); ++n) {
    const float e = f.store->info(n).maxError;
    ASSERT_FALSE(std::isnan(e)) << "the builder measures every brick's error";
    maxError = std::max(maxError, e);
  }
  ASSERT_GT(maxError, 0.0f);
  SelectionSettings s;
  s.lodTolerancePx = 1e6;  // the footprint alone keeps the root
  s.errorBudget = -1;
  EXPECT_EQ(selector.select(f.view, f.tf, s).drawn, 1u);
  s.errorBudget = double(maxError) * 2;
  EXPECT_EQ(selector.select(f.view, f.tf, s).drawn, 1u);
  std::size_t previous = 1;
  for (double fraction : {0.5, 0.25, 0.1, 0.0}) {
    s.errorBudget = double(maxError) * fraction;
    const Selection sel = selector.select(f.view, f.tf, s);
    for (const auto& n : sel.nodes)
      if (!n.empty) {
        const float e = f.store->find(n.key)->maxError;
        EXPECT_TRUE(n.key.level == 0 || double(e) <= s.errorBudget)
            << n.key.toString() << " error " << e << " budget " << s.errorBudget;
      }
    EXPECT_GE(sel.drawn, previous) << "budget " << s.errorBudget;
    previous = sel.drawn;
    expectCoversVisibleBricks(selector, sel, f.tf, f.view);
  }
  EXPECT_GT(previous, 1u);
}

// The footprint rule still refines where the error is within the budget.
TEST(LodSelector, FootprintRefinesEvenWithinTheErrorBudget) {
  Fixture f;
  const LodSelector selector(*f.store);
  SelectionSettings s;
  s.lodTolerancePx = 0;
  s.errorBudget = 1e9;  // every error within it
  const Selection sel = selector.select(f.view, f.tf, s);
  for (const auto& n : sel.nodes) {
    if (!n.empty) {
      EXPECT_EQ(n.key.level, 0u) << n.key.toString();
    }
  }
}

TEST(LodSelector, SubtreeRangeContainsEveryDescendant) {
  Fixture f;
  const LodSelector selector(*f.store);
  const auto& layout = f.store->layout();
  for (std::uint64_t n = 0; n < layout.totalBricks(); ++n) {
    const BrickKey key = layout.keyAt(n);
    const auto* info = f.store->find(key);
    for (std::optional<BrickKey> a = key; a; a = layout.parent(*a)) {
      const auto [lo, hi] = selector.subtreeRange(*a);
      ASSERT_LE(lo, info->min);
      ASSERT_GE(hi, info->max);
    }
  }
}

}  // namespace
}  // namespace volstream::render
