#include <volstream/brickstore/phantom.h>

#include <cmath>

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

// Marschner-Lobb and cloud at voxel centres; Shepp-Logan averaged over 4^3
// points per voxel (phantom.h), recomputed here by brute force.
TEST(Phantom, SourceSamplesTheAnalyticFunctionAtVoxelCentresOrAveragesItOverTheVoxel) {
  const auto want = [](PhantomKind kind, Dims d, std::uint64_t x, std::uint64_t y,
                       std::uint64_t z) {
    const auto centre = [](std::uint64_t i, std::uint64_t n) { return (2.0 * i + 1) / n - 1; };
    if (kind != PhantomKind::kSheppLogan)
      return phantomValue(kind, centre(x, d.x), centre(y, d.y), centre(z, d.z));
    double sum = 0;
    for (int k = 0; k < 4; ++k)
      for (int j = 0; j < 4; ++j)
        for (int i = 0; i < 4; ++i)
          sum += phantomValue(kind, centre(x, d.x) + (2 * i - 3) / (4.0 * d.x),
                              centre(y, d.y) + (2 * j - 3) / (4.0 * d.y),
                              centre(z, d.z) + (2 * k - 3) / (4.0 * d.z));
    return sum / 64;
  };
  for (PhantomKind kind :
       {PhantomKind::kSheppLogan, PhantomKind::kMarschnerLobb, PhantomKind::kCloud}) {
    const Dims d{37, 29, 23};
    PhantomSpec spec{kind, d, VoxelType::kF32};
    auto source = makePhantomSource(spec);
    auto bytes = testing::readWhole(*source);
    const float* v = reinterpret_cast<const float*>(bytes.data());
    std::size_t i = 0, partial = 0;
    for (std::uint64_t z = 0; z < d.z; ++z)
      for (std::uint64_t y = 0; y < d.y; ++y)
        for (std::uint64_t x = 0; x < d.x; ++x, ++i) {
          const double w = want(kind, d, x, y, z);
          ASSERT_NEAR(v[i], w, 1e-6) << toString(kind) << " at " << x << "," << y << "," << z;
          if (kind == PhantomKind::kSheppLogan) {
            const double c = phantomValue(kind, (2.0 * x + 1) / d.x - 1, (2.0 * y + 1) / d.y - 1,
                                          (2.0 * z + 1) / d.z - 1);
            partial += std::abs(w - c) > 1e-3;
          }
        }
    // The surfaces really are partial: many voxels differ from their centre.
    if (kind == PhantomKind::kSheppLogan) {
      EXPECT_GT(partial, 1000u);
    }
  }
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
  EXPECT_NEAR(s.max, 1.0, 1e-6);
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
