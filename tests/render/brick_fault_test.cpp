// A brick whose read fails (EIO through the store's file-access seam,
// tests/support/fault_injection.h) is drawn from its ancestor; the failure is
// counted and retried after a back-off, so a transient fault heals (issue 12).
#include <volstream/render/renderer.h>

#include <cerrno>
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "fault_injection.h"
#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using volstream::testing::FaultySource;
using volstream::testing::TestDir;
using namespace std::chrono_literals;

RenderSettings fullResolution() {
  RenderSettings s;
  s.width = s.height = 64;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  s.ertThreshold = 1.0;
  return s;
}

TEST(BrickFault, FailingReadDrawsTheAncestorAndARetryAfterTheBackOffHeals) {
  TestDir dir;
  const std::string path =
      testing::buildPhantomStore(dir, "head", "phantom:shepp-logan:48x48x48:u8", 16)->path();
  auto faulty = std::make_shared<FaultySource>(brickstore::openFileSource(path));
  auto store = brickstore::Store::open(faulty, codecs());
  const brickstore::BrickKey victim{0, 1, 1, 1};
  const auto* info = store->find(victim);
  ASSERT_FALSE(info->empty());
  const TransferFunction tf = *TransferFunctionPresets::builtin().find("shepp-logan");
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 8, 40, 25);

  RendererOptions small;
  small.gpuBudgetBytes = 4u << 20;  // every brick fits; a small atlas is quick to allocate
  Renderer healthy(glContext(),
                   testing::buildPhantomStore(dir, "copy", "phantom:shepp-logan:48x48x48:u8", 16),
                   codecs(), small);
  Frame want = healthy.render(camera, tf, fullResolution());
  for (int i = 0; i < 16 && want.stats.completeness < 1.0; ++i)
    want = healthy.render(camera, tf, fullResolution());
  ASSERT_EQ(want.stats.completeness, 1.0);

  faulty->failReads(info->payloadOffset, info->payloadSize, EIO);
  Renderer renderer(glContext(), store, codecs(), small);
  const auto failedAt = std::chrono::steady_clock::now();
  const Frame first = renderer.render(camera, tf, fullResolution());
  EXPECT_EQ(first.stats.loadErrors, 1u);
  EXPECT_EQ(first.stats.holes, 0u);
  EXPECT_LT(first.stats.completeness, 1.0);
  EXPECT_EQ(first.stats.bricksDrawnPerLevel.at(1), 1u);  // the parent stands in
  EXPECT_EQ(faulty->injected(), 1u);

  // The fault clears. Within the back-off the brick is not read again ...
  faulty->clear();
  const Frame second = renderer.render(camera, tf, fullResolution());
  if (std::chrono::steady_clock::now() - failedAt < 900ms) {
    EXPECT_EQ(second.stats.loadErrors, 0u);
    EXPECT_EQ(second.stats.totalLoadErrors, 1u);
    EXPECT_EQ(second.stats.bricksDrawnPerLevel.at(1), 1u);
  }
  // ... after it (1 s for a first failure), the next frame retries and draws it.
  std::this_thread::sleep_until(failedAt + 1100ms);
  Frame healed = renderer.render(camera, tf, fullResolution());
  for (int i = 0; i < 16 && healed.stats.completeness < 1.0; ++i)
    healed = renderer.render(camera, tf, fullResolution());
  EXPECT_EQ(healed.stats.completeness, 1.0);
  EXPECT_EQ(healed.stats.totalLoadErrors, 1u);
  EXPECT_EQ(healed.stats.holes, 0u);
  // The same image as a store that never failed (the brick sits in another
  // atlas slot: float rounding only, far below one 8-bit step).
  EXPECT_LT(compareImages(healed.image, want.image).maxError, 2e-3);
  expectNoGlErrors();
}

}  // namespace
}  // namespace volstream::render
