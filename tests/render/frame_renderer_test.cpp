// Many views through one GPU brick cache (DESIGN.md "Serving model"): views
// with their own transfer function, size and mode agree with separate
// renderers and do not re-classify every slot every frame; views and stores
// share resident bricks; the asynchronous RGBA8 read-back gives render()'s
// pixels; refinement without waiting for the disk converges; slice mode
// against the CPU reference.
#include <volstream/render/frame_renderer.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdlib>
#include <mutex>
#include <thread>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <volstream/render/errc.h>
#include <volstream/render/gpu_brick_cache.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>

#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::buildPhantomStore;
using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using volstream::testing::TestDir;
using namespace std::chrono_literals;

TransferFunction preset(const char* name) {
  return *TransferFunctionPresets::builtin().find(name);
}

RenderSettings settingsOf(int width, int height, RenderMode mode, double tolerance = 0) {
  RenderSettings s;
  s.width = width;
  s.height = height;
  s.mode = mode;
  s.lodTolerancePx = tolerance;
  s.errorBudget = -1;
  return s;
}

template <typename View>
Frame converge(View& view, const Camera& c, const TransferFunction& tf, const RenderSettings& s) {
  Frame f = view.render(c, tf, s);
  for (int i = 1; i < 64 && f.stats.completeness < 1.0; ++i) f = view.render(c, tf, s);
  return f;
}

// One view of the test: what it draws and its image from a Renderer of its own.
struct ViewSpec {
  Camera camera;
  TransferFunction tf;
  RenderSettings settings;
};

// Two (three) views of one store on one cache, with different transfer
// functions, sizes and modes, frames interleaved: the same images as separate
// Renderers, and once converged no slot is classified again.
TEST(FrameRenderer, InterleavedViewsMatchSeparateRenderersAndKeepTheirClassification) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "shepp", "phantom:shepp-logan:48x48x48:u8", 16);
  const Box3 box = worldBox(store->header());
  RenderSettings iso = settingsOf(80, 48, RenderMode::kIso);
  iso.isoValue = 60;
  const std::vector<ViewSpec> specs = {
      {orbitCamera(box, 1, 8, 40, 25), preset("shepp-logan"), settingsOf(64, 64, RenderMode::kDvr)},
      {orbitCamera(box, 3, 8, 40, -20), preset("grayscale"), iso},
      {orbitCamera(box, 5, 8, 40, 10), preset("cloud"), settingsOf(56, 72, RenderMode::kMip)},
  };
  std::vector<Image> separate;
  for (const ViewSpec& v : specs) {
    Renderer r(glContext(), store, codecs());
    separate.push_back(converge(r, v.camera, v.tf, v.settings).image);
  }

  GpuBrickCache cache(glContext(), codecs());
  const StoreId id = cache.addStore(store);
  EXPECT_EQ(cache.addStore(store), id);  // the same store again: the same id
  std::vector<std::unique_ptr<FrameRenderer>> views;
  for (std::size_t v = 0; v < specs.size(); ++v)
    views.push_back(std::make_unique<FrameRenderer>(cache, id));
  std::vector<FrameStats> last(specs.size());
  for (int round = 0; round < 4; ++round)
    for (std::size_t v = 0; v < specs.size(); ++v) {
      const Frame f = views[v]->render(specs[v].camera, specs[v].tf, specs[v].settings);
      last[v] = f.stats;
      if (round == 0) {
        // Sub-blocks are classified for DVR and iso (their own culling
        // functions); MIP samples everything.
        if (v < 2) {
          EXPECT_GT(f.stats.slotsClassified, 0u) << v;
        } else {
          EXPECT_EQ(f.stats.slotsClassified, 0u);
        }
      }
      if (round >= 2) {
        ASSERT_EQ(f.stats.completeness, 1.0) << v << ": " << f.stats.toString();
        // Another view's frame in between changed no slot and not this view's tf.
        EXPECT_EQ(f.stats.slotsClassified, 0u) << v << ": " << f.stats.toString();
        EXPECT_EQ(f.stats.uploads, 0u);
        const ImageDiff diff = compareImages(f.image, separate[v]);
        // Stated bounds: the bricks sit in other slots than in a renderer of
        // their own, so atlas coordinates round differently: DVR and MIP within
        // 1e-5 (the fragment/compute agreement bound); in iso mode that can move
        // a grazing hit between two samples (one silhouette pixel off by up to
        // a few levels), so there the bound is on the mean: 60 dB.
        if (specs[v].settings.mode == RenderMode::kIso) {
          EXPECT_GT(diff.psnr, 60.0) << v << ": " << diff.toString();
        } else {
          EXPECT_LT(diff.maxError, 1e-5) << v << ": " << diff.toString();
        }
        EXPECT_EQ(f.image.width, specs[v].settings.width);
        EXPECT_EQ(f.image.height, specs[v].settings.height);
      }
    }
  for (std::size_t v = 0; v < specs.size(); ++v)
    std::printf("  view %zu: %s\n", v, last[v].toString().c_str());
  EXPECT_GT(coverage(separate[0]), 0.1);
  EXPECT_GT(coverage(separate[1]), 0.1);
  EXPECT_EQ(cache.counters().atlases, 1u);
  views.clear();
  expectNoGlErrors();
}

// Two viewers of one store share its resident bricks: the second view's first
// frame finds every brick the first one loaded.
TEST(FrameRenderer, ViewsOfOneStoreShareResidentBricks) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "shepp", "phantom:shepp-logan:48x48x48:u8", 16);
  GpuBrickCache cache(glContext(), codecs());
  const StoreId id = cache.addStore(store);
  FrameRenderer first(cache, id), second(cache, id);
  const Camera camera = orbitCamera(worldBox(store->header()), 2, 8, 40, 25);
  const TransferFunction tf = preset("shepp-logan");
  const RenderSettings s = settingsOf(48, 48, RenderMode::kDvr);
  const Frame a = converge(first, camera, tf, s);
  ASSERT_EQ(a.stats.completeness, 1.0);
  const Frame b = second.render(camera, tf, s);
  EXPECT_EQ(b.stats.frame, 1u);
  EXPECT_GT(b.stats.hits, 0u);
  EXPECT_EQ(b.stats.misses, 0u);
  EXPECT_EQ(b.stats.uploads, 0u);
  EXPECT_EQ(b.stats.completeness, 1.0);
  EXPECT_LT(compareImages(a.image, b.image).maxError, 1e-6);
  expectNoGlErrors();
}

// Stores of one voxel type and brick shape share one atlas (keys carry the
// store): with room for both, the first store's bricks survive rendering the
// second. A store of another type re-partitions the budget.
TEST(FrameRenderer, StoresOfOneShapeShareOneAtlasAndTheBudget) {
  TestDir dir;
  auto head = buildPhantomStore(dir, "head", "phantom:shepp-logan:48x48x48:u8", 16);
  auto lobb = buildPhantomStore(dir, "lobb", "phantom:marschner-lobb:48x48x48:u8", 16);
  GpuCacheOptions options;
  options.gpuBudgetBytes = 8u << 20;
  GpuBrickCache cache(glContext(), codecs(), options);
  const StoreId a = cache.addStore(head), b = cache.addStore(lobb);
  EXPECT_NE(a, b);
  EXPECT_EQ(cache.counters().atlases, 1u);
  EXPECT_EQ(&cache.pageTable(a), &cache.pageTable(b));
  EXPECT_EQ(cache.slotCount(a), cache.slotCount(b));
  FrameRenderer viewA(cache, a), viewB(cache, b);
  const RenderSettings s = settingsOf(48, 48, RenderMode::kDvr);
  const TransferFunction tf = preset("grayscale");
  const Camera camA = orbitCamera(worldBox(head->header()), 0, 8, 40, 25);
  const Camera camB = orbitCamera(worldBox(lobb->header()), 1, 8, 40, 25);
  const Frame fa = converge(viewA, camA, tf, s);
  ASSERT_EQ(fa.stats.completeness, 1.0);
  const Frame fb = converge(viewB, camB, tf, s);
  ASSERT_EQ(fb.stats.completeness, 1.0);
  const Frame again = viewA.render(camA, tf, s);
  EXPECT_EQ(again.stats.uploads, 0u) << again.stats.toString();
  EXPECT_EQ(again.stats.completeness, 1.0);
  EXPECT_LT(compareImages(again.image, fa.image).maxError, 1e-6);
  // The same key of the two stores is two pages.
  const brickstore::BrickKey root{std::uint32_t(head->layout().levelCount() - 1), 0, 0, 0};
  EXPECT_TRUE(cache.pageTable(a).find(PageKey{a, root}));
  EXPECT_TRUE(cache.pageTable(a).find(PageKey{b, root}));
  EXPECT_NE(*cache.pageTable(a).find(PageKey{a, root}), *cache.pageTable(a).find(PageKey{b, root}));

  // A u16 store: a second atlas, each getting half the budget.
  auto wide = buildPhantomStore(dir, "wide", "phantom:marschner-lobb:32x32x32:u16", 16);
  const StoreId c = cache.addStore(wide);
  const GpuCacheCounters counters = cache.counters();
  EXPECT_EQ(counters.atlases, 2u);
  EXPECT_LE(counters.atlasBytes, options.gpuBudgetBytes);
  EXPECT_NE(&cache.pageTable(c), &cache.pageTable(a));
  FrameRenderer viewC(cache, c);
  const Camera camC = orbitCamera(worldBox(wide->header()), 2, 8, 40, 25);
  EXPECT_EQ(converge(viewC, camC, tf, s).stats.completeness, 1.0);
  // The re-created u8 atlas loads again and draws the same image (its slot grid
  // changed, so atlas coordinates round differently: a stated 1e-3, a quarter
  // of an 8-bit level).
  const Frame refilled = converge(viewA, camA, tf, s);
  EXPECT_LT(compareImages(refilled.image, fa.image).maxError, 1e-3);
  std::printf("  %s\n", cache.counters().toString().c_str());
  // A budget that cannot give each shape one brick is refused, changing nothing.
  GpuCacheOptions tiny;
  tiny.gpuBudgetBytes = 18 * 18 * 18 + 100;  // one u8 slot, not one u8 and one u16
  GpuBrickCache small(glContext(), codecs(), tiny);
  small.addStore(head);
  try {
    small.addStore(wide);
    ADD_FAILURE() << "a budget without room for a u16 brick accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kInvalidArgument);
  }
  EXPECT_EQ(small.storeCount(), 1u);
  EXPECT_EQ(small.counters().atlases, 1u);
  expectNoGlErrors();
}

// submit + collect: the pixels of render(), as RGBA8, rows top first.
TEST(FrameRenderer, SubmitAndCollectGiveRenderPixelsAsRgba8) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "shepp", "phantom:shepp-logan:48x48x48:u8", 16);
  GpuBrickCache cache(glContext(), codecs());
  const StoreId id = cache.addStore(store);
  for (RayCaster caster : {RayCaster::kFragment, RayCaster::kCompute}) {
    FrameRenderer view(cache, id, {caster, true});
    // Not symmetric top to bottom, and not a multiple of the work-group size.
    const Camera camera = orbitCamera(worldBox(store->header()), 1, 8, 40, 35);
    const TransferFunction tf = preset("shepp-logan");
    const RenderSettings s = settingsOf(70, 45, RenderMode::kDvr);
    const Frame f = converge(view, camera, tf, s);
    ASSERT_EQ(f.stats.completeness, 1.0);
    EXPECT_FALSE(view.inFlight());
    EXPECT_FALSE(view.collect(true));  // nothing in flight
    view.submit(camera, tf, s);
    EXPECT_TRUE(view.inFlight());
    std::optional<Frame8> frame;
    const auto start = std::chrono::steady_clock::now();
    while (!(frame = view.collect(false)) && std::chrono::steady_clock::now() - start < 20s)
      std::this_thread::sleep_for(1ms);
    ASSERT_TRUE(frame) << "collect(false) never returned the frame";
    EXPECT_FALSE(view.inFlight());
    ASSERT_EQ(frame->width, s.width);
    ASSERT_EQ(frame->height, s.height);
    ASSERT_EQ(frame->rgba.size(), std::size_t(s.width * s.height * 4));
    // Stated rounding: the GL converts to 8 bits rounding to nearest (Mesa:
    // ties to even), Image::toRgba8 with lround (ties away from zero): at most
    // one level apart, and equal almost everywhere.
    const std::vector<std::uint8_t> expected = f.image.toRgba8();
    int maxDiff = 0;
    std::size_t differing = 0;
    for (std::size_t i = 0; i < expected.size(); ++i) {
      const int d = std::abs(int(expected[i]) - int(frame->rgba[i]));
      maxDiff = std::max(maxDiff, d);
      differing += d != 0;
    }
    EXPECT_LE(maxDiff, 1);
    EXPECT_LE(differing, expected.size() / 1000);
    EXPECT_GT(frame->stats.readbackMs, 0.0);
    EXPECT_GE(frame->stats.ms, frame->stats.readbackMs);
    EXPECT_EQ(frame->stats.samples, f.stats.samples);
    EXPECT_EQ(frame->stats.completeness, 1.0);
    std::printf("  %s: rgba8 vs render(): max %d level, %zu of %zu channels differ; %s\n",
                caster == RayCaster::kCompute ? "compute" : "fragment", maxDiff, differing,
                expected.size(), frame->stats.toString().c_str());

    // A second submit discards the first (latest wins); collect(true) blocks.
    view.submit(camera, tf, s);
    RenderSettings other = s;
    other.width = 33;
    other.height = 21;
    view.submit(camera, tf, other);
    const std::optional<Frame8> latest = view.collect(true);
    ASSERT_TRUE(latest);
    EXPECT_EQ(latest->width, 33);
    EXPECT_EQ(latest->height, 21);
    EXPECT_FALSE(view.collect(false));
    // render() after a submit discards the frame in flight too.
    view.submit(camera, tf, s);
    EXPECT_EQ(view.render(camera, tf, other).image.width, 33);
    EXPECT_FALSE(view.inFlight());
  }
  expectNoGlErrors();
}

// Without waiting for the disk, repeated submit/collect refines to a complete
// frame: canRefine() says when bricks have arrived, and is false at the end.
TEST(FrameRenderer, AsynchronousRefinementConvergesAndCanRefineSaysWhen) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "big", "phantom:shepp-logan:64x64x64:u8", 8);
  GpuCacheOptions options;
  options.cpuCacheBytes = 64u << 20;
  options.loaderThreads = 2;
  GpuBrickCache cache(glContext(), codecs(), options);
  std::atomic<int> arrivals{0};
  cache.setBrickArrivedCallback([&] { ++arrivals; });
  const StoreId id = cache.addStore(store);
  FrameRenderer view(cache, id, {RayCaster::kFragment, /*waitForBricks=*/false});
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 6, 40, 20);
  const TransferFunction tf = preset("shepp-logan");
  const RenderSettings s = settingsOf(64, 64, RenderMode::kDvr);
  view.submit(camera, tf, s);
  std::optional<Frame8> f = view.collect(true);
  ASSERT_TRUE(f);
  EXPECT_LT(f->stats.completeness, 1.0);
  EXPECT_GT(f->stats.pendingBricks, 0u);
  EXPECT_EQ(f->stats.pendingBricks, f->stats.requested);
  EXPECT_EQ(f->stats.holes, 0u);
  int frames = 1, refinable = 0;
  const auto start = std::chrono::steady_clock::now();
  while (f->stats.completeness < 1.0 && std::chrono::steady_clock::now() - start < 30s) {
    // Incomplete: a refinement frame becomes worth drawing once bricks arrive.
    while (!view.canRefine() && std::chrono::steady_clock::now() - start < 30s)
      std::this_thread::sleep_for(1ms);
    ASSERT_TRUE(view.canRefine());
    ++refinable;
    view.submit(camera, tf, s);
    f = view.collect(true);
    ASSERT_TRUE(f);
    ASSERT_EQ(f->stats.holes, 0u);
    ++frames;
  }
  std::printf("  complete after %d frames (%d arrivals): %s\n", frames, arrivals.load(),
              f->stats.toString().c_str());
  ASSERT_EQ(f->stats.completeness, 1.0);
  EXPECT_EQ(f->stats.pendingBricks, 0u);
  EXPECT_FALSE(view.canRefine());
  EXPECT_GT(refinable, 0);
  EXPECT_GT(arrivals.load(), 0);
  EXPECT_GT(cache.counters().cpu.prefetchLoads, 0u);
  expectNoGlErrors();
}

// cancelLoads() drops this view's pending requests from the loaders' queue
// and leaves another view's.
TEST(FrameRenderer, CancelLoadsDropsPendingRequests) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "many", "phantom:shepp-logan:64x64x64:u8", 8);
  GpuCacheOptions options;
  options.cpuCacheBytes = 256u << 20;
  options.loaderThreads = 1;
  GpuBrickCache cache(glContext(), codecs(), options);
  // The callback runs on the loader thread: holding it there keeps every
  // request after the first pending, whatever the speed of the machine.
  std::mutex mutex;
  std::condition_variable changed;
  bool release = false;
  cache.setBrickArrivedCallback([&] {
    std::unique_lock lock(mutex);
    changed.wait_for(lock, 20s, [&] { return release; });
  });
  struct Releaser {  // before the cache joins its loader
    std::mutex& mutex;
    std::condition_variable& changed;
    bool& release;
    ~Releaser() {
      std::lock_guard lock(mutex);
      release = true;
      changed.notify_all();
    }
  } releaser{mutex, changed, release};
  const StoreId id = cache.addStore(store);
  FrameRenderer view(cache, id, {RayCaster::kFragment, /*waitForBricks=*/false});
  FrameRenderer other(cache, id, {RayCaster::kFragment, /*waitForBricks=*/false});
  const Box3 box = worldBox(store->header());
  const TransferFunction tf = preset("shepp-logan");
  const RenderSettings s = settingsOf(32, 32, RenderMode::kDvr);
  const Frame fo = other.render(orbitCamera(box, 4, 8, 40, 20), tf, s);
  view.submit(orbitCamera(box, 0, 8, 40, 20), tf, s);
  const std::optional<Frame8> f = view.collect(true);
  ASSERT_TRUE(f);
  ASSERT_GT(f->stats.requested, 10u);
  ASSERT_GT(fo.stats.requested, 10u);
  const brickstore::BrickCacheCounters before = cache.cpuCache(id)->counters();
  view.cancelLoads();
  const brickstore::BrickCacheCounters after = cache.cpuCache(id)->counters();
  std::printf("  before cancel: %s\n  after: %s\n", before.toString().c_str(),
              after.toString().c_str());
  EXPECT_EQ(after.cancelledPrefetches - before.cancelledPrefetches,
            before.pendingPrefetches - after.pendingPrefetches);
  // Every request of the view was pending (the loader is held after its first
  // load, which was the other view's).
  EXPECT_EQ(before.pendingPrefetches - after.pendingPrefetches, f->stats.requested);
  EXPECT_GT(after.pendingPrefetches, 0u);  // the other view's queue stays
  other.cancelLoads();
  EXPECT_EQ(cache.cpuCache(id)->counters().pendingPrefetches, 0u);
  expectNoGlErrors();
}

// The per-frame level range and stored error of what was drawn.
TEST(FrameRenderer, ReportsLevelsAndStoredErrorOfTheBricksDrawn) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:64x64x64:u8", 8);
  GpuBrickCache cache(glContext(), codecs());
  FrameRenderer view(cache, cache.addStore(store));
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 8, 40, 25);
  const TransferFunction tf = preset("grayscale");
  const Frame fine = converge(view, camera, tf, settingsOf(48, 48, RenderMode::kDvr, 0));
  EXPECT_EQ(fine.stats.finestLevelDrawn, 0);
  EXPECT_EQ(fine.stats.coarsestLevelDrawn, 0);
  const Frame coarse = converge(view, camera, tf, settingsOf(48, 48, RenderMode::kDvr, 100));
  EXPECT_EQ(coarse.stats.finestLevelDrawn, store->layout().levelCount() - 1);
  EXPECT_EQ(coarse.stats.coarsestLevelDrawn, store->layout().levelCount() - 1);
  // Level 0 stands for itself; the root's low-pass filtered voxels err.
  if (!std::isnan(fine.stats.maxStoredError)) {
    EXPECT_EQ(fine.stats.maxStoredError, 0.0f);
    EXPECT_GT(coarse.stats.maxStoredError, 0.0f);
  }
  EXPECT_NE(coarse.stats.toString().find("read-back"), std::string::npos);
  expectNoGlErrors();
}

// Slice mode against the reference: one trilinear sample per pixel on the
// plane through the target, coloured by the transfer function, opaque inside.
TEST(FrameRenderer, SliceMatchesReference) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:48x48x48:u16", 16);
  const ReferenceRenderer reference(*store, codecs());
  GpuBrickCache cache(glContext(), codecs());
  FrameRenderer view(cache, cache.addStore(store));
  // Opacity zero over the lower half: a slice shows those colours anyway.
  const TransferFunction tf =
      TransferFunction::fromPoints({{0, {0, 0, 1, 0}}, {0.5, {0, 1, 0, 0}}, {1, {1, 0.5, 0, 0.8}}});
  Camera axial;
  axial.projection = Projection::kOrthographic;
  axial.eye = {24, 24, 100};
  axial.target = {24, 24, 20.3};
  axial.up = {0, 1, 0};
  axial.orthoHeight = 60;  // wider than the volume: a transparent border
  Camera oblique = axial;
  oblique.eye = {-40, 70, 80};
  oblique.target = {25, 22, 23};
  oblique.up = {0, 0, 1};
  for (const Camera& camera : {axial, oblique}) {
    const RenderSettings s = settingsOf(64, 64, RenderMode::kSlice);
    const Frame gpu = converge(view, camera, tf, s);
    ReferenceSettings rs{64, 64, RenderMode::kSlice};
    const Image ref = reference.render(camera, tf, rs);
    const ImageDiff diff = compareImages(gpu.image, ref);
    std::printf("  slice %s: %s, %s\n", camera.toString().c_str(), diff.toString().c_str(),
                gpu.stats.toString().c_str());
    // Stated bound: 45 dB (the hardware's 8-bit trilinear weights on u16
    // texels against double precision).
    EXPECT_GT(diff.psnr, 45.0) << camera.toString();
    EXPECT_EQ(gpu.stats.completeness, 1.0);
    EXPECT_EQ(gpu.stats.samplesPerRay, 1.0);
    const double cover = coverage(ref, 0.5f);
    EXPECT_GT(cover, 0.2);
    EXPECT_LT(cover, 0.95);
    EXPECT_NEAR(coverage(gpu.image, 0.5f), cover, 0.01);
  }
  // The axial plane cuts one layer of 3 x 3 level-0 bricks.
  const Frame f = view.render(axial, tf, settingsOf(64, 64, RenderMode::kSlice));
  EXPECT_EQ(f.stats.bricksWanted, 9u);
  EXPECT_EQ(toString(RenderMode::kSlice), "slice");
  EXPECT_EQ(parseRenderMode("slice"), RenderMode::kSlice);
  expectNoGlErrors();
}

}  // namespace
}  // namespace volstream::render
