// Numerical hard cases of the ray caster (issue 10, "Hard cases"), each the GPU
// against the CPU reference implementing the same method, with no NaN in any
// pixel: non-finite voxels, values spanning 60 decades, anisotropic spacing,
// degenerate volume shapes, a camera on brick boundaries inside the volume,
// and transfer functions that show nothing or everything.
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/store.h>
#include <volstream/render/camera.h>
#include <volstream/render/image.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

#include "brickstore_testing.h"
#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using testing::renderConverged;
using volstream::testing::TestDir;

constexpr int kSize = 48;

/// Builds `values` (x fastest) into dir/name.vbs with bricks of `brick`.
template <typename T>
std::shared_ptr<const brickstore::Store> buildStore(const TestDir& dir, const std::string& name,
                                                    brickstore::Dims dims, std::vector<T> values,
                                                    std::uint32_t brick,
                                                    std::array<double, 3> spacing = {1, 1, 1}) {
  constexpr codec::VoxelType type =
      std::is_same_v<T, float> ? codec::VoxelType::kF32 : codec::VoxelType::kU8;
  volstream::testing::MemorySource<T> source(dims, type, std::move(values), spacing);
  brickstore::BuildOptions options;
  options.brickSize = brick;
  options.apron = 1;
  options.threads = 2;
  const std::string path = dir.file(name + ".vbs");
  brickstore::buildStore(source, path, options, codecs());
  return brickstore::Store::open(path);
}

RenderSettings fullResolution() {
  RenderSettings s;
  s.width = s.height = kSize;
  s.lodTolerancePx = 0;
  s.errorBudget = -1;
  return s;
}

std::size_t nonFinitePixels(const Image& image) {
  std::size_t n = 0;
  for (const float v : image.rgba) n += !std::isfinite(v);
  return n;
}

/// The GPU image of `camera` and its difference from the reference; asserts
/// that neither has a non-finite channel and that the GPU view converged.
struct Comparison {
  Frame gpu;
  Image reference;
  ImageDiff diff;
};
Comparison compare(const std::shared_ptr<const brickstore::Store>& store, const Camera& camera,
                   const TransferFunction& tf, RenderSettings s = fullResolution()) {
  Renderer renderer(glContext(), store, codecs());
  const ReferenceRenderer reference(*store, codecs());
  Comparison c;
  c.gpu = renderConverged(renderer, camera, tf, s);
  ReferenceSettings rs{s.width, s.height};
  rs.shading = s.shading;
  rs.preintegration = s.preintegration;
  c.reference = reference.render(camera, tf, rs);
  c.diff = compareImages(c.gpu.image, c.reference);
  EXPECT_EQ(c.gpu.stats.completeness, 1.0);
  EXPECT_EQ(nonFinitePixels(c.gpu.image), 0u) << "GPU";
  EXPECT_EQ(nonFinitePixels(c.reference), 0u) << "reference";
  return c;
}

/// A smooth field in [0, 1]: a blob in the middle of the box.
double blob(double x, double y, double z, const brickstore::Dims& d) {
  const double u = (x + 0.5) / double(d.x) - 0.5, v = (y + 0.5) / double(d.y) - 0.5,
               w = (z + 0.5) / double(d.z) - 0.5;
  return std::exp(-6.0 * (u * u + v * v + w * w));
}

/// The blob over every voxel of `d` (x fastest), as lo + scale * blob.
template <typename T>
std::vector<T> blobVolume(const brickstore::Dims& d, double lo = 0, double scale = 1) {
  std::vector<T> v(d.voxelCount());
  for (std::uint64_t i = 0; i < v.size(); ++i)
    v[i] = T(lo + scale * blob(double(i % d.x), double(i / d.x % d.y), double(i / (d.x * d.y)), d));
  return v;
}

TransferFunction ramp() {
  return TransferFunction::fromPoints(
      {{0.0, {0, 0, 0, 0}}, {0.5, {0.2, 0.4, 0.9, 0.05}}, {1.0, {1.0, 0.9, 0.6, 0.4}}});
}

// NaN and infinite voxels in a float volume: a sample that is not finite (any
// of its eight voxels NaN or infinite) is skipped, on the GPU and in the
// reference, unshaded, shaded and pre-integrated; no pixel is NaN.
TEST(HardCases, NanAndInfVoxelsGiveNoNanPixel) {
  TestDir dir;
  const brickstore::Dims d{24, 24, 24};
  std::vector<float> v = blobVolume<float>(d);
  for (std::uint64_t i = 0; i < v.size(); ++i) {
    if (i % 97 == 5) v[i] = std::numeric_limits<float>::quiet_NaN();
    if (i % 389 == 7) v[i] = std::numeric_limits<float>::infinity();
    if (i % 401 == 11) v[i] = -std::numeric_limits<float>::infinity();
  }
  const auto store = buildStore(dir, "nan", d, v, 8);
  EXPECT_GT(store->header().nanCount, 0u);
  EXPECT_GT(store->header().infCount, 0u);
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 8);
  for (const auto& [shading, preintegration] :
       {std::pair{false, false}, {true, false}, {false, true}}) {
    RenderSettings s = fullResolution();
    s.shading = shading;
    s.preintegration = preintegration;
    const Comparison c = compare(store, camera, ramp(), s);
    std::printf("  NaN/Inf voxels%s%s: %s\n", shading ? ", shaded" : "",
                preintegration ? ", pre-integrated" : "", c.diff.toString().c_str());
    EXPECT_GT(coverage(c.reference), 0.1);
    // Measured 54.4 / 52.3 / 48.6 dB (pre-integrated: neither segment that
    // touches a skipped sample draws, in both renderers).
    EXPECT_GT(c.diff.psnr, preintegration ? 45.0 : 48.0);
  }
  expectNoGlErrors();
}

// Values from 1e-30 to 1e30 (60 decades along x): neither the classification
// nor the atlas formats overflow, and the image is the reference's.
TEST(HardCases, ValuesSpanningSixtyDecadesStayFinite) {
  TestDir dir;
  const brickstore::Dims d{32, 16, 16};
  std::vector<float> v(d.voxelCount());
  for (std::uint64_t i = 0; i < v.size(); ++i)
    v[i] = float(std::pow(10.0, -30.0 + 60.0 * double(i % d.x) / double(d.x - 1)));
  const auto store = buildStore(dir, "decades", d, v, 8);
  EXPECT_FLOAT_EQ(float(store->header().valueMax), 1e30f);
  const Comparison c = compare(store, orbitCamera(worldBox(store->header()), 0, 8), ramp());
  std::printf("  1e-30 .. 1e30: %s\n", c.diff.toString().c_str());
  EXPECT_GT(coverage(c.reference), 0.05);
  EXPECT_GT(c.diff.psnr, 40.0);
  expectNoGlErrors();
}

// Spacing 0.2 : 1 : 5: steps are in the smallest spacing, bricks are boxes of
// very different sides in world units, and the GPU still matches.
TEST(HardCases, AnisotropicSpacingMatchesTheReference) {
  TestDir dir;
  const brickstore::Dims d{40, 24, 8};
  const std::vector<std::uint8_t> v = blobVolume<std::uint8_t>(d, 0, 255);
  const auto store = buildStore(dir, "aniso", d, v, 8, {0.2, 1.0, 5.0});
  const Comparison c = compare(store, orbitCamera(worldBox(store->header()), 1, 8), ramp());
  std::printf("  spacing 0.2:1:5: %s\n", c.diff.toString().c_str());
  EXPECT_GT(coverage(c.reference), 0.1);
  EXPECT_GT(c.diff.psnr, 40.0);
  expectNoGlErrors();
}

// A 1x1xN column and a single voxel: one brick of one voxel's width, all apron.
TEST(HardCases, OneByOneByNAndSingleVoxelVolumesRender) {
  TestDir dir;
  const TransferFunction opaque =
      TransferFunction::fromPoints({{0.0, {1, 1, 1, 0.6}}, {1.0, {1, 0.5, 0.2, 0.9}}});
  for (const brickstore::Dims d : {brickstore::Dims{1, 1, 40}, brickstore::Dims{1, 1, 1}}) {
    SCOPED_TRACE(d.toString());
    std::vector<std::uint8_t> v(d.voxelCount());
    for (std::uint64_t i = 0; i < v.size(); ++i) v[i] = std::uint8_t(100 + i * 3);
    const auto store = buildStore(dir, "thin" + std::to_string(d.z), d, v, 8);
    const Box3 box = worldBox(store->header());
    Camera camera;  // close enough that the column is several pixels wide
    camera.target = {0.5, 0.5, double(d.z) / 2};
    camera.eye = {4.0, 3.0, double(d.z) / 2 + 1};
    camera.up = {0, 0, 1};
    camera.fovYDegrees = d.z > 1 ? 100 : 30;
    const Comparison c = compare(store, camera, opaque);
    std::printf("  %s: %s, coverage %.3f\n", d.toString().c_str(), c.diff.toString().c_str(),
                coverage(c.reference));
    EXPECT_GT(coverage(c.gpu.image), 0.002) << box.lo[0];
    EXPECT_GT(c.diff.psnr, 35.0);
  }
  expectNoGlErrors();
}

// The eye inside the volume exactly on brick boundaries: on a corner shared
// by eight bricks, and on a face plane between two.
TEST(HardCases, CameraOnBrickBoundariesInsideTheVolume) {
  TestDir dir;
  const brickstore::Dims d{32, 32, 32};
  const std::vector<std::uint8_t> v = blobVolume<std::uint8_t>(d, 0, 255);
  const auto store = buildStore(dir, "inside", d, v, 8);
  Camera corner;
  corner.eye = {16, 16, 16};  // brick corner (bricks of 8 voxels, spacing 1)
  corner.target = {30, 25, 21};
  corner.up = {0, 0, 1};
  corner.fovYDegrees = 80;
  Camera face = corner;
  face.eye = {8, 13.3, 19.7};  // on the plane x = 8
  face.target = {30, 14, 20};
  for (const Camera& camera : {corner, face}) {
    const Comparison c = compare(store, camera, ramp());
    std::printf("  eye %s: %s\n", camera.toString().c_str(), c.diff.toString().c_str());
    EXPECT_GT(coverage(c.reference), 0.5);
    EXPECT_GT(c.diff.psnr, 40.0) << camera.toString();
  }
  expectNoGlErrors();
}

// An all-transparent TF draws and uploads nothing; an all-opaque one ends
// every ray after its first samples (early ray termination).
TEST(HardCases, TransparentTfUploadsNothingAndOpaqueTfStopsAtOnce) {
  TestDir dir;
  const brickstore::Dims d{32, 32, 32};
  const std::vector<std::uint8_t> v = blobVolume<std::uint8_t>(d, 1, 254);
  const auto store = buildStore(dir, "tf", d, v, 8);
  const Camera camera = orbitCamera(worldBox(store->header()), 2, 8);

  Renderer renderer(glContext(), store, codecs());
  const TransferFunction none =
      TransferFunction::fromPoints({{0.0, {1, 1, 1, 0}}, {1.0, {1, 1, 1, 0}}});
  const Frame empty = renderer.render(camera, none, fullResolution());
  EXPECT_EQ(empty.stats.uploads, 0u);
  EXPECT_EQ(empty.stats.bricksDrawn, 0u);
  EXPECT_EQ(coverage(empty.image), 0.0);

  const TransferFunction wall =
      TransferFunction::fromPoints({{0.0, {0.3, 0.6, 0.9, 1}}, {1.0, {0.9, 0.6, 0.3, 1}}});
  RenderSettings s = fullResolution();
  const Comparison c = compare(store, camera, wall, s);
  std::printf("  opaque TF: %s, %.2f samples per ray\n", c.diff.toString().c_str(),
              c.gpu.stats.samplesPerRay);
  EXPECT_GT(c.gpu.stats.rays, 0u);
  EXPECT_LE(c.gpu.stats.samplesPerRay, 2.0);
  EXPECT_GT(coverage(c.gpu.image, 0.99f), 0.3);
  EXPECT_GT(c.diff.psnr, 40.0);
  expectNoGlErrors();
}

// Early ray termination completes the ray: the transmittance left when the
// opacity passes the threshold takes the colour of the sample that passed it.
// Through a homogeneous volume that is the reference's colour exactly, where
// dropping it would leave the pixel 1 - ERT short (here 0.1: 20 dB).
TEST(HardCases, EarlyRayTerminationCompletesTheRayWithItsLastSample) {
  TestDir dir;
  const brickstore::Dims d{32, 32, 32};
  const auto store =
      buildStore(dir, "uniform", d, std::vector<std::uint8_t>(d.voxelCount(), 200), 8);
  // Orthographic along z through the whole depth: every ray crosses 32
  // voxels, to an opacity of 1 - 0.7^32 in the reference.
  Camera camera;
  camera.projection = Projection::kOrthographic;
  camera.target = {16, 16, 16};
  camera.eye = {16, 16, 80};
  camera.orthoHeight = 24;
  const TransferFunction tf =
      TransferFunction::fromPoints({{0.0, {1.0, 0.5, 0.25, 0.3}}, {1.0, {1.0, 0.5, 0.25, 0.3}}});
  RenderSettings s = fullResolution();
  s.ertThreshold = 0.9;
  const Comparison c = compare(store, camera, tf, s);
  std::printf("  ERT 0.9 through a uniform volume: %s, %.2f samples per ray\n",
              c.diff.toString().c_str(), c.gpu.stats.samplesPerRay);
  EXPECT_LE(c.gpu.stats.samplesPerRay, 16.0);  // terminated: 32 voxels are 64 steps
  EXPECT_GT(c.diff.psnr, 60.0);
  EXPECT_LT(c.diff.maxError, 1e-3);
  expectNoGlErrors();
}

}  // namespace
}  // namespace volstream::render
