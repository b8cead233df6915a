// Pre-integrated classification and jittered ray starts on the GPU against the
// CPU reference implementing the same method, and the hard cases of issue 10:
// a constant volume (s_front == s_back everywhere), a step transfer function,
// opacity ~1 within a tenth of a voxel, tiny steps (1/64 voxel), a 1-voxel
// sheet and a single voxel that must not vanish, no NaN anywhere; jitter that
// never changes the integrated length, never samples outside the volume or
// inside a leapt region, and whose accumulated frames converge.
#include <volstream/render/renderer.h>

#include <cmath>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/render/reference_renderer.h>

#include "brickstore_testing.h"
#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::anyNonFinite;
using testing::buildPhantomStore;
using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using testing::PhantomScene;
using testing::renderConverged;
using volstream::testing::MemorySource;
using volstream::testing::TestDir;

constexpr int kSize = 64;

RenderSettings settings(double step, bool preintegration, bool jitter = false) {
  RenderSettings s;
  s.width = s.height = kSize;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  s.ertThreshold = 1.0;
  s.stepFactor = step;
  s.preintegration = preintegration;
  s.jitter = jitter;
  return s;
}

float maxAlpha(const Image& image) {
  float m = 0;
  for (std::size_t i = 3; i < image.rgba.size(); i += 4) m = std::max(m, image.rgba[i]);
  return m;
}

// A u8 volume from a function of the voxel index, built with bricks of 8.
std::shared_ptr<const brickstore::Store> buildVolume(
    const TestDir& dir, const std::string& name, brickstore::Dims dims,
    const std::function<std::uint8_t(std::uint64_t, std::uint64_t, std::uint64_t)>& value) {
  std::vector<std::uint8_t> voxels(dims.voxelCount());
  for (std::uint64_t z = 0; z < dims.z; ++z)
    for (std::uint64_t y = 0; y < dims.y; ++y)
      for (std::uint64_t x = 0; x < dims.x; ++x)
        voxels[(z * dims.y + y) * dims.x + x] = value(x, y, z);
  MemorySource<std::uint8_t> source(dims, codec::VoxelType::kU8, std::move(voxels));
  brickstore::BuildOptions options;
  options.brickSize = 8;
  options.threads = 2;
  const std::string path = dir.file(name + ".vbs");
  brickstore::buildStore(source, path, options, codecs());
  return brickstore::Store::open(path);
}

TransferFunction fixedTf(std::vector<TfPoint> points) {
  return TransferFunction::fromPoints(std::move(points), 256, std::pair{0.0, 255.0});
}

TransferFunction sheppTf() {
  return *TransferFunctionPresets::builtin().find("shepp-logan");
}

// GPU pre-integration against the reference with the same method (exact
// segments between the same samples) and against the fine post-classified
// reference. On this phantom (ellipsoids whose edges a 0.7-voxel Gaussian
// blurs) pre-integration beats post-classification by 6-7 dB at both steps;
// what is left at a 1-voxel step is mostly the data's under-sampling (the
// scalar between samples is not linear), which pre-integration cannot remove.
// (The target on a CT volume is measured in render_bench.)
TEST(Preintegration, GpuMatchesThePreintegratedReferenceAndIsNoLessAccurate) {
  PhantomScene scene("phantom:shepp-logan:48x48x48:u8", 16);
  auto& [dir, store, renderer, reference] = scene;
  const TransferFunction tf = sheppTf();
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 8, 40, 25);
  ReferenceSettings rs{kSize, kSize};
  rs.stepVoxels = 0.125;
  const Image truth = reference.render(camera, tf, rs);
  ReferenceSettings rsPre = rs;
  rsPre.stepVoxels = 1.0;
  rsPre.preintegration = true;
  const Image refPre = reference.render(camera, tf, rsPre);
  ReferenceSettings rsPre05 = rsPre;
  rsPre05.stepVoxels = 0.5;
  const ImageDiff dRefPre05 = compareImages(reference.render(camera, tf, rsPre05), truth);

  const Frame pre1 = renderConverged(renderer, camera, tf, settings(1.0, true));
  const Frame post05 = renderConverged(renderer, camera, tf, settings(0.5, false));
  const Frame post1 = renderConverged(renderer, camera, tf, settings(1.0, false));
  const Frame pre05 = renderConverged(renderer, camera, tf, settings(0.5, true));
  ASSERT_FALSE(anyNonFinite(pre1.image));
  const ImageDiff sameMethod = compareImages(pre1.image, refPre);
  const ImageDiff dPre1 = compareImages(pre1.image, truth);
  const ImageDiff dPost05 = compareImages(post05.image, truth);
  const ImageDiff dPost1 = compareImages(post1.image, truth);
  const ImageDiff dRefPre = compareImages(refPre, truth);
  const ImageDiff dPre05 = compareImages(pre05.image, truth);
  std::printf(
      "  shepp-logan 48^3 vs reference at 1/8 voxel: GPU pre 1.0 %s | GPU post 1.0 %s | GPU pre "
      "0.5 %s | GPU post 0.5 %s | CPU pre 1.0 %s | CPU pre 0.5 %s; GPU pre vs CPU pre at 1.0: "
      "%s\n",
      dPre1.toString().c_str(), dPost1.toString().c_str(), dPre05.toString().c_str(),
      dPost05.toString().c_str(), dRefPre.toString().c_str(), dRefPre05.toString().c_str(),
      sameMethod.toString().c_str());
  EXPECT_GT(pre1.stats.preintegrationTablesBuilt, 0u);
  // Stated bounds (measured 2026-12-18 on the blurred phantom: 66.4 dB;
  // 54.7 / 48.4 dB at a 1-voxel step (pre / post); 63.9 / 56.8 dB at half a
  // voxel, where the exact CPU pre-integration scores 65.9 dB. On the 4^3-mean
  // phantom before: 68.4; 42.9 / 41.6; 53.9 / 51.0, and on the centre-sampled
  // one, whose terraced surfaces the renderer under-samples, 69.8; 36.3 /
  // 36.1; 45.5 / 46.9).
  EXPECT_GT(sameMethod.psnr, 60.0);
  EXPECT_GT(dPre1.psnr, dPost1.psnr + 3.0);
  EXPECT_GT(dPre05.psnr, dPost05.psnr + 3.0);
  // Shading and iso keep working with it.
  RenderSettings shaded = settings(1.0, true);
  shaded.shading = true;
  const Frame shadedPre = renderConverged(renderer, camera, tf, shaded);
  ReferenceSettings rsShaded = rsPre;
  rsShaded.shading = true;
  const ImageDiff dShaded = compareImages(shadedPre.image, reference.render(camera, tf, rsShaded));
  std::printf("  shaded, GPU pre vs CPU pre at 1.0: %s\n", dShaded.toString().c_str());
  EXPECT_FALSE(anyNonFinite(shadedPre.image));
  // Measured 41.5 dB on the blurred phantom (48.3 on the 4^3-mean one, 55.0
  // on the centre-sampled one): its Gaussian tails leave many voxels whose
  // gradient is a few 8-bit steps, where the normal's direction follows the
  // GPU's 8-bit filter weights. Post-classification's GPU-to-CPU shaded
  // difference there is the same (40.6 dB, checked once by hand).
  EXPECT_GT(dShaded.psnr, 38.0);
  RenderSettings iso = settings(0.5, true);
  iso.mode = RenderMode::kIso;
  RenderSettings isoPost = iso;
  isoPost.preintegration = false;
  const ImageDiff dIso = compareImages(renderConverged(renderer, camera, tf, iso).image,
                                       renderConverged(renderer, camera, tf, isoPost).image);
  EXPECT_EQ(dIso.maxError, 0.0) << dIso.toString();  // iso ignores it
  expectNoGlErrors();
}

// Constant volume: every segment has s_front == s_back, where pre-integration
// is the opacity-corrected sample: the same image as post-classification.
TEST(Preintegration, ConstantVolumeEqualsPostClassificationWithAndWithoutJitter) {
  TestDir dir;
  auto store = buildVolume(dir, "constant", {20, 20, 20}, [](auto, auto, auto) { return 140; });
  Renderer renderer(glContext(), store, codecs());
  const TransferFunction tf = fixedTf({{0, {0, 0, 0, 0}}, {1, {1, 0.5, 0.25, 0.2}}});
  const Camera camera = orbitCamera(worldBox(store->header()), 2, 8, 40, 20);
  const ReferenceRenderer reference(*store, codecs());
  const Image truth = reference.render(camera, tf, {kSize, kSize});
  const Frame post = renderConverged(renderer, camera, tf, settings(0.5, false));
  for (bool jitter : {false, true})
    for (double step : {0.5, 1.0, 2.0}) {
      RenderSettings s = settings(step, true, jitter);
      s.jitterFrame = 3;
      const Frame pre = renderConverged(renderer, camera, tf, s);
      ASSERT_FALSE(anyNonFinite(pre.image));
      const ImageDiff d = compareImages(pre.image, post.image);

      EXPECT_LT(d.maxError, 2e-4) << step << " jitter " << jitter << ": " << d.toString();
      EXPECT_GT(compareImages(pre.image, truth).psnr, 60.0) << step;
      // Post-classification with jitter: the same integrated length too.
      const Frame postJ = renderConverged(renderer, camera, tf, settings(step, false, jitter));
      EXPECT_LT(compareImages(postJ.image, post.image).maxError, 2e-4) << step;
    }
  expectNoGlErrors();
}

// A step edge inside one table entry, an opaque function (opacity 1: ~1
// within a tenth of a voxel after correction) and tiny steps (1/64 voxel):
// finite everywhere, and the pre-integrated GPU frame within stated bounds of
// the reference.
TEST(Preintegration, StepOpaqueAndTinyStepTransferFunctionsStayFiniteAndAccurate) {
  PhantomScene scene("phantom:shepp-logan:32x32x32:u8", 16);
  auto& [dir, store, renderer, reference] = scene;
  const Camera camera = orbitCamera(worldBox(store->header()), 3, 8, 40, 15);
  const TransferFunction step = fixedTf(
      {{0.0, {0, 0, 0, 0}}, {0.3, {0, 0, 0, 0}}, {0.3, {1, 0.7, 0.3, 0.6}}, {1, {1, 1, 1, 0.6}}});
  const TransferFunction opaque = fixedTf(
      {{0.0, {0, 0, 0, 0}}, {0.25, {0.2, 0.3, 1, 0}}, {0.35, {1, 0.8, 0.2, 1}}, {1, {1, 1, 1, 1}}});
  struct Case {
    const char* name;
    const TransferFunction& tf;
    double step;
    double minPsnr;
  };
  // Stated bounds (measured 2026-12-18 on the blurred phantom: step 28.4,
  // opaque 31.8, opaque 1/64 52.7, step 1/64 47.4 dB, post-classification
  // 28.2, 32.1, 61.1, 45.3: its wide edges put many samples near the step's
  // value 0.3, where the GPU's 8-bit filter weights decide the side; on the
  // 4^3-mean phantom: 34.1, 35.5, 45.7, 58.8; on the centre-sampled one: 31.5,
  // 29.2, 43.7, 64.0). At 1/64 voxel the opaque function's corrected opacity
  // 1 - (1 - a)^(1/64) jumps from 0.07 to 1 as a goes from 0.99 to 1: the
  // 256^2 table's bilinear cell blurs that (post-classification's 4096-entry
  // table less so), so there pre-integration is only asserted finite and
  // within 40 dB.
  for (const Case& c : {Case{"step", step, 1.0, 25.0}, Case{"opaque", opaque, 1.0, 28.0},
                        Case{"opaque tiny steps", opaque, 1.0 / 64, 40.0},
                        Case{"step tiny steps", step, 1.0 / 64, 44.0}}) {
    ReferenceSettings rs{kSize, kSize};
    rs.stepVoxels = std::min(c.step, 0.125);
    const Image truth = reference.render(camera, c.tf, rs);
    const Frame pre = renderConverged(renderer, camera, c.tf, settings(c.step, true));
    const Frame post = renderConverged(renderer, camera, c.tf, settings(c.step, false));
    ASSERT_FALSE(anyNonFinite(pre.image)) << c.name;
    const ImageDiff dPre = compareImages(pre.image, truth),
                    dPost = compareImages(post.image, truth);
    std::printf("  %s, step %.4g: pre %s | post %s\n", c.name, c.step, dPre.toString().c_str(),
                dPost.toString().c_str());
    EXPECT_GT(dPre.psnr, c.minPsnr) << c.name;
    if (c.step >= 1) {
      EXPECT_GT(dPre.psnr, dPost.psnr - 1.0) << c.name;
    }
  }
  expectNoGlErrors();
}

// A 1-voxel-thin sheet and a single bright voxel in an empty volume: visible
// at LOD 0 with pre-integration and jitter, as in the reference.
TEST(Preintegration, ThinSheetAndSingleVoxelDoNotVanish) {
  TestDir dir;
  auto sheet = buildVolume(dir, "sheet", {24, 24, 24},
                           [](auto x, auto, auto) { return std::uint8_t(x == 11 ? 255 : 0); });
  auto voxel = buildVolume(dir, "voxel", {17, 17, 17}, [](auto x, auto y, auto z) {
    return std::uint8_t(x == 8 && y == 8 && z == 8 ? 255 : 0);
  });
  const TransferFunction tf =
      fixedTf({{0.0, {0, 0, 0, 0}}, {0.3, {1, 1, 1, 0}}, {0.5, {1, 1, 1, 1}}});
  for (const auto& store : {sheet, voxel}) {
    Renderer renderer(glContext(), store, codecs());
    const ReferenceRenderer reference(*store, codecs());
    const Camera camera = orbitCamera(worldBox(store->header()), 1, 8, 30, 10);
    const float refMax = maxAlpha(reference.render(camera, tf, {kSize, kSize}));
    ASSERT_GT(refMax, 0.3f);
    for (bool pre : {false, true})
      for (bool jitter : {false, true})
        for (double step : {0.5, 1.0}) {
          const Frame f = renderConverged(renderer, camera, tf, settings(step, pre, jitter));
          ASSERT_FALSE(anyNonFinite(f.image));
          // At a 1-voxel step the single voxel (2 voxels wide after trilinear
          // reconstruction) is under-sampled: fainter, never gone (measured
          // >= 0.08 of ~0.9).
          EXPECT_GT(maxAlpha(f.image), step <= 0.5 ? 0.5f * refMax : 0.05f)
              << store->path() << " pre " << pre << " jitter " << jitter << " step " << step;
        }
  }
  expectNoGlErrors();
}

// Jitter never samples outside [t0, t1] (at most one more sample per ray than
// without) nor inside a leapt region (empty-space skipping on and off give the
// same jittered image); the mean of N jittered frames converges towards the
// reference, beyond one jittered frame.
TEST(Jitter, StaysInsideTheVolumeAndLeapsAndAccumulatedFramesConverge) {
  PhantomScene scene("phantom:shepp-logan:48x48x48:u8", 16);
  auto& [dir, store, renderer, reference] = scene;
  const TransferFunction tf = sheppTf();
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 8, 40, 25);
  ReferenceSettings rs{kSize, kSize};
  rs.stepVoxels = 0.125;
  const Image truth = reference.render(camera, tf, rs);
  for (bool pre : {false, true}) {
    const double step = 2.0;
    const Frame plain = renderConverged(renderer, camera, tf, settings(step, pre));
    FrameAccumulator acc;
    double onePsnr = 0;
    for (std::uint32_t i = 0; i < 8; ++i) {
      RenderSettings s = settings(step, pre, true);
      s.jitterFrame = i;
      const Frame f = renderConverged(renderer, camera, tf, s);
      ASSERT_FALSE(anyNonFinite(f.image));
      EXPECT_LE(f.stats.samples, plain.stats.samples + plain.stats.rays) << i;
      EXPECT_EQ(f.stats.rays, plain.stats.rays);
      if (i == 0) {
        onePsnr = compareImages(f.image, truth).psnr;
        RenderSettings noEss = s;
        noEss.emptySpaceSkipping = false;
        const Image all = renderConverged(renderer, camera, tf, noEss).image;
        if (pre) {
          // A run after a leap starts at the leapt region's end, with the
          // value there (without leaping: the invisible sample before it):
          // not the same image, as accurate.
          EXPECT_GT(onePsnr, compareImages(all, truth).psnr - 1.0);
        } else {
          const ImageDiff d = compareImages(all, f.image);
          EXPECT_LT(d.maxError, 2e-3) << d.toString();
        }
      }
      acc.add(f.image);
    }
    const double plainPsnr = compareImages(plain.image, truth).psnr;
    const double meanPsnr = compareImages(acc.mean(), truth).psnr;
    std::printf(
        "  step %.1f%s: unjittered %.2f dB, one jittered frame %.2f dB, mean of 8 %.2f dB\n", step,
        pre ? " pre-integrated" : "", plainPsnr, onePsnr, meanPsnr);
    EXPECT_GT(meanPsnr, onePsnr + 1.0);
    EXPECT_GT(meanPsnr, plainPsnr - 0.5);
  }
  expectNoGlErrors();
}

TEST(Image, CompositesOverABackground) {
  Image image(2, 1);
  float* p = image.pixel(0, 0);
  p[0] = 0.25f, p[1] = 0.0f, p[2] = 0.0f, p[3] = 0.5f;
  const Image out = compositeOver(image, {0.0f, 0.0f, 1.0f, 1.0f});
  EXPECT_FLOAT_EQ(out.pixel(0, 0)[0], 0.25f);
  EXPECT_FLOAT_EQ(out.pixel(0, 0)[2], 0.5f);
  EXPECT_FLOAT_EQ(out.pixel(0, 0)[3], 1.0f);
  EXPECT_FLOAT_EQ(out.pixel(1, 0)[2], 1.0f);  // transparent pixel: the background
  EXPECT_FLOAT_EQ(out.pixel(1, 0)[3], 1.0f);
  const Image black = compositeOver(image, {0, 0, 0, 1});
  EXPECT_FLOAT_EQ(black.pixel(1, 0)[0], 0.0f);
  EXPECT_FLOAT_EQ(black.pixel(1, 0)[3], 1.0f);
}

TEST(FrameAccumulator, AveragesFramesAndRestartsOnANewSize) {
  FrameAccumulator acc;
  acc.add(std::vector<std::uint8_t>{0, 10, 255, 255}, 1, 1);
  acc.add(std::vector<std::uint8_t>{10, 11, 255, 255}, 1, 1);
  EXPECT_EQ(acc.count(), 2);
  EXPECT_EQ(acc.mean8(), (std::vector<std::uint8_t>{5, 11, 255, 255}));  // 10.5 rounds up
  acc.add(std::vector<std::uint8_t>{1, 2, 3, 4, 5, 6, 7, 8}, 2, 1);
  EXPECT_EQ(acc.count(), 1);
  EXPECT_EQ(acc.mean8(), (std::vector<std::uint8_t>{1, 2, 3, 4, 5, 6, 7, 8}));
}

}  // namespace
}  // namespace volstream::render
