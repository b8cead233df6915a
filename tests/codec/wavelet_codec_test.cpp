// The "wavelet" codec (brickstore/FORMAT.md, "wavelet (id 3)"): the max_error
// guarantee on every voxel of every test brick for all types and several
// bounds, the PSNR target, the lossless mode, non-finite voxels, parameters,
// and payloads built by hand from the spec. The codec-independent hostile
// input checks run in codec_conformance_test.cpp.
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "codec_testing.h"

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/metrics.h>

namespace volstream::codec {
namespace {

using Bytes = std::vector<std::byte>;

std::unique_ptr<Codec> wavelet(const CodecParams& params = {}) {
  return CodecRegistry::withBuiltins().create("wavelet", params);
}

using testing::field;
using testing::get;
using testing::put;

struct Brick {
  std::string name;
  Bytes voxels;
};

// The test bricks: random, smooth, constant, step edge, single-voxel spike,
// noisy smooth (MRI-like), and for f32 NaN/Inf mixes.
std::vector<Brick> testBricks(const BrickShape& s) {
  std::mt19937_64 rng(1234);
  std::uniform_real_distribution<double> unit(0, 1);
  std::normal_distribution<double> noise(0, 0.01);
  std::vector<Brick> bricks;
  bricks.push_back({"random", field(s, [&](double, double, double) { return unit(rng); })});
  bricks.push_back({"smooth", field(s, [](double x, double y, double z) {
                      return 0.5 +
                             0.4 * std::sin(0.21 * x) * std::cos(0.17 * y) * std::sin(0.13 * z + 1);
                    })});
  bricks.push_back({"constant", field(s, [](double, double, double) { return 0.3; })});
  bricks.push_back(
      {"step_edge", field(s, [&s](double x, double, double) { return x < s.nx / 2 ? 0.1 : 0.9; })});
  bricks.push_back({"spike", field(s, [&s](double x, double y, double z) {
                      return x == s.nx / 2 && y == s.ny / 2 && z == s.nz / 2 ? 1.0 : 0.0;
                    })});
  bricks.push_back({"noisy", field(s, [&](double x, double y, double z) {
                      return 0.4 + 0.2 * std::cos(0.1 * (x + y)) + 0.1 * std::sin(0.3 * z) +
                             noise(rng);
                    })});
  if (s.type == VoxelType::kF32) {
    Brick nan{"nan_inf", field(s, [](double x, double y, double) { return 0.5 + 0.01 * x * y; })};
    const float special[] = {std::numeric_limits<float>::quiet_NaN(),
                             std::bit_cast<float>(0xFFC12345u), std::bit_cast<float>(0x7F800001u),
                             std::numeric_limits<float>::infinity(),
                             -std::numeric_limits<float>::infinity()};
    for (std::size_t i = 0; i < s.voxelCount(); i += 7) put(nan.voxels, i, special[(i / 7) % 5]);
    bricks.push_back(std::move(nan));
    Brick allNan{"all_nan", Bytes(s.byteSize())};
    for (std::size_t i = 0; i < s.voxelCount(); ++i)
      put(allNan.voxels, i, std::numeric_limits<float>::quiet_NaN());
    bricks.push_back(std::move(allNan));
    Brick huge{"huge_range", field(s, [](double x, double, double) { return x / 40; })};
    const float extremes[] = {3.0e38f, -1.0e30f, 1.0e-30f};
    for (std::size_t i = 0; i < std::min<std::size_t>(3, s.voxelCount()); ++i)
      put(huge.voxels, i, extremes[i]);
    bricks.push_back(std::move(huge));
  }
  return bricks;
}

const VoxelType kTypes[] = {VoxelType::kU8, VoxelType::kU16, VoxelType::kI16, VoxelType::kF32};

std::vector<BrickShape> testShapes(VoxelType type) {
  return {{type, 36, 36, 36}, {type, 20, 20, 20}, {type, 1, 1, 1},
          {type, 5, 7, 3},    {type, 2, 1, 9},    {type, 1, 1, 64}};
}

// Non-finite voxels must come back with their exact bits.
void expectNonFiniteBitExact(const BrickShape& s, const Bytes& original, const Bytes& decoded) {
  if (s.type != VoxelType::kF32) return;
  for (std::size_t i = 0; i < s.voxelCount(); ++i) {
    const float v = get<float>(original, i);
    if (!std::isfinite(v)) {
      ASSERT_EQ(get<std::uint32_t>(decoded, i), get<std::uint32_t>(original, i)) << "voxel " << i;
    }
  }
}

Bytes roundTrip(const Codec& codec, const BrickShape& s, const Bytes& voxels) {
  const Bytes payload = codec.encode(s, voxels);
  Bytes decoded(s.byteSize());
  EXPECT_EQ(codec.decode(s, payload, decoded), std::error_code());
  return decoded;
}

// ---------------------------------------------------------------------------
// max_error: a guarantee on every voxel.

TEST(WaveletMaxError, HoldsOnEveryVoxelOfEveryTestBrick) {
  for (VoxelType type : kTypes)
    for (const BrickShape& shape : testShapes(type))
      for (double e : {0.5, 1.0, 3.0, 17.5}) {
        // On f32 the voxels span 1000, so also a bound that is small against it.
        // The bound is the value the codec parses from its text.
        const std::string text = std::to_string(type == VoxelType::kF32 ? e * 0.01 : e);
        const double bound = std::stod(text);
        const auto codec = wavelet({{"max_error", text}});
        for (const Brick& brick : testBricks(shape)) {
          SCOPED_TRACE(brick.name + " " + shape.toString() + " max_error " + std::to_string(bound));
          const Bytes decoded = roundTrip(*codec, shape, brick.voxels);
          const BrickError err = measureError(shape, brick.voxels, decoded);
          EXPECT_LE(err.maxAbsError, bound) << err.toString();
          EXPECT_EQ(err.nanMismatches, 0u);
          EXPECT_EQ(err.infMismatches, 0u);
          expectNonFiniteBitExact(shape, brick.voxels, decoded);
        }
      }
}

TEST(WaveletMaxError, BelowOneIsLosslessOnIntegerTypes) {
  for (VoxelType type : {VoxelType::kU8, VoxelType::kU16, VoxelType::kI16}) {
    const BrickShape shape{type, 20, 20, 20};
    for (const char* e : {"0.1", "0.5", "0.99"})
      for (const Brick& brick : testBricks(shape)) {
        SCOPED_TRACE(brick.name + " " + shape.toString());
        EXPECT_TRUE(roundTrip(*wavelet({{"max_error", e}}), shape, brick.voxels) == brick.voxels);
      }
  }
}

TEST(WaveletMaxError, HoldsForEveryLevelCount) {
  for (int levels = 0; levels <= 8; ++levels) {
    const BrickShape shape{VoxelType::kU16, 36, 20, 9};
    const auto codec = wavelet({{"max_error", "40"}, {"levels", std::to_string(levels)}});
    for (const Brick& brick : testBricks(shape)) {
      SCOPED_TRACE(brick.name + " levels " + std::to_string(levels));
      const Bytes decoded = roundTrip(*codec, shape, brick.voxels);
      EXPECT_LE(measureError(shape, brick.voxels, decoded).maxAbsError, 40.0);
    }
  }
}

TEST(WaveletMaxError, HoldsForExtremeBoundsAndRanges) {
  // Bounds beyond every value, and below the binary32 resolution of the voxels.
  struct Case {
    VoxelType type;
    const char* e;
    double scale;  // multiplies the f32 test values
  };
  for (const Case& c : {Case{VoxelType::kU16, "40000", 1}, Case{VoxelType::kI16, "1e300", 1},
                        Case{VoxelType::kU8, "255", 1}, Case{VoxelType::kF32, "1e30", 1},
                        Case{VoxelType::kF32, "1e-30", 1}, Case{VoxelType::kF32, "1e-40", 1e-36},
                        Case{VoxelType::kF32, "3e38", 1e35}}) {
    const BrickShape shape{c.type, 20, 20, 20};
    const auto codec = wavelet({{"max_error", c.e}});
    for (Brick& brick : testBricks(shape)) {
      SCOPED_TRACE(brick.name + " " + shape.toString() + " max_error " + c.e);
      if (c.type == VoxelType::kF32)
        for (std::size_t i = 0; i < shape.voxelCount(); ++i)
          put(brick.voxels, i, float(double(get<float>(brick.voxels, i)) * c.scale));
      const Bytes decoded = roundTrip(*codec, shape, brick.voxels);
      const BrickError err = measureError(shape, brick.voxels, decoded);
      EXPECT_LE(err.maxAbsError, std::stod(c.e)) << err.toString();
      EXPECT_EQ(err.nanMismatches + err.infMismatches, 0u) << err.toString();
    }
  }
}

TEST(WaveletPsnr, HandlesTinyAndHugeRanges) {
  for (double scale : {1e-36, 1e-20, 1e20, 3e35}) {
    const BrickShape shape{VoxelType::kF32, 20, 20, 20};
    Bytes voxels = testBricks(shape)[5].voxels;
    for (std::size_t i = 0; i < shape.voxelCount(); ++i)
      put(voxels, i, float(double(get<float>(voxels, i)) * scale));
    for (const char* p : {"20", "60"}) {
      SCOPED_TRACE(std::to_string(scale) + " psnr " + p);
      const Bytes decoded = roundTrip(*wavelet({{"psnr", p}}), shape, voxels);
      EXPECT_GE(measureError(shape, voxels, decoded).psnr, std::stod(p));
    }
  }
}

TEST(WaveletMaxError, CompressesASmoothBrickWellBelowZstd) {
  const BrickShape shape{VoxelType::kU16, 36, 36, 36};
  const Bytes voxels = testBricks(shape)[1].voxels;  // smooth
  const auto registry = CodecRegistry::withBuiltins();
  const std::size_t lossless =
      registry.create("zstd", {{"level", "19"}})->encode(shape, voxels).size();
  const std::size_t lossy = wavelet({{"max_error", "16"}})->encode(shape, voxels).size();
  EXPECT_LT(lossy * 8, lossless) << lossy << " vs zstd " << lossless;
}

// ---------------------------------------------------------------------------
// psnr: the brick's PSNR reaches the target.

TEST(WaveletPsnr, ReachesTheTargetOnEveryTestBrick) {
  for (VoxelType type : kTypes)
    for (const BrickShape& shape : {BrickShape{type, 36, 36, 36}, BrickShape{type, 5, 7, 3}})
      for (double target : {25.0, 40.0, 55.0}) {
        const auto codec = wavelet({{"psnr", std::to_string(target)}});
        for (const Brick& brick : testBricks(shape)) {
          SCOPED_TRACE(brick.name + " " + shape.toString() + " psnr " + std::to_string(target));
          const Bytes decoded = roundTrip(*codec, shape, brick.voxels);
          const BrickError err = measureError(shape, brick.voxels, decoded);
          EXPECT_GE(err.psnr, target) << err.toString();
          expectNonFiniteBitExact(shape, brick.voxels, decoded);
        }
      }
}

TEST(WaveletPsnr, UsesTheGivenRange) {
  const BrickShape shape{VoxelType::kU8, 36, 36, 36};
  const Bytes voxels = testBricks(shape)[5].voxels;  // noisy
  const double range = 1000;                         // larger than the brick's
  const Bytes decoded =
      roundTrip(*wavelet({{"psnr", "45"}, {"range", std::to_string(range)}}), shape, voxels);
  const BrickError err = measureError(shape, voxels, decoded);
  EXPECT_GE(20 * std::log10(range / err.rmsError), 45.0) << err.toString();
  EXPECT_LT(err.psnr, 45.0) << "the brick's own range should give a lower PSNR here";
}

TEST(WaveletPsnr, HigherTargetsCostMoreBits) {
  const BrickShape shape{VoxelType::kF32, 36, 36, 36};
  const Bytes voxels = testBricks(shape)[5].voxels;
  std::size_t previous = 0;
  for (const char* p : {"30", "40", "50", "60"}) {
    const std::size_t size = wavelet({{"psnr", p}})->encode(shape, voxels).size();
    EXPECT_GT(size, previous) << "psnr " << p;
    previous = size;
  }
}

// ---------------------------------------------------------------------------
// lossless.

TEST(WaveletLossless, KeepsEveryBitOfEveryTestBrick) {
  const auto codec = wavelet({{"mode", "lossless"}});
  EXPECT_TRUE(codec->lossless());
  EXPECT_FALSE(wavelet()->lossless());
  for (VoxelType type : kTypes)
    for (const BrickShape& shape : testShapes(type))
      for (const Brick& brick : testBricks(shape)) {
        SCOPED_TRACE(brick.name + " " + shape.toString());
        EXPECT_TRUE(roundTrip(*codec, shape, brick.voxels) == brick.voxels);
      }
}

TEST(WaveletLossless, KeepsRandomFloatBitPatterns) {
  const BrickShape shape{VoxelType::kF32, 12, 9, 7};
  std::mt19937 rng(5);
  Bytes voxels(shape.byteSize());
  for (std::size_t i = 0; i < shape.voxelCount(); ++i) put(voxels, i, std::uint32_t(rng()));
  EXPECT_TRUE(roundTrip(*wavelet({{"mode", "lossless"}}), shape, voxels) == voxels);
}

TEST(WaveletLossless, BeatsRawOnASmoothBrick) {
  // Integer bricks halve at least; f32 keeps its low mantissa bits, which are noise.
  for (VoxelType type : kTypes) {
    const BrickShape shape{type, 36, 36, 36};
    const Bytes voxels = testBricks(shape)[1].voxels;
    const double limit = type == VoxelType::kF32 ? 0.8 : 0.5;
    EXPECT_LT(double(wavelet({{"mode", "lossless"}})->encode(shape, voxels).size()),
              limit * double(voxels.size()))
        << toString(type);
  }
}

// ---------------------------------------------------------------------------
// Determinism and decoding with any instance.

TEST(WaveletCodec, DecodesWithTheDefaultInstanceWhateverTheEncoderSettings) {
  const BrickShape shape{VoxelType::kI16, 20, 20, 20};
  const Bytes voxels = testBricks(shape)[5].voxels;
  for (const CodecParams& params :
       {CodecParams{{"psnr", "33"}}, CodecParams{{"max_error", "9"}, {"levels", "2"}},
        CodecParams{{"mode", "lossless"}}}) {
    const auto encoder = wavelet(params);
    const Bytes payload = encoder->encode(shape, voxels);
    Bytes a(shape.byteSize()), b(shape.byteSize());
    ASSERT_EQ(encoder->decode(shape, payload, a), std::error_code());
    ASSERT_EQ(wavelet()->decode(shape, payload, b), std::error_code());
    EXPECT_TRUE(a == b);
  }
}

// ---------------------------------------------------------------------------
// Parameters.

TEST(WaveletParameters, RejectsBadOnesByName) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  for (const CodecParams& params :
       {CodecParams{{"quality", "3"}}, CodecParams{{"mode", "lossy2"}},
        CodecParams{{"max_error", "0"}}, CodecParams{{"max_error", "-1"}},
        CodecParams{{"max_error", "nan"}}, CodecParams{{"max_error", "inf"}},
        CodecParams{{"psnr", "0.5"}}, CodecParams{{"psnr", "201"}},
        CodecParams{{"max_error", "1"}, {"psnr", "40"}}, CodecParams{{"range", "10"}},
        CodecParams{{"psnr", "40"}, {"range", "0"}},
        CodecParams{{"mode", "lossless"}, {"psnr", "40"}},
        CodecParams{{"mode", "lossless"}, {"max_error", "1"}}, CodecParams{{"levels", "9"}},
        CodecParams{{"levels", "-1"}}, CodecParams{{"step", "0"}},
        CodecParams{{"step", "1"}, {"psnr", "40"}}, CodecParams{{"step", "1"}, {"max_error", "1"}},
        CodecParams{{"entropy", "lzma"}}}) {
    try {
      registry.create("wavelet", params);
      ADD_FAILURE() << "accepted " << params.begin()->first << "=" << params.begin()->second;
    } catch (const CodecError& e) {
      EXPECT_EQ(e.code(), Errc::kBadParameter);
      EXPECT_NE(std::string(e.what()).find("wavelet:"), std::string::npos) << e.what();
    }
  }
}

// ---------------------------------------------------------------------------
// Payloads from the spec (FORMAT.md "wavelet (id 3)").

Bytes bytesOf(std::initializer_list<unsigned> values) {
  Bytes out;
  for (unsigned v : values) out.push_back(std::byte(v));
  return out;
}

void append(Bytes& out, const Bytes& more) {
  out.insert(out.end(), more.begin(), more.end());
}

template <typename T>
Bytes bytesOfScalar(T v) {
  Bytes b(sizeof(T));
  std::memcpy(b.data(), &v, sizeof(T));
  return b;
}

// One zstd frame (RFC 8878) holding `content` (< 256 bytes) in a raw block.
Bytes rawZstdFrame(const Bytes& content) {
  Bytes f = bytesOf({0x28, 0xB5, 0x2F, 0xFD, 0x20, unsigned(content.size())});
  const unsigned header = unsigned(content.size()) << 3 | 1u;  // raw block, last
  append(f, bytesOf({header & 0xFF, (header >> 8) & 0xFF, header >> 16}));
  append(f, content);
  return f;
}

// Prologue of a payload: kind, type, nx, ny, nz (each < 128).
Bytes prologue(unsigned kind, const BrickShape& s) {
  return bytesOf({kind, unsigned(s.type), s.nx, s.ny, s.nz});
}

class WaveletPayload : public ::testing::Test {
 protected:
  std::unique_ptr<Codec> codec_ = wavelet();
  BrickShape f32x2_{VoxelType::kF32, 2, 1, 1};
  Bytes out_ = Bytes(8);

  // A lossy payload for f32x2_ with levels 0 (no transform, band gain 1), step
  // 0.5, offset 0: tokens (run 0, m 3, +) and (run 0, m 1, -).
  Bytes lossyTwoVoxels(unsigned signs = 0x02) const {
    Bytes p = prologue(2, f32x2_);
    append(p, bytesOf({0}));              // levels
    append(p, bytesOfScalar(0.5f));       // step
    append(p, bytesOf({0}));              // reconstruction offset
    append(p, bytesOf({2, 2, 2, 0, 0}));  // count, runs bytes, mags bytes, corrections, exceptions
    append(p, bytesOf({signs}));          // sign bits
    append(p, rawZstdFrame(bytesOf({0, 0, 2, 0})));  // runs 0 0, mags 2 0
    return p;
  }
};

TEST_F(WaveletPayload, DecodesStoredAndConstantPayloads) {
  Bytes stored = prologue(0, f32x2_);
  append(stored, bytesOfScalar(1.5f));
  append(stored, bytesOfScalar(-2.0f));
  ASSERT_EQ(codec_->decode(f32x2_, stored, out_), std::error_code());
  EXPECT_EQ(get<float>(out_, 0), 1.5f);
  EXPECT_EQ(get<float>(out_, 1), -2.0f);

  Bytes constant = prologue(1, f32x2_);
  append(constant, bytesOfScalar(std::bit_cast<float>(0x7FC00ABCu)));
  ASSERT_EQ(codec_->decode(f32x2_, constant, out_), std::error_code());
  EXPECT_EQ(get<std::uint32_t>(out_, 0), 0x7FC00ABCu);
  EXPECT_EQ(get<std::uint32_t>(out_, 1), 0x7FC00ABCu);
}

TEST_F(WaveletPayload, DecodesAHandMadeLossyPayloadWithTheSpecArithmetic) {
  ASSERT_EQ(codec_->decode(f32x2_, lossyTwoVoxels(), out_), std::error_code());
  EXPECT_EQ(get<float>(out_, 0), 1.5f);   // (3 + 0) * 0.5
  EXPECT_EQ(get<float>(out_, 1), -0.5f);  // -(1 + 0) * 0.5
}

TEST_F(WaveletPayload, DecodesCorrectionsAndExceptions) {
  // One correction (voxel 1, k = +2, step 0.25) and one exception (voxel 0, NaN bits).
  Bytes p = prologue(2, f32x2_);
  append(p, bytesOf({0}));
  append(p, bytesOfScalar(0.5f));
  append(p, bytesOf({0, 2, 2, 2, 1}));  // count, runs, mags, 1 correction
  append(p, bytesOfScalar(0.25f));      // correction step
  append(p, bytesOf({2, 1, 5}));        // correction bytes, 1 exception, exception bytes
  append(p, bytesOf({0x02}));
  Bytes content = bytesOf({0, 0, 2, 0, /*correction*/ 1, 4, /*exception*/ 0});
  append(content, bytesOfScalar(0xFFC00001u));
  append(p, rawZstdFrame(content));
  ASSERT_EQ(codec_->decode(f32x2_, p, out_), std::error_code());
  EXPECT_EQ(get<std::uint32_t>(out_, 0), 0xFFC00001u);
  EXPECT_EQ(get<float>(out_, 1), 0.0f);  // -0.5 + 2 * 0.25
}

TEST_F(WaveletPayload, RejectsUnknownKindsAndTypesAsBadHeader) {
  for (unsigned kind = 5; kind < 256; kind += 17) {
    Bytes p = lossyTwoVoxels();
    p[0] = std::byte(kind);
    EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader) << kind;
  }
  Bytes p = lossyTwoVoxels();
  p[1] = std::byte{4};
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader);
}

TEST_F(WaveletPayload, RejectsAnotherTypeOrShapeAsSizeMismatch) {
  Bytes p = lossyTwoVoxels();
  p[1] = std::byte{2};  // i16: also 2 x 2 bytes... but not this brick's type
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kSizeMismatch);
  p = lossyTwoVoxels();
  p[3] = std::byte{2};  // ny = 2
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kSizeMismatch);
}

TEST_F(WaveletPayload, RejectsAnOverlongVarintAsBadHeader) {
  Bytes p = prologue(2, f32x2_);
  p[2] = std::byte{0x82};  // nx = 2 as two bytes 0x82 0x00
  p.insert(p.begin() + 3, std::byte{0x00});
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader);
}

TEST_F(WaveletPayload, RejectsHeaderFieldsOutOfRangeAsBadHeader) {
  Bytes p = lossyTwoVoxels();
  p[5] = std::byte{2};  // levels 2 > the 1 a 2x1x1 brick allows
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader);
  for (float step : {0.0f, -1.0f, std::numeric_limits<float>::infinity(),
                     std::numeric_limits<float>::quiet_NaN()}) {
    p = lossyTwoVoxels();
    std::memcpy(p.data() + 6, &step, 4);
    EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader) << step;
  }
  p = lossyTwoVoxels();
  p[11] = std::byte{3};  // 3 nonzero coefficients in a 2-voxel brick
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader);
  p = lossyTwoVoxels();
  p[12] = std::byte{1};  // runs bytes below the count
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader);
}

TEST_F(WaveletPayload, RejectsSetSignPaddingBitsAsCorruptEntropy) {
  EXPECT_EQ(codec_->decode(f32x2_, lossyTwoVoxels(0x06), out_), Errc::kCorruptEntropy);
}

TEST_F(WaveletPayload, RejectsStreamsThatDisagreeAsCorruptEntropy) {
  // The run of the second token points past the brick.
  Bytes p = lossyTwoVoxels();
  p.resize(p.size() - 4);
  append(p, bytesOf({0, 1, 2, 0}));
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kCorruptEntropy);
  // A frame whose content size disagrees with the header's stream sizes: the
  // shared frame rule (FORMAT.md "zstd frames") makes it a size mismatch.
  p = lossyTwoVoxels();
  p.resize(p.size() - rawZstdFrame(bytesOf({0, 0, 2, 0})).size());
  append(p, rawZstdFrame(bytesOf({0, 0, 2})));
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kSizeMismatch);
}

Bytes varint(std::uint64_t v) {
  Bytes out;
  while (v >= 0x80) {
    out.push_back(std::byte(v | 0x80));
    v >>= 7;
  }
  out.push_back(std::byte(v));
  return out;
}

TEST_F(WaveletPayload, RejectsStreamSizesTheCountsCannotHaveAsBadHeader) {
  // 2 exceptions of 4-byte voxels take 2 * (1 + 4) bytes, never 2000.
  Bytes p = prologue(2, f32x2_);
  append(p, bytesOf({0}));
  append(p, bytesOfScalar(0.5f));
  append(p, bytesOf({0, 0, 0, 0, 0, 2}));
  append(p, varint(2000));
  EXPECT_EQ(codec_->decode(f32x2_, p, out_), Errc::kBadPayloadHeader);
}

TEST_F(WaveletPayload, RejectsContentBeyondTheCapAsLimitExceeded) {
  // Every voxel nonzero with 3-byte runs and 4-byte magnitudes (7n bytes) plus
  // a correction for every voxel (8n bytes): 15n > the cap of 8n + 1024.
  const BrickShape shape{VoxelType::kU8, 36, 36, 36};
  const std::uint64_t n = shape.voxelCount();
  Bytes p = prologue(2, shape);
  append(p, bytesOf({0}));
  append(p, bytesOfScalar(0.5f));
  append(p, bytesOf({0}));
  for (std::uint64_t v : {n, 3 * n, 4 * n, n}) append(p, varint(v));
  append(p, bytesOfScalar(1.0f));
  append(p, varint(8 * n));
  append(p, varint(0));
  Bytes out(shape.byteSize());
  EXPECT_EQ(codec_->decode(shape, p, out), Errc::kLimitExceeded);
}

// ---------------------------------------------------------------------------
// Kind 4: octree set partitioning + range coder (FORMAT.md "wavelet", "Kind 4").

// A smooth, noisy 20^3 u8 brick coded at a PSNR target: kind 4 with neither
// corrections nor exceptions, so the coded stream is the payload's tail.
struct Kind4Payload {
  BrickShape shape{VoxelType::kU8, 20, 20, 20};
  Bytes voxels = testBricks(shape)[5].voxels;
  Bytes payload = wavelet({{"psnr", "40"}, {"entropy", "octree"}})->encode(shape, voxels);
  // Prologue (5 bytes), levels, step (4), offset, top, then codedBytes...
  std::size_t streamBytes() const {
    std::size_t v = 0, shift = 0, i = 12;
    do {
      v |= std::size_t(std::to_integer<unsigned>(payload[i]) & 0x7F) << shift;
      shift += 7;
    } while (std::to_integer<unsigned>(payload[i++]) & 0x80);
    return v;
  }
};

// entropy=octree writes kind 4; the default (entropy=zstd) writes kind 2.
TEST(WaveletKind4, IsWhatEntropyOctreeWritesAndRoundTripsWithinTheBound) {
  for (VoxelType type : kTypes)
    for (const BrickShape& shape : testShapes(type))
      for (const Brick& brick : testBricks(shape)) {
        for (const char* e : {"0.5", "6"}) {
          const auto codec = wavelet({{"max_error", e}, {"entropy", "octree"}});
          const Bytes payload = codec->encode(shape, brick.voxels);
          ASSERT_EQ(codec->encode(shape, brick.voxels), payload) << "not deterministic";
          Bytes decoded(shape.byteSize());
          ASSERT_EQ(codec->decode(shape, payload, decoded), std::error_code());
          const BrickError err = measureError(shape, brick.voxels, decoded);
          EXPECT_LE(err.maxAbsError, std::stod(e)) << brick.name << " " << shape.toString();
          EXPECT_EQ(err.nanMismatches + err.infMismatches, 0u) << brick.name;
          const bool lossless = type != VoxelType::kF32 && std::stod(e) < 1;
          if (shape.voxelCount() >= 1000 && brick.name == "smooth" && !lossless) {
            EXPECT_EQ(payload[0], std::byte{4}) << shape.toString() << " max_error " << e;
            EXPECT_EQ(wavelet({{"max_error", e}})->encode(shape, brick.voxels)[0], std::byte{2})
                << shape.toString() << " max_error " << e << ": the default layout";
          }
        }
      }
}

TEST(WaveletKind4, IsSmallerThanTheZstdLayoutOnNoisyBricks) {
  // MRI-like noise on a smooth field is where the coder pays (codec_rd has the
  // volumes). On the noise-free "smooth" brick at 50 dB the run-length layout
  // is smaller (943 against 1135 bytes for u16 36^3), so it is not asserted.
  for (VoxelType type : kTypes) {
    const BrickShape shape{type, 36, 36, 36};
    const Brick brick = testBricks(shape)[5];
    ASSERT_EQ(brick.name, "noisy");
    const std::size_t octree =
        wavelet({{"psnr", "50"}, {"entropy", "octree"}})->encode(shape, brick.voxels).size();
    const std::size_t zstd =
        wavelet({{"psnr", "50"}, {"entropy", "zstd"}})->encode(shape, brick.voxels).size();
    EXPECT_LT(octree, zstd) << toString(type);
  }
}

TEST(WaveletKind4, RejectsEveryTruncationAsTruncatedAndAnExtraByteAsTrailing) {
  const Kind4Payload k;
  ASSERT_EQ(k.payload[0], std::byte{4});
  Bytes out(k.shape.byteSize());
  const auto codec = wavelet();
  for (std::size_t cut = 1; cut < k.payload.size(); ++cut) {
    const Bytes shorter(k.payload.begin(), k.payload.begin() + std::ptrdiff_t(cut));
    EXPECT_EQ(codec->decode(k.shape, shorter, out), Errc::kTruncatedPayload) << cut;
  }
  Bytes longer = k.payload;
  longer.push_back(std::byte{0});
  EXPECT_EQ(codec->decode(k.shape, longer, out), Errc::kTrailingBytes);
}

TEST(WaveletKind4, RejectsBitFlipsAllOverTheCodedStreamAsCorruptEntropy) {
  const Kind4Payload k;
  const std::size_t bytes = k.streamBytes();
  ASSERT_GT(bytes, 5u);
  ASSERT_LT(bytes, k.payload.size());
  Bytes out(k.shape.byteSize());
  const auto codec = wavelet();
  // Every 5th bit (all bit positions of a byte, every byte of the stream).
  for (std::size_t bit = 0; bit < 8 * bytes; bit += 5) {
    Bytes p = k.payload;
    p[p.size() - bytes + bit / 8] ^= std::byte(1u << (bit % 8));
    EXPECT_EQ(codec->decode(k.shape, p, out), Errc::kCorruptEntropy) << "bit " << bit;
  }
}

TEST(WaveletKind4, RejectsHeaderFieldsOutOfRangeAsBadHeader) {
  const Kind4Payload k;
  Bytes out(k.shape.byteSize());
  const auto codec = wavelet();
  auto withByte = [&](std::size_t at, unsigned value) {
    Bytes p = k.payload;
    p[at] = std::byte(value);
    return codec->decode(k.shape, p, out);
  };
  EXPECT_EQ(withByte(5, 9), Errc::kBadPayloadHeader);    // levels beyond the shape's maximum
  EXPECT_EQ(withByte(11, 26), Errc::kBadPayloadHeader);  // width above 25
  EXPECT_EQ(withByte(11, 0), Errc::kBadPayloadHeader);   // width 0 with a stream
  for (float step : {0.0f, -2.0f, std::numeric_limits<float>::infinity(),
                     std::numeric_limits<float>::quiet_NaN()}) {
    Bytes p = k.payload;
    std::memcpy(p.data() + 6, &step, 4);
    EXPECT_EQ(codec->decode(k.shape, p, out), Errc::kBadPayloadHeader) << step;
  }
  // A stream of fewer than 5 bytes cannot be a range coder's.
  const BrickShape two{VoxelType::kU8, 2, 1, 1};
  Bytes tiny = bytesOf({4, 0, 2, 1, 1, 0});
  append(tiny, bytesOfScalar(1.0f));
  append(tiny, bytesOf({0, 1, 4, 0, 0, 0, 0, 0, 0}));
  Bytes out2(2);
  EXPECT_EQ(codec->decode(two, tiny, out2), Errc::kBadPayloadHeader);
}

TEST(WaveletKind4, DecodesAnAllZeroPayloadWithoutAStream) {
  // levels 0, step 1, offset 0, width 0, no stream, no corrections or exceptions.
  const BrickShape two{VoxelType::kF32, 2, 1, 1};
  Bytes p = bytesOf({4, 3, 2, 1, 1, 0});
  append(p, bytesOfScalar(1.0f));
  append(p, bytesOf({0, 0, 0, 0, 0}));
  Bytes out(8, std::byte{0xAB});
  ASSERT_EQ(wavelet()->decode(two, p, out), std::error_code());
  EXPECT_EQ(get<float>(out, 0), 0.0f);
  EXPECT_EQ(get<float>(out, 1), 0.0f);
  p.push_back(std::byte{0});
  EXPECT_EQ(wavelet()->decode(two, p, out), Errc::kTrailingBytes);
}

TEST(WaveletStep, UsesTheGivenStepForEveryBrick) {
  const BrickShape shape{VoxelType::kU8, 20, 20, 20};
  for (const Brick& brick : testBricks(shape)) {
    if (brick.name != "smooth" && brick.name != "noisy") continue;
    const Bytes p = wavelet({{"step", "2.5"}, {"entropy", "octree"}})->encode(shape, brick.voxels);
    ASSERT_EQ(p[0], std::byte{4}) << brick.name;
    EXPECT_EQ(get<float>(Bytes(p.begin() + 6, p.begin() + 10), 0), 2.5f) << brick.name;
    // A larger step costs fewer bits.
    EXPECT_LT(wavelet({{"step", "10"}, {"entropy", "octree"}})->encode(shape, brick.voxels).size(),
              p.size());
  }
}

TEST(WaveletEncoding, StoresRandomVoxelsAndCodesConstantsAsOneValue) {
  const BrickShape shape{VoxelType::kU8, 20, 20, 20};
  std::mt19937 rng(9);
  Bytes random(shape.byteSize());
  for (std::byte& b : random) b = std::byte(rng() >> 24);
  const Bytes payload = wavelet({{"max_error", "0.5"}})->encode(shape, random);
  EXPECT_EQ(payload[0], std::byte{0}) << "random u8 voxels should be stored";
  EXPECT_EQ(payload.size(), 5 + random.size());
  const Bytes constant = testBricks(shape)[2].voxels;
  EXPECT_EQ(wavelet()->encode(shape, constant).size(), 6u);
}

}  // namespace
}  // namespace volstream::codec
