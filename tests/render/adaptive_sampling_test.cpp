// Adaptive sampling (issue 10 item 2; course notes ch. 20): the CPU pieces
// (the transfer function's variation over a value range, the data's variation
// in a sub-block, the stride rule) against brute force, and the GPU ray caster
// with per-sub-block strides against the unchanged CPU reference at a fine
// step: far fewer samples where the classified field is homogeneous, the same
// accuracy as the fixed step within a stated margin, strides recomputed when
// the transfer function changes, and tolerance 0 the fixed-step image exactly.
#include <volstream/render/adaptive_sampling.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <random>

#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/render/brick_occupancy.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>

#include "brickstore_testing.h"
#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::anyNonFinite;
using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using testing::renderConverged;
using volstream::testing::MemorySource;
using volstream::testing::TestDir;

constexpr int kSize = 64;

// ---- CPU pieces ---------------------------------------------------------------

TEST(AdaptiveSampling, ClassificationVariationIsTheLargestSlopeOverTheRange) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(0, 1);
  for (std::size_t n : {2u, 3u, 17u, 256u, 4096u}) {
    std::vector<std::array<float, 4>> table(n);
    for (auto& e : table) e = {u(rng), u(rng), u(rng), u(rng)};
    // A flat stretch: no variation inside it.
    for (std::size_t i = n / 4; i < n / 2; ++i) table[i] = table[n / 4];
    const ClassificationVariation variation(table);
    std::uniform_real_distribution<double> x(-0.1, 1.1);
    for (int trial = 0; trial < 2000; ++trial) {
      double x0 = x(rng), x1 = x(rng);
      if (x0 > x1) std::swap(x0, x1);
      auto entry = [&](double v) {
        return std::size_t(std::clamp(v, 0.0, 1.0) * double(n - 1) + 0.5);
      };
      double expected = 0;
      for (std::size_t j = entry(x0); j < entry(x1); ++j)
        for (int c = 0; c < 4; ++c)
          expected = std::max(expected, std::abs(double(table[j + 1][std::size_t(c)]) -
                                                 double(table[j][std::size_t(c)])) *
                                            double(n - 1));
      ASSERT_NEAR(variation.maxSlope(x0, x1), expected, 1e-4 * (1 + expected))
          << n << " entries, [" << x0 << ", " << x1 << "]";
    }
    if (n >= 16) {
      const double a = double(n / 4) / double(n - 1), b = double(n / 2 - 1) / double(n - 1);
      EXPECT_EQ(variation.maxSlope(a, b), 0.0);
    }
  }
}

TEST(AdaptiveSampling, StrideRule) {
  EXPECT_EQ(adaptiveStepLog2(0.0, 0.0), 0);  // tolerance 0: the fixed step
  EXPECT_EQ(adaptiveStepLog2(0.0, 1e-9), kMaxStepLog2);
  EXPECT_EQ(adaptiveStepLog2(std::numeric_limits<double>::infinity(), 1.0), 0);
  EXPECT_EQ(adaptiveStepLog2(std::numeric_limits<double>::quiet_NaN(), 1.0), 0);
  EXPECT_EQ(adaptiveStepLog2(0.01, 0.01), 0);   // 1 * 0.01 is not < 0.01
  EXPECT_EQ(adaptiveStepLog2(0.01, 0.021), 1);  // 2 * 0.01 < 0.021 <= 4 * 0.01
  EXPECT_EQ(adaptiveStepLog2(0.01, 0.05), 2);
  EXPECT_EQ(adaptiveStepLog2(0.01, 1.0), kMaxStepLog2);
  for (double c = 1e-4; c < 1; c *= 1.7)
    for (double t = 1e-4; t < 1; t *= 1.9) {
      const int k = adaptiveStepLog2(c, t);
      EXPECT_TRUE(k == 0 || std::ldexp(c, k) < t) << c << " " << t;
      EXPECT_TRUE(k == kMaxStepLog2 || !(std::ldexp(c, k + 1) < t)) << c << " " << t;
    }
}

// The variation bounds how fast a trilinear sample inside the sub-block can
// change along any unit direction (in voxels), including anisotropic axes.
TEST(AdaptiveSampling, SubBlockVariationBoundsTheTrilinearDerivative) {
  std::mt19937 rng(11);
  const std::uint32_t B = 16, A = 1, E = B + 2 * A;
  const SubBlockGrid grid = subBlockGrid(B);
  std::vector<float> voxels(std::size_t(E) * E * E);
  std::uniform_real_distribution<float> u(0, 100);
  for (float& v : voxels) v = u(rng);
  // One constant sub-block (with the voxels around it it reads).
  for (std::uint32_t z = 0; z < 6; ++z)
    for (std::uint32_t y = 0; y < 6; ++y)
      for (std::uint32_t x = 0; x < 6; ++x) voxels[(z * E + y) * E + x] = 42;
  std::vector<std::byte> bytes(voxels.size() * 4);
  std::memcpy(bytes.data(), voxels.data(), bytes.size());
  const std::array<double, 3> spacing{1.0, 2.0, 0.5}, scale{0.5, 0.25, 1.0};  // min / spacing
  std::vector<float> w;
  subBlockVariation(bytes, codec::VoxelType::kF32, E, A, grid, scale, w);
  ASSERT_EQ(w.size(), grid.count());
  EXPECT_EQ(w[0], 0.0f);
  auto at = [&](double x, double y, double z) {  // stored coordinates, voxel centres at i
    const int x0 = int(std::floor(x)), y0 = int(std::floor(y)), z0 = int(std::floor(z));
    const double fx = x - x0, fy = y - y0, fz = z - z0;
    double r = 0;
    for (int c = 0; c < 8; ++c) {
      const int dx = c & 1, dy = (c >> 1) & 1, dz = c >> 2;
      r += (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy) * (dz ? fz : 1 - fz) *
           voxels[(std::size_t(z0 + dz) * E + std::size_t(y0 + dy)) * E + std::size_t(x0 + dx)];
    }
    return r;
  };
  std::uniform_real_distribution<double> pos(0, double(B) - 1e-9), dir(-1, 1);
  for (int trial = 0; trial < 20000; ++trial) {
    // Interior position p (voxel centre i at i + 0.5), stored = p - 0.5 + A.
    const double p[3] = {pos(rng), pos(rng), pos(rng)};
    std::uint32_t sub[3];
    for (int a = 0; a < 3; ++a)
      sub[a] = std::min(grid.perAxis - 1, std::uint32_t(p[a] / grid.edge));
    // A unit world direction, in voxels per world unit of the smallest spacing.
    double d[3] = {dir(rng), dir(rng), dir(rng)};
    const double len = std::hypot(d[0], d[1], d[2]);
    const double eps = 1e-4;
    double q0[3], q1[3];
    for (int a = 0; a < 3; ++a) {
      q0[a] = std::clamp(p[a] - 0.5 + A, 0.0, double(E - 1) - 1e-9);
      q1[a] = std::clamp(q0[a] + eps * d[a] / len * 0.5 / spacing[std::size_t(a)], 0.0,
                         double(E - 1) - 1e-9);
    }
    const double change = std::abs(at(q1[0], q1[1], q1[2]) - at(q0[0], q0[1], q0[2])) / eps;
    const float bound = w[(sub[2] * grid.perAxis + sub[1]) * grid.perAxis + sub[0]];
    ASSERT_LE(change, bound * (1 + 1e-6) + 1e-3) << trial;
  }
  voxels[(5 * E + 5) * E + 5] = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(bytes.data(), voxels.data(), bytes.size());
  subBlockVariation(bytes, codec::VoxelType::kF32, E, A, grid, scale, w);
  EXPECT_TRUE(std::isinf(w[0]));  // a skipped sample must not stand for a long stride
}

// ---- GPU against the reference ---------------------------------------------------

// A u8 volume from a function of the voxel index, bricks of 16 (4^3 sub-blocks
// of 4 voxels).
std::shared_ptr<const brickstore::Store> buildVolume(
    const TestDir& dir, brickstore::Dims dims,
    const std::function<std::uint8_t(std::uint64_t, std::uint64_t, std::uint64_t)>& value) {
  std::vector<std::uint8_t> voxels(dims.voxelCount());
  for (std::uint64_t z = 0; z < dims.z; ++z)
    for (std::uint64_t y = 0; y < dims.y; ++y)
      for (std::uint64_t x = 0; x < dims.x; ++x)
        voxels[(z * dims.y + y) * dims.x + x] = value(x, y, z);
  MemorySource<std::uint8_t> source(dims, codec::VoxelType::kU8, std::move(voxels));
  brickstore::BuildOptions options;
  options.brickSize = 16;
  options.threads = 2;
  const std::string path = dir.file("volume.vbs");
  brickstore::buildStore(source, path, options, codecs());
  return brickstore::Store::open(path);
}

TransferFunction fixedTf(std::vector<TfPoint> points) {
  return TransferFunction::fromPoints(std::move(points), 256, std::pair{0.0, 255.0});
}

// Opacity rises to 0.03 per voxel by 45, stays flat (colour too) to 95, then
// rises to 0.6 at 200: the left half (values 60..70) is homogeneous under it.
TransferFunction flatTf() {
  return fixedTf({{0.0, {0, 0, 0, 0}},
                  {45 / 255.0, {0.2, 0.5, 0.9, 0.03}},
                  {95 / 255.0, {0.2, 0.5, 0.9, 0.03}},
                  {200 / 255.0, {1.0, 0.8, 0.3, 0.6}},
                  {1.0, {1.0, 0.8, 0.3, 0.6}}});
}

// As flatTf but with a near-step edge at 65, inside the left half's range.
TransferFunction edgeTf() {
  return fixedTf({{0.0, {0, 0, 0, 0}},
                  {45 / 255.0, {0.2, 0.5, 0.9, 0.03}},
                  {64 / 255.0, {0.2, 0.5, 0.9, 0.03}},
                  {66 / 255.0, {0.9, 0.3, 0.2, 0.3}},
                  {95 / 255.0, {0.9, 0.3, 0.2, 0.3}},
                  {200 / 255.0, {1.0, 0.8, 0.3, 0.6}},
                  {1.0, {1.0, 0.8, 0.3, 0.6}}});
}

RenderSettings settings(bool adaptive, double tolerance = 0.01) {
  RenderSettings s;
  s.width = s.height = kSize;
  s.lodTolerancePx = 0;
  s.ertThreshold = 1.0;  // (counts every sample a ray would take)
  s.stepFactor = 0.5;
  s.adaptive = adaptive;
  s.adaptiveTolerance = tolerance;
  return s;
}

// 64^3: x < 32 a gentle ramp 60..70 along y (homogeneous under flatTf);
// x >= 32 a ball of 200 (radius 10, centre (48, 32, 32)) in 60, a one-voxel
// sharp boundary.
struct HalfAndHalf {
  HalfAndHalf()
      : store(buildVolume(dir, {64, 64, 64},
                          [](std::uint64_t x, std::uint64_t y, std::uint64_t z) -> std::uint8_t {
                            if (x < 32) return std::uint8_t(60 + (10 * y) / 63);
                            const double dx = double(x) - 48, dy = double(y) - 32,
                                         dz = double(z) - 32;
                            return dx * dx + dy * dy + dz * dz <= 100 ? 200 : 60;
                          })),
        renderer(glContext(), store, codecs()),
        reference(*store, codecs()) {}
  // Orthographic, along -z, over the centre of one half only.
  static Camera half(bool left) {
    Camera c;
    c.projection = Projection::kOrthographic;
    const double x = left ? 16 : 48;
    c.target = {x, 32, 32};
    c.eye = {x, 32, 200};
    c.orthoHeight = 28;
    return c;
  }
  static Camera whole() {
    Camera c = orbitCamera({{0, 0, 0}, {64, 64, 64}}, 1, 8, 40, 25);
    return c;
  }
  TestDir dir;
  std::shared_ptr<const brickstore::Store> store;
  Renderer renderer;
  const ReferenceRenderer reference;
};

// The homogeneous half is crossed in far fewer samples than with the fixed
// step and than the half with the boundary, at the fixed step's accuracy
// against the CPU reference at 1/8 voxel.
TEST(AdaptiveSampling, FewerSamplesWhereHomogeneousAtTheSameAccuracy) {
  HalfAndHalf scene;
  const TransferFunction tf = flatTf();
  const Frame leftFixed =
      renderConverged(scene.renderer, HalfAndHalf::half(true), tf, settings(false));
  const Frame leftAdaptive =
      renderConverged(scene.renderer, HalfAndHalf::half(true), tf, settings(true));
  const Frame rightFixed =
      renderConverged(scene.renderer, HalfAndHalf::half(false), tf, settings(false));
  const Frame rightAdaptive =
      renderConverged(scene.renderer, HalfAndHalf::half(false), tf, settings(true));
  std::printf(
      "  samples/ray: homogeneous half fixed %.1f adaptive %.1f; boundary half fixed %.1f "
      "adaptive %.1f;%s\n",
      leftFixed.stats.samplesPerRay, leftAdaptive.stats.samplesPerRay,
      rightFixed.stats.samplesPerRay, rightAdaptive.stats.samplesPerRay,
      rightAdaptive.stats.adaptiveSummary().c_str());
  // 64 voxels at half a voxel: 128 samples fixed; 8x strides give 16 or so.
  EXPECT_NEAR(leftFixed.stats.samplesPerRay, 128, 2);
  EXPECT_LT(leftAdaptive.stats.samplesPerRay, leftFixed.stats.samplesPerRay / 5);
  EXPECT_GT(rightAdaptive.stats.samplesPerRay, 1.5 * leftAdaptive.stats.samplesPerRay);
  EXPECT_GT(rightAdaptive.stats.subBlocksByStride[0], 0u);  // the ball's boundary
  EXPECT_GT(rightAdaptive.stats.subBlocksByStride[kMaxStepLog2], 0u);

  ReferenceSettings rs{kSize, kSize};
  rs.stepVoxels = 0.125;
  for (const bool left : {true, false}) {
    const Camera camera = HalfAndHalf::half(left);
    const Image truth = scene.reference.render(camera, tf, rs);
    const Frame& fixed = left ? leftFixed : rightFixed;
    const Frame& adaptive = left ? leftAdaptive : rightAdaptive;
    ASSERT_FALSE(anyNonFinite(adaptive.image));
    const ImageDiff dFixed = compareImages(fixed.image, truth);
    const ImageDiff dAdaptive = compareImages(adaptive.image, truth);
    std::printf("  %s half vs reference at 1/8 voxel: fixed %s | adaptive %s\n",
                left ? "homogeneous" : "boundary", dFixed.toString().c_str(),
                dAdaptive.toString().c_str());
    // Stated margin: within 1 dB of the fixed step (above 100 dB both are
    // exact up to float rounding: measured 131 and 142 dB in the homogeneous
    // half) and above 45 dB.
    EXPECT_GT(dAdaptive.psnr, std::min(dFixed.psnr, 100.0) - 1.0);
    EXPECT_GT(dAdaptive.psnr, 45.0);
  }
  // A perspective view of the whole volume, both halves and the ball.
  const Camera camera = HalfAndHalf::whole();
  const Image truth = scene.reference.render(camera, tf, rs);
  const Frame fixed = renderConverged(scene.renderer, camera, tf, settings(false));
  const Frame adaptive = renderConverged(scene.renderer, camera, tf, settings(true));
  const ImageDiff dFixed = compareImages(fixed.image, truth);
  const ImageDiff dAdaptive = compareImages(adaptive.image, truth);
  std::printf("  whole volume: samples/ray fixed %.1f adaptive %.1f; fixed %s | adaptive %s\n",
              fixed.stats.samplesPerRay, adaptive.stats.samplesPerRay, dFixed.toString().c_str(),
              dAdaptive.toString().c_str());
  EXPECT_LT(adaptive.stats.samplesPerRay, 0.6 * fixed.stats.samplesPerRay);
  EXPECT_GT(dAdaptive.psnr, dFixed.psnr - 1.0);
  expectNoGlErrors();
}

// Tolerance 0, and adaptive off, give today's image exactly (and its samples).
TEST(AdaptiveSampling, ToleranceZeroIsTheFixedStepImage) {
  HalfAndHalf scene;
  const TransferFunction tf = flatTf();
  for (const bool jitter : {false, true})
    for (const bool preintegration : {false, true}) {
      RenderSettings off = settings(false), zero = settings(true, 0.0);
      off.jitter = zero.jitter = jitter;
      off.preintegration = zero.preintegration = preintegration;
      const Frame a = renderConverged(scene.renderer, HalfAndHalf::whole(), tf, off);
      const Frame b = renderConverged(scene.renderer, HalfAndHalf::whole(), tf, zero);
      EXPECT_EQ(compareImages(a.image, b.image).maxError, 0.0)
          << "jitter " << jitter << " pre-integration " << preintegration;
      EXPECT_EQ(a.stats.samples, b.stats.samples);
      EXPECT_GT(b.stats.subBlocksByStride[0], 0u);
      for (int k = 1; k <= kMaxStepLog2; ++k)
        EXPECT_EQ(b.stats.subBlocksByStride[std::size_t(k)], 0u);
      EXPECT_EQ(a.stats.subBlocksByStride[0], 0u);  // off: no strides at all
    }
  expectNoGlErrors();
}

// A transfer-function change recomputes the strides (as the sub-block masks):
// an edge inside the homogeneous half's value range makes it fine again; the
// same transfer function again recomputes nothing.
TEST(AdaptiveSampling, TransferFunctionChangeRecomputesTheStrides) {
  HalfAndHalf scene;
  const Camera camera = HalfAndHalf::half(true);
  const Frame flat = renderConverged(scene.renderer, camera, flatTf(), settings(true));
  EXPECT_GT(flat.stats.slotsStrided, 0u);
  const Frame again = scene.renderer.render(camera, flatTf(), settings(true));
  EXPECT_EQ(again.stats.slotsStrided, 0u);
  EXPECT_EQ(again.stats.samples, flat.stats.samples);
  const Frame edge = scene.renderer.render(camera, edgeTf(), settings(true));
  EXPECT_GT(edge.stats.slotsStrided, 0u);
  EXPECT_GT(edge.stats.samplesPerRay, 3 * flat.stats.samplesPerRay);
  // A tolerance change recomputes them too.
  const Frame loose = scene.renderer.render(camera, edgeTf(), settings(true, 10.0));
  EXPECT_GT(loose.stats.slotsStrided, 0u);
  EXPECT_LT(loose.stats.samplesPerRay, edge.stats.samplesPerRay);
  // And the edge is still rendered as accurately as with the fixed step.
  ReferenceSettings rs{kSize, kSize};
  rs.stepVoxels = 0.125;
  const Image truth = scene.reference.render(camera, edgeTf(), rs);
  const Frame fixed = scene.renderer.render(camera, edgeTf(), settings(false));
  const ImageDiff dFixed = compareImages(fixed.image, truth);
  const ImageDiff dEdge = compareImages(edge.image, truth);
  std::printf("  edge tf: samples/ray flat %.1f edge %.1f loose %.1f; fixed %s | adaptive %s\n",
              flat.stats.samplesPerRay, edge.stats.samplesPerRay, loose.stats.samplesPerRay,
              dFixed.toString().c_str(), dEdge.toString().c_str());
  EXPECT_GT(dEdge.psnr, dFixed.psnr - 1.0);
  expectNoGlErrors();
}

// With pre-integration and with jitter, adaptive sampling keeps the fixed
// step's accuracy (within the same stated 1 dB) and draws no NaN.
TEST(AdaptiveSampling, CombinesWithPreintegrationAndJitter) {
  HalfAndHalf scene;
  const TransferFunction tf = flatTf();
  const Camera camera = HalfAndHalf::whole();
  ReferenceSettings rs{kSize, kSize};
  rs.stepVoxels = 0.125;
  const Image truth = scene.reference.render(camera, tf, rs);
  for (const bool preintegration : {true, false}) {
    RenderSettings fixed = settings(false), adaptive = settings(true);
    fixed.preintegration = adaptive.preintegration = preintegration;
    fixed.jitter = adaptive.jitter = !preintegration;
    const Frame a = renderConverged(scene.renderer, camera, tf, fixed);
    const Frame b = renderConverged(scene.renderer, camera, tf, adaptive);
    ASSERT_FALSE(anyNonFinite(b.image));
    const ImageDiff dFixed = compareImages(a.image, truth);
    const ImageDiff dAdaptive = compareImages(b.image, truth);
    std::printf("  %s: samples/ray fixed %.1f adaptive %.1f; fixed %s | adaptive %s\n",
                preintegration ? "pre-integrated" : "jittered", a.stats.samplesPerRay,
                b.stats.samplesPerRay, dFixed.toString().c_str(), dAdaptive.toString().c_str());
    EXPECT_LT(b.stats.samplesPerRay, 0.6 * a.stats.samplesPerRay);
    EXPECT_GT(dAdaptive.psnr, dFixed.psnr - 1.0);
  }
  expectNoGlErrors();
}

// A single bright voxel in a transparent volume does not vanish: its
// sub-blocks' range spans the transfer function's ramp, so they keep the step.
TEST(AdaptiveSampling, SingleBrightVoxelDoesNotVanish) {
  TestDir dir;
  auto store = buildVolume(dir, {32, 32, 32}, [](auto x, auto y, auto z) -> std::uint8_t {
    return x == 13 && y == 17 && z == 9 ? 255 : 0;
  });
  Renderer renderer(glContext(), store, codecs());
  const TransferFunction tf = fixedTf({{0.0, {1, 1, 1, 0}}, {1.0, {1, 1, 1, 1}}});
  Camera camera;
  camera.projection = Projection::kOrthographic;
  camera.target = {13.5, 17.5, 16};
  camera.eye = {13.5, 17.5, 100};
  camera.orthoHeight = 8;
  auto peak = [](const Image& image) {
    float m = 0;
    for (std::size_t i = 3; i < image.rgba.size(); i += 4) m = std::max(m, image.rgba[i]);
    return m;
  };
  const Frame fixed = renderConverged(renderer, camera, tf, settings(false));
  const Frame adaptive = renderConverged(renderer, camera, tf, settings(true, 0.05));
  EXPECT_GT(peak(fixed.image), 0.1f);
  EXPECT_NEAR(peak(adaptive.image), peak(fixed.image), 1e-4f);
  expectNoGlErrors();
}

}  // namespace
}  // namespace volstream::render
