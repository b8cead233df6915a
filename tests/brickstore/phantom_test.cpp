#include <volstream/brickstore/phantom.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <numbers>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/volume_stats.h>

#include "test_dir.h"

namespace volstream::brickstore {
namespace {

TEST(PhantomSpec, ParsesKindDimsAndType) {
  auto spec = parsePhantomSpec("phantom:marschner-lobb:41x42x43:f32");
  ASSERT_TRUE(spec);
  EXPECT_EQ(spec->kind, PhantomKind::kMarschnerLobb);
  EXPECT_EQ(spec->dims, (Dims{41, 42, 43}));
  EXPECT_EQ(spec->type, VoxelType::kF32);
  EXPECT_EQ(spec->toString(), "phantom:marschner-lobb:41x42x43:f32");
}

TEST(PhantomSpec, DefaultsToU8AndIgnoresNonPhantomInputs) {
  EXPECT_EQ(parsePhantomSpec("phantom:cloud:8x8x8")->type, VoxelType::kU8);
  EXPECT_FALSE(parsePhantomSpec("scan.nii.gz"));
}

TEST(PhantomSpec, RejectsMalformedSpecsWithTheReason) {
  auto expectError = [](const char* spec, Errc code, const char* fragment) {
    try {
      parsePhantomSpec(spec);
      ADD_FAILURE() << spec << " was accepted";
    } catch (const Error& e) {
      EXPECT_EQ(e.errc(), code) << spec;
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  expectError("phantom:teapot:8x8x8", Errc::kInvalidArgument, "unknown phantom kind 'teapot'");
  expectError("phantom:cloud:8x8", Errc::kInvalidArgument, "bad dimensions '8x8'");
  expectError("phantom:cloud:8x8x8:u32", Errc::kInvalidArgument, "unknown voxel type 'u32'");
  expectError("phantom:cloud:0x8x8", Errc::kInvalidArgument, "zero extent");
  expectError("phantom:cloud:1000000000x8x8", Errc::kDimensionsTooLarge, "per axis");
}

// Marschner-Lobb and cloud at voxel centres.
TEST(Phantom, SourceSamplesTheAnalyticFunctionAtVoxelCentres) {
  for (PhantomKind kind : {PhantomKind::kMarschnerLobb, PhantomKind::kCloud}) {
    const Dims d{37, 29, 23};
    auto source = makePhantomSource({kind, d, VoxelType::kF32});
    auto bytes = testing::readWhole(*source);
    const float* v = reinterpret_cast<const float*>(bytes.data());
    const auto centre = [](std::uint64_t i, std::uint64_t n) { return (2.0 * i + 1) / n - 1; };
    std::size_t i = 0;
    for (std::uint64_t z = 0; z < d.z; ++z)
      for (std::uint64_t y = 0; y < d.y; ++y)
        for (std::uint64_t x = 0; x < d.x; ++x, ++i)
          ASSERT_NEAR(v[i], phantomValue(kind, centre(x, d.x), centre(y, d.y), centre(z, d.z)),
                      1e-6)
              << toString(kind) << " at " << x << "," << y << "," << z;
  }
}

// Shepp-Logan through a Gaussian point-spread function of 0.7 voxels
// (phantom.h), checked against what a blur must do, not against its formula.
class SheppLoganBlur : public ::testing::Test {
 protected:
  static constexpr Dims kDims{128, 112, 96};  // anisotropic voxels in [-1, 1]^3
  static constexpr double kSigma = 0.7;
  static double centre(std::uint64_t i, std::uint64_t n) { return (2.0 * i + 1) / n - 1; }
  static std::vector<float> voxels() {
    auto source = makePhantomSource({PhantomKind::kSheppLogan, kDims, VoxelType::kF32});
    auto bytes = testing::readWhole(*source);
    std::vector<float> v(bytes.size() / sizeof(float));
    std::memcpy(v.data(), bytes.data(), bytes.size());
    return v;
  }
  static float at(const std::vector<float>& v, std::uint64_t x, std::uint64_t y, std::uint64_t z) {
    return v[(z * kDims.y + y) * kDims.x + x];
  }
};

// Where no surface is within 4.5 sigma, a voxel is the analytic value at its
// centre; nearer, many voxels are partial.
TEST_F(SheppLoganBlur, FarFromSurfacesVoxelsAreTheAnalyticValueAndNearThemPartial) {
  const auto v = voxels();
  const double reach = 4.5 * kSigma + 1.0;  // in voxels, plus one for the diagonal
  std::size_t far = 0, partial = 0;
  for (std::uint64_t z = 0; z < kDims.z; z += 5)
    for (std::uint64_t y = 0; y < kDims.y; y += 5)
      for (std::uint64_t x = 0; x < kDims.x; x += 5) {
        const double cx = centre(x, kDims.x), cy = centre(y, kDims.y), cz = centre(z, kDims.z);
        const double c = phantomValue(PhantomKind::kSheppLogan, cx, cy, cz);
        bool uniform = true;  // the analytic value is c on a grid over the cube
        for (int k = -4; k <= 4 && uniform; ++k)
          for (int j = -4; j <= 4 && uniform; ++j)
            for (int i = -4; i <= 4 && uniform; ++i)
              uniform =
                  phantomValue(PhantomKind::kSheppLogan, cx + i * reach / 2.0 / kDims.x,
                               cy + j * reach / 2.0 / kDims.y, cz + k * reach / 2.0 / kDims.z) == c;
        const float got = at(v, x, y, z);
        if (uniform) {
          ++far;
          ASSERT_NEAR(got, c, 1e-5) << x << "," << y << "," << z;
        }
        partial += std::abs(got - c) > 1e-3;
      }
  EXPECT_GT(far, 3000u);
  EXPECT_GT(partial, 300u);
}

// Across the skull on the x axis (a flat surface there, normal along x), the
// profile is the Gaussian's CDF of the distance to the surface x = 0.69.
TEST_F(SheppLoganBlur, TheSkullEdgeOnTheXAxisIsTheGaussiansCdf) {
  const auto v = voxels();
  const std::uint64_t y = kDims.y / 2, z = kDims.z / 2;  // voxel centres at +-1/n of the axis
  std::size_t checked = 0;
  for (std::uint64_t x = kDims.x / 2; x < kDims.x; ++x) {
    // Distance in voxels beyond the outer surface; the inner one (-0.8,
    // x = 0.6624) is 1.8 voxels inside, so the two blurs overlap: both count.
    const double cx = centre(x, kDims.x);
    const auto phi = [](double d) { return 0.5 * std::erfc(d / (kSigma * std::sqrt(2.0))); };
    // Each surface's x at this row's y and z (the inner ellipsoid is centred
    // at y = -0.0184), in voxels.
    const double cy = centre(y, kDims.y), cz = centre(z, kDims.z);
    const auto surfaceX = [&](double a, double b, double c, double y0) {
      return a * std::sqrt(1 - (cy - y0) * (cy - y0) / (b * b) - cz * cz / (c * c));
    };
    const double outer = (cx - surfaceX(0.69, 0.92, 0.90, 0.0)) * kDims.x / 2;
    const double inner = (cx - surfaceX(0.6624, 0.874, 0.88, -0.0184)) * kDims.x / 2;
    if (std::abs(outer) > 6 && std::abs(inner) > 6) continue;
    const double want = phi(outer) - 0.8 * phi(inner);
    EXPECT_NEAR(at(v, x, y, z), want, 2e-3) << "x " << x << ", outer d " << outer;
    ++checked;
  }
  EXPECT_GE(checked, 12u);
}

// A blur moves value across surfaces but keeps its integral: the voxels sum
// to the phantom's sum of rho * volume, as the unblurred centre samples do,
// up to the surfaces' curvature.
TEST_F(SheppLoganBlur, TheBlurKeepsThePhantomsIntegral) {
  const auto v = voxels();
  double sum = 0;
  for (float f : v) sum += f;
  const double voxelVolume = 8.0 / double(kDims.x * kDims.y * kDims.z);
  // Kak & Slaney's table (phantom.cpp): rho * (4/3) pi a b c per ellipsoid.
  constexpr double kAbcRho[][4] = {{0.69, 0.92, 0.90, 1.0},   {0.6624, 0.874, 0.88, -0.8},
                                   {0.41, 0.16, 0.21, -0.2},  {0.31, 0.11, 0.22, -0.2},
                                   {0.21, 0.25, 0.5, 0.1},    {0.046, 0.046, 0.046, 0.1},
                                   {0.046, 0.023, 0.02, 0.1}, {0.046, 0.023, 0.02, 0.1},
                                   {0.056, 0.04, 0.1, 0.1},   {0.056, 0.056, 0.1, 0.2}};
  double want = 0;
  for (const auto& e : kAbcRho) want += e[3] * 4.0 / 3.0 * std::numbers::pi * e[0] * e[1] * e[2];
  std::printf("[ info ] voxel sum %.6f, analytic %.6f (%.4f%%)\n", sum * voxelVolume, want,
              100.0 * (sum * voxelVolume / want - 1));
  EXPECT_NEAR(sum * voxelVolume / want, 1.0, 2e-3);
}

TEST(Phantom, IntegerTypesScaleTheUnitRangeToTheTypeRange) {
  auto f = makePhantomSource({PhantomKind::kSheppLogan, {16, 16, 16}, VoxelType::kF32});
  auto u = makePhantomSource({PhantomKind::kSheppLogan, {16, 16, 16}, VoxelType::kU16});
  auto fb = testing::readWhole(*f);
  auto ub = testing::readWhole(*u);
  const float* fv = reinterpret_cast<const float*>(fb.data());
  const std::uint16_t* uv = reinterpret_cast<const std::uint16_t*>(ub.data());
  for (std::size_t i = 0; i < 16 * 16 * 16; ++i)
    // The f32 phantom holds the value rounded to float, so allow one step.
    ASSERT_NEAR(double(uv[i]), double(fv[i]) * 65535.0, 1.0) << i;
}

TEST(Phantom, CloudIsMostlyEmptySpace) {
  auto source = makePhantomSource({PhantomKind::kCloud, {64, 64, 64}, VoxelType::kU8});
  auto bytes = testing::readWhole(*source);
  std::size_t zeros = 0;
  for (std::byte b : bytes) zeros += b == std::byte{0};
  const double emptyFraction = double(zeros) / double(bytes.size());
  EXPECT_GT(emptyFraction, 0.9);
  EXPECT_LT(emptyFraction, 0.999);  // but not empty
}

TEST(Phantom, SheppLoganSpansTheUnitRangeAndHasSoftTissueContrast) {
  auto source = makePhantomSource({PhantomKind::kSheppLogan, {64, 64, 64}, VoxelType::kF32});
  VolumeStats s = computeVolumeStats(*source);
  EXPECT_EQ(s.min, 0.0);
  // The skull (1.0) is 0.9 voxels thin on the x axis at 64^3: blurred, it
  // peaks below 1; no value leaves the unit range.
  EXPECT_GT(s.max, 0.85);
  EXPECT_LE(s.max, 1.0);
  EXPECT_EQ(s.nanCount, 0u);
}

TEST(Phantom, HugePhantomsOpenWithoutAllocatingTheVolume) {
  // 4096^3 u8 would be 64 GiB; opening and reading one slice must be cheap.
  auto source = makePhantomSource({PhantomKind::kCloud, {4096, 4096, 4096}, VoxelType::kU8});
  std::vector<std::byte> slice(source->desc().sliceBytes());
  source->readSlab(2048, 1, slice);
  std::size_t nonzero = 0;
  for (std::byte b : slice) nonzero += b != std::byte{0};
  EXPECT_GT(nonzero, 0u);
}

}  // namespace
}  // namespace volstream::brickstore
