// The GPU renderer against the CPU reference renderer (DESIGN.md "Accuracy is a
// first-class output"): images compared within stated tolerances on phantoms.
#include <volstream/render/renderer.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <thread>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <volstream/render/errc.h>
#include <volstream/render/reference_renderer.h>

#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::buildPhantomStore;
using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using testing::kSlotPlacementTolerance;
using testing::PhantomScene;
using testing::renderConverged;
using volstream::testing::TestDir;
using namespace std::chrono_literals;

constexpr int kSize = 96;

TransferFunction sheppTf() {
  return *TransferFunctionPresets::builtin().find("shepp-logan");
}

Camera obliqueCamera(const brickstore::Store& store) {
  return orbitCamera(worldBox(store.header()), 1, 8, 40, 25);
}

RenderSettings fullResolution(RenderMode mode = RenderMode::kDvr) {
  RenderSettings s;
  s.width = s.height = kSize;
  s.mode = mode;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  s.ertThreshold = 1.0;
  return s;
}

TEST(Renderer, MatchesReferenceAtFullResolution) {
  PhantomScene scene("phantom:shepp-logan:48x48x48:u8", 16);
  auto& [dir, store, renderer, reference] = scene;
  const TransferFunction tf = sheppTf();
  const Camera camera = obliqueCamera(*store);
  const Frame gpu = renderConverged(renderer, camera, tf, fullResolution());
  const Image ref = reference.render(camera, tf, {kSize, kSize});
  const ImageDiff diff = compareImages(gpu.image, ref);
  RecordProperty("psnr", fmt::format("{:.2f}", diff.psnr));
  std::printf("  GPU vs reference (shepp-logan 48^3 u8, brick 16, tolerance 0): %s, %s\n",
              diff.toString().c_str(), gpu.stats.toString().c_str());
  EXPECT_EQ(gpu.stats.completeness, 1.0);
  EXPECT_GT(coverage(ref), 0.1);
  // Stated threshold: 40 dB at the default step (half a voxel, ch. 20's
  // Nyquist rate) against the reference's quarter-voxel steps...
  EXPECT_GT(diff.psnr, 40.0);
  // ... and 50 dB when the GPU takes the reference's step too.
  RenderSettings fine = fullResolution();
  fine.stepFactor = 0.25;
  const ImageDiff fineDiff = compareImages(renderer.render(camera, tf, fine).image, ref);
  std::printf("  ... at quarter-voxel steps: %s\n", fineDiff.toString().c_str());
  EXPECT_GT(fineDiff.psnr, 50.0);
  expectNoGlErrors();
}

TEST(Renderer, MatchesReferenceForOrthographicAndInsideCameras) {
  PhantomScene scene("phantom:marschner-lobb:40x40x40:u16", 16);
  auto& [dir, store, renderer, reference] = scene;
  const TransferFunction tf = *TransferFunctionPresets::builtin().find("grayscale");
  Camera ortho;
  ortho.projection = Projection::kOrthographic;
  ortho.eye = {-30, 55, 70};
  ortho.target = {20, 20, 20};
  ortho.up = {0, 0, 1};
  ortho.orthoHeight = 70;
  Camera inside;  // eye inside the volume, looking at a corner
  inside.eye = {22, 18, 20};
  inside.target = {40, 40, 30};
  inside.up = {0, 0, 1};
  inside.fovYDegrees = 70;
  for (const Camera& camera : {ortho, inside}) {
    const Frame gpu = renderConverged(renderer, camera, tf, fullResolution());
    const ImageDiff diff = compareImages(gpu.image, reference.render(camera, tf, {kSize, kSize}));
    std::printf("  %s: %s\n", camera.toString().c_str(), diff.toString().c_str());
    EXPECT_GT(diff.psnr, 40.0) << camera.toString();
  }
  expectNoGlErrors();
}

// Every voxel type maps to its atlas format (u16 R16, i16 R16_SNORM, f32 R32F)
// with the same values the reference sees.
TEST(Renderer, MatchesReferenceForEveryVoxelType) {
  for (const char* type : {"u8", "u16", "i16", "f32"}) {
    TestDir dir;
    auto store =
        buildPhantomStore(dir, type, fmt::format("phantom:marschner-lobb:32x32x32:{}", type), 8);
    Renderer renderer(glContext(), store, codecs());
    const ReferenceRenderer reference(*store, codecs());
    const TransferFunction tf = *TransferFunctionPresets::builtin().find("grayscale");
    const Camera camera = obliqueCamera(*store);
    RenderSettings s = fullResolution();
    s.width = s.height = 48;
    const Frame gpu = renderConverged(renderer, camera, tf, s);
    const ImageDiff diff = compareImages(gpu.image, reference.render(camera, tf, {48, 48}));
    std::printf("  %s: %s\n", type, diff.toString().c_str());
    EXPECT_GT(diff.psnr, 40.0) << type;
  }
  expectNoGlErrors();
}

TEST(Renderer, MipMatchesReference) {
  PhantomScene scene("phantom:marschner-lobb:40x40x40:u8", 8);
  auto& [dir, store, renderer, reference] = scene;
  const TransferFunction tf =
      TransferFunction::fromPoints({{0, {0, 0, 0, 0}}, {1, {1, 0.8, 0.6, 1}}});
  const Camera camera = obliqueCamera(*store);
  const Frame gpu = renderConverged(renderer, camera, tf, fullResolution(RenderMode::kMip));
  ReferenceSettings rs{kSize, kSize, RenderMode::kMip};
  const ImageDiff diff = compareImages(gpu.image, reference.render(camera, tf, rs));
  std::printf("  MIP: %s\n", diff.toString().c_str());
  EXPECT_GT(diff.psnr, 40.0);
  expectNoGlErrors();
}

// Blinn-Phong with on-the-fly gradients (central differences half a voxel
// either side on both) and the first-hit iso-surface, against the reference.
TEST(Renderer, ShadedAndIsoMatchReference) {
  TestDir dir;
  const TransferFunction grayscale = *TransferFunctionPresets::builtin().find("grayscale");
  RenderSettings shaded = fullResolution();
  shaded.shading = true;
  ReferenceSettings shadedReference{kSize, kSize};
  shadedReference.shading = true;
  // The shaded GPU image of `store` under `options` against the shaded reference.
  auto shadedDiff = [&](const std::shared_ptr<const brickstore::Store>& store,
                        const RendererOptions& options, const Image& ref) {
    Renderer renderer(glContext(), store, codecs(), options);
    const Frame f = renderConverged(renderer, obliqueCamera(*store), grayscale, shaded);
    return std::pair{compareImages(f.image, ref), renderer.slotCount()};
  };
  RendererOptions pre;
  pre.precomputedGradients = true;
  {
    auto ml = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:64x64x64:u8", 16);
    const ReferenceRenderer reference(*ml, codecs());
    const Camera camera = obliqueCamera(*ml);
    const Image ref = reference.render(camera, grayscale, shadedReference);
    const auto [diff, slots] = shadedDiff(ml, {}, ref);
    const ImageDiff vsUnshaded =
        compareImages(ref, reference.render(camera, grayscale, ReferenceSettings{kSize, kSize}));
    std::printf("  shaded DVR: %s (shading changes the reference by %s)\n", diff.toString().c_str(),
                vsUnshaded.toString().c_str());
    EXPECT_GT(diff.psnr, 45.0);
    EXPECT_LT(vsUnshaded.psnr, 30.0);  // the shading is really there
    // Gradients pre-computed per brick (8-bit unit directions, interpolated).
    const auto [preDiff, preSlots] = shadedDiff(ml, pre, ref);
    std::printf("  shaded DVR, pre-computed gradients (u8: packed with the value): %s\n",
                preDiff.toString().c_str());
    EXPECT_GT(preDiff.psnr, 40.0);
    EXPECT_LT(preSlots, slots);  // 4 bytes per voxel
  }
  {
    // Other types keep their format and get a second, RGBA8_SNORM atlas.
    auto ml16 = buildPhantomStore(dir, "ml16", "phantom:marschner-lobb:64x64x64:u16", 16);
    const ReferenceRenderer reference(*ml16, codecs());
    const auto [diff, slots] =
        shadedDiff(ml16, pre, reference.render(obliqueCamera(*ml16), grayscale, shadedReference));
    std::printf("  shaded DVR, u16, pre-computed gradients in a second atlas: %s\n",
                diff.toString().c_str());
    EXPECT_GT(diff.psnr, 40.0);
  }
  auto head = buildPhantomStore(dir, "head", "phantom:shepp-logan:64x64x64:u8", 16);
  Renderer renderer(glContext(), head, codecs());
  const ReferenceRenderer reference(*head, codecs());
  const TransferFunction tf = sheppTf();
  const Camera camera = obliqueCamera(*head);
  RenderSettings iso = fullResolution(RenderMode::kIso);
  iso.isoValue = 60;
  ReferenceSettings risoSettings{kSize, kSize, RenderMode::kIso};
  risoSettings.isoValue = iso.isoValue;
  const Image riso = reference.render(camera, tf, risoSettings);
  const Frame giso = renderConverged(renderer, camera, tf, iso);
  const ImageDiff isoDiff = compareImages(giso.image, riso);
  RenderSettings isoNoSkip = iso;
  isoNoSkip.emptySpaceSkipping = false;
  const Frame gisoAll = renderConverged(renderer, camera, tf, isoNoSkip);
  const ImageDiff skipDiff = compareImages(giso.image, gisoAll.image);
  std::printf("  iso %.1f: %s; skipping below the iso value: %.1f -> %.1f samples/ray, %s\n",
              iso.isoValue, isoDiff.toString().c_str(), gisoAll.stats.samplesPerRay,
              giso.stats.samplesPerRay, skipDiff.toString().c_str());
  EXPECT_GT(coverage(riso), 0.1);
  // A silhouette pixel whose ray just misses (or just hits) the surface
  // between two samples differs whole; the bound is on the mean.
  EXPECT_GT(isoDiff.psnr, 40.0);
  // Leaping moves samples by float rounding only (t + k h against k
  // additions of h), which can move a grazing hit: a tolerance, not zero.
  EXPECT_GT(skipDiff.psnr, 60.0);
  EXPECT_LT(giso.stats.samplesPerRay, 0.5 * gisoAll.stats.samplesPerRay);
  // Without an iso value and a transfer function visible nowhere: one error, both renderers.
  const TransferFunction clear = TransferFunction::fromPoints({{0, {1, 1, 1, 0}}});
  RenderSettings noIso = iso;
  noIso.isoValue = std::numeric_limits<double>::quiet_NaN();
  ReferenceSettings noIsoRef{16, 16, RenderMode::kIso};
  for (auto draw : std::initializer_list<std::function<void()>>{
           [&] { renderer.render(camera, clear, noIso); },
           [&] { reference.render(camera, clear, noIsoRef); }}) {
    try {
      draw();
      ADD_FAILURE() << "a transparent transfer function gave an iso value";
    } catch (const Error& e) {
      EXPECT_EQ(e.code(), make_error_code(Errc::kInvalidArgument));
      EXPECT_NE(std::string(e.what()).find("iso value"), std::string::npos) << e.what();
    }
  }
  expectNoGlErrors();
}

// The fragment and compute entry points run the same ray caster.
TEST(Renderer, ComputeAndFragmentCastersAgree) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "shepp", "phantom:shepp-logan:48x48x48:u8", 16);
  RendererOptions computeOptions;
  computeOptions.caster = RayCaster::kCompute;
  Renderer fragment(glContext(), store, codecs());
  Renderer compute(glContext(), store, codecs(), computeOptions);
  const TransferFunction tf = sheppTf();
  const Camera camera = obliqueCamera(*store);
  for (bool shading : {false, true}) {
    RenderSettings s = fullResolution();
    s.width = 83;  // not a multiple of the 8x8 work groups
    s.height = 61;
    s.shading = shading;
    const Frame a = renderConverged(fragment, camera, tf, s);
    const Frame b = renderConverged(compute, camera, tf, s);
    const ImageDiff diff = compareImages(a.image, b.image);
    std::printf("  fragment vs compute%s: %s\n", shading ? " (shaded)" : "",
                diff.toString().c_str());
    EXPECT_LT(diff.maxError, 1e-5);
    EXPECT_EQ(a.stats.samples, b.stats.samples);
    EXPECT_GT(coverage(a.image), 0.1);
  }
  expectNoGlErrors();
}

// Coarser levels cost accuracy: against the reference the error never shrinks
// as the tolerance grows, and fewer bricks are drawn.
TEST(Renderer, ErrorGrowsWithLodTolerance) {
  PhantomScene scene("phantom:marschner-lobb:64x64x64:u8", 8);
  auto& [dir, store, renderer, reference] = scene;
  const TransferFunction tf = *TransferFunctionPresets::builtin().find("grayscale");
  const Camera camera = obliqueCamera(*store);
  constexpr int kSmall = 64;
  const Image ref = reference.render(camera, tf, {kSmall, kSmall});
  double previousRmse = -1;
  std::uint32_t previousBricks = ~0u;
  for (double tol : {0.0, 1.5, 3.0, 6.0, 12.0}) {
    RenderSettings s = fullResolution();
    s.width = s.height = kSmall;
    s.lodTolerancePx = tol;
    const Frame f = renderConverged(renderer, camera, tf, s);
    const ImageDiff diff = compareImages(f.image, ref);
    std::printf("  tolerance %4.1f px: %s, %u bricks\n", tol, diff.toString().c_str(),
                f.stats.bricksDrawn);
    EXPECT_GE(diff.rmse, previousRmse * 0.999)
        << "tolerance " << tol;  // 0.1% slack for float noise
    EXPECT_LE(f.stats.bricksDrawn, previousBricks);
    previousRmse = diff.rmse;
    previousBricks = f.stats.bricksDrawn;
  }
  EXPECT_EQ(previousBricks, 1u);
  expectNoGlErrors();
}

// The same data as one brick and as 216 bricks, with rays lying exactly in
// brick boundary planes (orthographic pixel rows and columns on multiples of 8)
// and a perspective eye on two boundary planes: aprons make them agree.
TEST(Renderer, OneBrickAndManyBricksAgreeOnBoundaryPlanes) {
  TestDir dir;
  const std::string spec = "phantom:shepp-logan:48x48x48:u8";
  auto one = buildPhantomStore(dir, "one", spec, 64);
  auto many = buildPhantomStore(dir, "many", spec, 8);
  ASSERT_EQ(one->layout().totalBricks(), 1u);
  ASSERT_EQ(many->layout().brickCount(0), 216u);
  Renderer rOne(glContext(), one, codecs());
  Renderer rMany(glContext(), many, codecs());
  const TransferFunction tf = sheppTf();
  Camera grazing;
  grazing.projection = Projection::kOrthographic;
  grazing.eye = {-10, 24.5, 24.5};  // pixel centres at integer y and z
  grazing.target = {48, 24.5, 24.5};
  grazing.up = {0, 0, 1};
  grazing.orthoHeight = 48;
  Camera onPlanes;
  onPlanes.eye = {16, -40, 16};
  onPlanes.target = {16, 24, 16};
  onPlanes.up = {0, 0, 1};
  onPlanes.fovYDegrees = 50;
  Camera inside = onPlanes;  // inside the volume, eye on three planes
  inside.eye = {24, 8, 24};
  for (const Camera& camera : {grazing, onPlanes, inside}) {
    // Fine steps: what remains of the difference is the per-brick restart of
    // the sampling (it shrinks with the step: 50 dB at 1/4 voxel, 62 at 1/8).
    RenderSettings s = fullResolution();
    s.width = s.height = 48;
    s.stepFactor = 1.0 / 16.0;
    const Frame a = renderConverged(rOne, camera, tf, s);
    const Frame b = renderConverged(rMany, camera, tf, s);
    const ImageDiff diff = compareImages(a.image, b.image);
    std::printf("  one vs many bricks, %s: %s\n", camera.toString().c_str(),
                diff.toString().c_str());
    // Stated tolerance; a missing or wrong apron shows as errors of tens of levels.
    EXPECT_GT(diff.psnr, 60.0) << camera.toString();
    EXPECT_LT(diff.maxError, 2.0 / 255.0) << camera.toString();
    EXPECT_GT(coverage(a.image), 0.05);
  }
  expectNoGlErrors();
}

// Level-0 data 8x the GPU budget: an orbit never has holes and never exceeds the
// budget; a static close view converges to the image of an unlimited cache.
TEST(Renderer, OutOfCoreRendersWithoutHolesAndConverges) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "big", "phantom:shepp-logan:96x96x96:u8", 16);
  const std::uint64_t level0Bytes = store->header().dims.voxelCount();
  RendererOptions small;
  small.gpuBudgetBytes = level0Bytes / 8;
  small.uploadBytesPerFrame = 1;  // one brick per frame: convergence takes frames
  Renderer renderer(glContext(), store, codecs(), small);
  ASSERT_LE(renderer.atlasBytes(), small.gpuBudgetBytes);
  ASSERT_GE(level0Bytes, 8 * renderer.atlasBytes());
  const ReferenceRenderer reference(*store, codecs());
  const TransferFunction tf = sheppTf();
  RenderSettings s = fullResolution();
  s.width = s.height = 64;
  s.stepFactor = 0.25;  // the close view below resolves fine detail
  for (int view = 0; view < 6; ++view) {
    const Camera camera = orbitCamera(worldBox(store->header()), view, 6, 40, 20);
    const Frame f = renderer.render(camera, tf, s);
    const Image ref = reference.render(camera, tf, {64, 64});
    EXPECT_EQ(f.stats.holes, 0u);
    EXPECT_LE(f.stats.residentSlots, renderer.slotCount());
    // No holes: every pixel the reference covers is covered (coarse or not).
    std::size_t uncovered = 0;
    for (int y = 0; y < 64; ++y)
      for (int x = 0; x < 64; ++x)
        if (ref.pixel(x, y)[3] > 0.05f && f.image.pixel(x, y)[3] < 0.01f) ++uncovered;
    EXPECT_EQ(uncovered, 0u) << "view " << view << ": " << f.stats.toString();
  }
  // A close static view whose bricks fit the cache.
  Camera close;
  close.projection = Projection::kOrthographic;
  close.eye = {40, 40, 140};
  close.target = {40, 40, 0};
  close.up = {0, 1, 0};
  close.orthoHeight = 12;
  Frame f = renderer.render(close, tf, s);
  EXPECT_LT(f.stats.completeness, 1.0);
  int frames = 1;
  for (; frames < 100 && f.stats.completeness < 1.0; ++frames) {
    f = renderer.render(close, tf, s);
    ASSERT_EQ(f.stats.holes, 0u);
  }
  std::printf("  converged after %d frames: %s\n", frames, f.stats.toString().c_str());
  ASSERT_EQ(f.stats.completeness, 1.0);
  EXPECT_FALSE(f.stats.budgetLimited);
  Renderer unlimited(glContext(), store, codecs());
  const Frame full = renderConverged(unlimited, close, tf, s);
  EXPECT_LT(compareImages(f.image, full.image).maxError, kSlotPlacementTolerance);
  EXPECT_GT(compareImages(f.image, reference.render(close, tf, {64, 64})).psnr, 40.0);
  expectNoGlErrors();
}

// With a CPU cache (smaller than the view) and loader threads, a frame that
// does not wait for the disk draws ancestors until the loaders deliver; the
// view converges to the same image as synchronous loading (the loaders' order
// puts bricks in other slots: kSlotPlacementTolerance).
TEST(Renderer, AsynchronousLoadingConvergesWithoutHoles) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "big", "phantom:shepp-logan:96x96x96:u8", 16);
  const std::uint64_t level0Bytes = store->header().dims.voxelCount();
  RendererOptions async;
  async.gpuBudgetBytes = 2 * level0Bytes;  // full resolution: many bricks to wait for
  async.cpuCacheBytes = level0Bytes / 4;   // fewer than the view wants at once
  async.loaderThreads = 2;
  async.waitForBricks = false;
  Renderer renderer(glContext(), store, codecs(), async);
  const TransferFunction tf = sheppTf();
  RenderSettings s = fullResolution();
  s.width = s.height = 64;
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 6, 40, 20);
  Frame f = renderer.render(camera, tf, s);
  EXPECT_EQ(f.stats.holes, 0u);
  EXPECT_GT(f.stats.requested, 0u);
  EXPECT_LT(f.stats.completeness, 1.0);  // only the root could be there
  int frames = 1;
  // Bounded by progress, not by speed: gives up only after 10 s in which no
  // frame got more complete (a slow or sanitized machine still converges).
  auto lastProgress = std::chrono::steady_clock::now();
  while (f.stats.completeness < 1.0 && std::chrono::steady_clock::now() - lastProgress < 10s) {
    std::this_thread::sleep_for(2ms);
    const double before = f.stats.completeness;
    f = renderer.render(camera, tf, s);
    ++frames;
    if (f.stats.completeness > before) lastProgress = std::chrono::steady_clock::now();
    ASSERT_EQ(f.stats.holes, 0u);
    ASSERT_LE(f.stats.residentSlots, renderer.slotCount());
  }
  std::printf("  asynchronous: complete after %d frames: %s\n", frames, f.stats.toString().c_str());
  ASSERT_EQ(f.stats.completeness, 1.0);
  RendererOptions sync;
  sync.gpuBudgetBytes = async.gpuBudgetBytes;  // the same selection (capped by the cache)
  sync.pboUploads = true;  // also: the PBO ring and direct uploads (auto on llvmpipe) agree
  Renderer reference(glContext(), store, codecs(), sync);
  const Frame full = renderConverged(reference, camera, tf, s);
  EXPECT_LT(compareImages(f.image, full.image).maxError, kSlotPlacementTolerance);
  expectNoGlErrors();
}

// Empty-space skipping is exact; early ray termination at 0.99 changes no
// channel by more than the 1% of transmittance it gives up. Both cut samples.
TEST(Renderer, EmptySpaceSkippingAndEarlyTerminationKeepTheImageAndCutSamples) {
  TestDir dir;
  auto cloud = buildPhantomStore(dir, "cloud", "phantom:cloud:64x64x64:u8", 8);
  {
    Renderer renderer(glContext(), cloud, codecs());
    const TransferFunction tf = *TransferFunctionPresets::builtin().find("cloud");
    const Camera camera = obliqueCamera(*cloud);
    RenderSettings off = fullResolution();
    off.emptySpaceSkipping = false;
    RenderSettings on = fullResolution();
    const Frame a = renderConverged(renderer, camera, tf, off);
    const Frame b = renderConverged(renderer, camera, tf, on);
    const ImageDiff diff = compareImages(a.image, b.image);
    std::printf("  ESS off %.1f samples/ray, on %.1f: %s\n", a.stats.samplesPerRay,
                b.stats.samplesPerRay, diff.toString().c_str());
    EXPECT_LT(diff.maxError, 1e-5);
    EXPECT_LT(double(b.stats.samples), 0.7 * double(a.stats.samples));
    EXPECT_GT(b.stats.emptyNodes, 0u);
  }
  auto head = buildPhantomStore(dir, "head", "phantom:shepp-logan:48x48x48:u8", 16);
  Renderer renderer(glContext(), head, codecs());
  const TransferFunction opaque = TransferFunction::fromPoints(
      {{0, {0, 0, 0, 0}}, {0.15, {0.5, 0.6, 0.9, 0.5}}, {1, {1, 1, 1, 0.9}}});
  const Camera camera = obliqueCamera(*head);
  RenderSettings off = fullResolution();
  RenderSettings on = fullResolution();
  on.ertThreshold = 0.99;
  const Frame a = renderConverged(renderer, camera, opaque, off);
  const Frame b = renderConverged(renderer, camera, opaque, on);
  const ImageDiff diff = compareImages(a.image, b.image);
  std::printf("  ERT off %.1f samples/ray, on %.1f: %s\n", a.stats.samplesPerRay,
              b.stats.samplesPerRay, diff.toString().c_str());
  EXPECT_LE(diff.maxError, 0.0101);
  EXPECT_LT(double(b.stats.samples), 0.7 * double(a.stats.samples));
  expectNoGlErrors();
}

// A brick whose payload is corrupt is drawn from its parent, counted once, and
// not retried within its back-off (1 s, brick_fault_test.cpp); the frame has no hole.
TEST(Renderer, CorruptBrickDrawsItsAncestorAndCountsAnError) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "head", "phantom:shepp-logan:48x48x48:u8", 16);
  const brickstore::BrickKey victim{0, 1, 1, 1};
  const auto* info = store->find(victim);
  ASSERT_FALSE(info->empty());
  {
    std::fstream file(store->path(), std::ios::in | std::ios::out | std::ios::binary);
    file.seekp(std::streamoff(info->payloadOffset + info->payloadSize / 2));
    const char garbage = '\x5A';
    file.write(&garbage, 1);
  }
  auto corrupt = brickstore::Store::open(store->path());
  const TransferFunction tf = sheppTf();
  const Camera camera = obliqueCamera(*corrupt);
  {
    Renderer renderer(glContext(), corrupt, codecs());
    const Frame first = renderer.render(camera, tf, fullResolution());
    EXPECT_EQ(first.stats.loadErrors, 1u);
    EXPECT_EQ(first.stats.holes, 0u);
    EXPECT_LT(first.stats.completeness, 1.0);
    const Frame second = renderer.render(camera, tf, fullResolution());
    EXPECT_EQ(second.stats.loadErrors, 0u);
    EXPECT_EQ(second.stats.totalLoadErrors, 1u);
    EXPECT_EQ(second.stats.bricksDrawnPerLevel[1], 1u);  // the parent stands in
    EXPECT_NEAR(coverage(second.image), coverage(first.image), 0.02);
    EXPECT_GT(coverage(second.image), 0.1);
  }
  // The same through the CPU cache's loader threads: the failure they see is
  // counted once and the parent stands in.
  RendererOptions async;
  async.cpuCacheBytes = 64u << 20;
  async.waitForBricks = false;
  Renderer renderer(glContext(), corrupt, codecs(), async);
  Frame f = renderer.render(camera, tf, fullResolution());
  for (int i = 0; i < 2000 && f.stats.totalLoadErrors == 0; ++i) {
    std::this_thread::sleep_for(1ms);
    f = renderer.render(camera, tf, fullResolution());
    ASSERT_EQ(f.stats.holes, 0u);
  }
  EXPECT_EQ(f.stats.totalLoadErrors, 1u);
  for (int i = 0; i < 2000 && f.stats.bricksDrawnPerLevel[1] != 1u; ++i) {
    std::this_thread::sleep_for(1ms);
    f = renderer.render(camera, tf, fullResolution());
  }
  EXPECT_EQ(f.stats.bricksDrawnPerLevel[1], 1u);
  EXPECT_EQ(f.stats.totalLoadErrors, 1u);
  expectNoGlErrors();
}

TEST(Renderer, RejectsImpossibleCamerasAndBudgets) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "s", "phantom:shepp-logan:16x16x16:u8", 8);
  Renderer renderer(glContext(), store, codecs());
  const TransferFunction tf = sheppTf();
  Camera nan = obliqueCamera(*store);
  nan.eye.z = NAN;
  try {
    renderer.render(nan, tf, fullResolution());
    ADD_FAILURE() << "NaN camera accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kBadCamera);
    EXPECT_NE(std::string(e.what()).find("non-finite"), std::string::npos) << e.what();
  }
  Camera zeroUp = obliqueCamera(*store);
  zeroUp.up = {0, 0, 0};
  EXPECT_THROW(renderer.render(zeroUp, tf, fullResolution()), Error);
  RendererOptions tiny;
  tiny.gpuBudgetBytes = 100;
  try {
    Renderer r(glContext(), store, codecs(), tiny);
    ADD_FAILURE() << "budget below one brick accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kInvalidArgument);
  }
  expectNoGlErrors();
}

// Sizes and budgets the GL or memory cannot hold are refused with a message
// naming the limit, before anything reaches the driver (no GL error).
TEST(Renderer, RefusesImagesAndBudgetsTheGlCannotHoldBeforeAllocating) {
  PhantomScene scene("phantom:shepp-logan:16x16x16:u8", 8);
  auto& [dir, store, renderer, reference] = scene;
  const GlLimits& limits = glContext().limits();
  ASSERT_GT(limits.maxImageWidth(), 0);
  const auto expectOverLimit = [](auto&& call, const std::string& named) {
    try {
      call();
      ADD_FAILURE() << "accepted; expected a refusal naming " << named;
    } catch (const Error& e) {
      EXPECT_EQ(e.errc(), Errc::kOverLimit) << e.what();
      EXPECT_NE(std::string(e.what()).find(named), std::string::npos) << e.what();
    }
  };
  const TransferFunction tf = sheppTf();
  RenderSettings huge = fullResolution();
  huge.width = 20000;
  huge.height = 64;
  expectOverLimit([&] { renderer.render(obliqueCamera(*store), tf, huge); },
                  std::string(limits.imageLimitName(true)));
  huge.width = 64;
  huge.height = limits.maxImageHeight() + 1;
  expectOverLimit([&] { renderer.frameRenderer().submit(obliqueCamera(*store), tf, huge); },
                  "height");
  // The GPU's memory (the host's for llvmpipe) bounds both budgets.
  ASSERT_GT(limits.gpuMemoryBytes, 0u) << "the GL reports no memory size";
  RendererOptions overBudget;
  overBudget.gpuBudgetBytes = limits.gpuMemoryBytes + (1u << 20);
  expectOverLimit([&] { Renderer r(glContext(), store, codecs(), overBudget); },
                  limits.gpuMemorySource);
  RendererOptions overUpload;
  overUpload.uploadBytesPerFrame = limits.gpuMemoryBytes * 2;
  expectOverLimit([&] { Renderer r(glContext(), store, codecs(), overUpload); }, "upload budget");
  // The renderer still draws after the refusals.
  const Frame f = renderer.render(obliqueCamera(*store), tf, fullResolution());
  EXPECT_GT(coverage(f.image), 0.05);
  expectNoGlErrors();
}

// A budget larger than one texture the GL can hold (llvmpipe: under 2 GiB)
// falls back to a smaller atlas, found through the proxy texture (no GL
// error), and renders the same image.
TEST(Renderer, AGrowingAtlasAllocatesWhatTheViewNeedsAndRendersAsTheWholeOne) {
  // 8^3 bricks (10^3 slots of 1000 bytes): 585 bricks, more than the first
  // layer of a 2 MB grid.
  TestDir dir;
  auto store = buildPhantomStore(dir, "grow", "phantom:shepp-logan:64x64x64:u8", 8);
  RendererOptions whole;
  whole.gpuBudgetBytes = std::uint64_t(2) << 20;
  whole.growAtlas = false;
  RendererOptions growing = whole;
  growing.growAtlas = true;
  Renderer a(glContext(), store, codecs(), whole);
  Renderer b(glContext(), store, codecs(), growing);
  EXPECT_EQ(a.slotCount(), b.slotCount());
  EXPECT_EQ(a.atlasBytes(), b.atlasBytes());
  const GpuCacheCounters a0 = a.cache().counters(), b0 = b.cache().counters();
  EXPECT_EQ(a0.allocatedSlots, a0.slotCount);
  EXPECT_EQ(a0.allocatedAtlasBytes, a0.atlasBytes);
  EXPECT_LT(b0.allocatedSlots, b0.slotCount / 4) << "one layer of the grid";
  EXPECT_LT(b0.allocatedSlots, 585u);

  const TransferFunction tf = sheppTf();
  const Camera camera = obliqueCamera(*store);
  // A coarse view needs few bricks: the growing atlas stays as it is.
  RenderSettings coarse = fullResolution();
  coarse.lodTolerancePx = 16;
  const Frame ca = renderConverged(a, camera, tf, coarse);
  const Frame cb = renderConverged(b, camera, tf, coarse);
  ASSERT_GE(cb.stats.completeness, 1.0);
  EXPECT_EQ(b.cache().counters().allocatedSlots, b0.allocatedSlots);
  // Texel coordinates are normalised by the texture's size: its rounding
  // differs with the atlas size (see AnAtlasTheGlCannotHold... below).
  EXPECT_LT(compareImages(ca.image, cb.image).maxError, 4e-3);

  // Full resolution needs every brick: the atlas grows (the bricks already
  // resident keep their slots and content) and nothing is evicted.
  const Frame fa = renderConverged(a, camera, tf, fullResolution());
  const Frame fb = renderConverged(b, camera, tf, fullResolution());
  ASSERT_GE(fb.stats.completeness, 1.0);
  const GpuCacheCounters b1 = b.cache().counters();
  EXPECT_GT(b1.allocatedSlots, b0.allocatedSlots);
  EXPECT_LE(b1.allocatedSlots, b1.slotCount);
  EXPECT_GE(b1.allocatedSlots, b1.residentSlots);
  EXPECT_EQ(b1.evictions, 0u);
  EXPECT_EQ(b1.residentSlots, a.cache().counters().residentSlots);
  EXPECT_EQ(b.pageTable().checkConsistency(), "");
  EXPECT_LT(compareImages(fa.image, fb.image).maxError, 4e-3);
  expectNoGlErrors();
}

TEST(Renderer, AnAtlasTheGlCannotHoldFallsBackToASmallerOne) {
  // Large bricks: few slots, so the page table and sub-block tables stay small.
  PhantomScene scene("phantom:shepp-logan:64x64x64:u8", 32);
  auto& [dir, store, renderer, reference] = scene;
  RendererOptions big;
  big.gpuBudgetBytes = std::uint64_t(5) << 29;  // 2.5 GiB
  Renderer r(glContext(), store, codecs(), big);
  const std::uint64_t slotBytes = renderer.atlasBytes() / renderer.slotCount();
  const bool software = glContext().renderer().find("llvmpipe") != std::string::npos;
  if (software) {
    EXPECT_LT(r.atlasBytes(), std::uint64_t(2) << 30) << "llvmpipe holds 3D textures under 2 GiB";
    EXPECT_GE(r.atlasBytes(), big.gpuBudgetBytes / 4) << "halved at most twice";
  }
  EXPECT_LE(r.atlasBytes(), big.gpuBudgetBytes);
  EXPECT_EQ(r.atlasBytes(), std::uint64_t(r.slotCount()) * slotBytes);
  const TransferFunction tf = sheppTf();
  const Camera camera = obliqueCamera(*store);
  const Frame a = r.render(camera, tf, fullResolution());
  const Frame b = renderer.render(camera, tf, fullResolution());
  EXPECT_GE(a.stats.completeness, 1.0);
  // The same bricks drawn; only the texel coordinates' rounding differs with
  // the atlas size (llvmpipe filters with 8 fractional bits: measured 1e-3).
  EXPECT_LT(compareImages(a.image, b.image).maxError, 4e-3);
  expectNoGlErrors();
}

}  // namespace
}  // namespace volstream::render
