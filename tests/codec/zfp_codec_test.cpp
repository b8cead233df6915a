// The "zfp" codec (brickstore/FORMAT.md, "zfp (id 5)"): the tolerance bound on
// every voxel for all types, fixed-rate sizes, non-finite voxels, parameters,
// that the stream inside a payload is libzfp's own, and the payload checks.
// The codec-independent hostile input checks run in codec_conformance_test.cpp.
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

#include <zfp.h>
#include "codec_testing.h"

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/metrics.h>

namespace volstream::codec {
namespace {

using Bytes = std::vector<std::byte>;

std::unique_ptr<Codec> zfpCodec(const CodecParams& params = {}) {
  return CodecRegistry::withBuiltins().create("zfp", params);
}

using testing::field;
using testing::get;
using testing::put;

Bytes smooth(const BrickShape& s) {
  return field(s, [](double x, double y, double z) {
    return 0.5 + 0.4 * std::sin(0.21 * x) * std::cos(0.17 * y) * std::sin(0.13 * z + 1);
  });
}

std::vector<std::pair<std::string, Bytes>> testBricks(const BrickShape& s) {
  std::mt19937_64 rng(77);
  std::uniform_real_distribution<double> unit(0, 1);
  std::vector<std::pair<std::string, Bytes>> bricks = {
      {"random", field(s, [&](double, double, double) { return unit(rng); })},
      {"smooth", smooth(s)},
      {"constant", field(s, [](double, double, double) { return 0.7; })},
      {"step_edge", field(s, [&s](double x, double, double) { return x < s.nx / 2 ? 0.0 : 1.0; })},
      {"spike", field(s,
                      [&s](double x, double y, double z) {
                        return x == s.nx / 2 && y == s.ny / 2 && z == s.nz / 2 ? 1.0 : 0.0;
                      })},
  };
  if (s.type == VoxelType::kF32) {
    Bytes mixed = smooth(s);
    const float special[] = {
        std::numeric_limits<float>::quiet_NaN(), std::bit_cast<float>(0x7FA00001u),
        -std::numeric_limits<float>::infinity(), std::numeric_limits<float>::infinity()};
    for (std::size_t i = 0; i < s.voxelCount(); i += 5) put(mixed, i, special[(i / 5) % 4]);
    bricks.emplace_back("nan_inf", std::move(mixed));
    Bytes huge = smooth(s);
    put(huge, 0, 3.0e38f);  // one block mixing huge and ordinary values
    if (s.voxelCount() > 1) put(huge, 1, 1.0e-20f);
    bricks.emplace_back("huge_range", std::move(huge));
  }
  return bricks;
}

const VoxelType kTypes[] = {VoxelType::kU8, VoxelType::kU16, VoxelType::kI16, VoxelType::kF32};

Bytes roundTrip(const Codec& codec, const BrickShape& s, const Bytes& voxels) {
  const Bytes payload = codec.encode(s, voxels);
  Bytes decoded(s.byteSize());
  EXPECT_EQ(codec.decode(s, payload, decoded), std::error_code());
  return decoded;
}

TEST(ZfpTolerance, HoldsOnEveryVoxelOfEveryTestBrick) {
  for (VoxelType type : kTypes)
    for (const BrickShape& shape :
         {BrickShape{type, 36, 36, 36}, BrickShape{type, 20, 20, 20}, BrickShape{type, 1, 1, 1},
          BrickShape{type, 5, 7, 3}, BrickShape{type, 1, 1, 64}})
      for (double t : {0.5, 1.0, 4.0, 33.3}) {
        // The bound is the value the codec parses from its text.
        const std::string text = std::to_string(type == VoxelType::kF32 ? t * 0.01 : t);
        const double tolerance = std::stod(text);
        const auto codec = zfpCodec({{"tolerance", text}});
        for (const auto& [name, voxels] : testBricks(shape)) {
          SCOPED_TRACE(name + " " + shape.toString() + " tolerance " + std::to_string(tolerance));
          const Bytes decoded = roundTrip(*codec, shape, voxels);
          const BrickError err = measureError(shape, voxels, decoded);
          EXPECT_LE(err.maxAbsError, tolerance) << err.toString();
          EXPECT_EQ(err.nanMismatches + err.infMismatches, 0u) << err.toString();
        }
      }
}

TEST(ZfpTolerance, HoldsForExtremeTolerances) {
  for (VoxelType type : kTypes)
    for (const char* t : {"1e-300", "1e-30", "70000", "1e300"}) {
      const BrickShape shape{type, 8, 12, 5};
      const auto codec = zfpCodec({{"tolerance", t}});
      for (const auto& [name, voxels] : testBricks(shape)) {
        SCOPED_TRACE(name + " " + shape.toString() + " tolerance " + t);
        const BrickError err = measureError(shape, voxels, roundTrip(*codec, shape, voxels));
        EXPECT_LE(err.maxAbsError, std::stod(t)) << err.toString();
        EXPECT_EQ(err.nanMismatches + err.infMismatches, 0u) << err.toString();
      }
    }
}

TEST(ZfpCodec, RestoresNonFiniteVoxelsBitExactInBothModes) {
  const BrickShape shape{VoxelType::kF32, 20, 20, 20};
  const Bytes voxels = testBricks(shape)[5].second;
  for (const CodecParams& params :
       {CodecParams{{"tolerance", "0.1"}}, CodecParams{{"rate", "6"}}}) {
    const Bytes decoded = roundTrip(*zfpCodec(params), shape, voxels);
    for (std::size_t i = 0; i < shape.voxelCount(); ++i) {
      if (!std::isfinite(get<float>(voxels, i))) {
        ASSERT_EQ(get<std::uint32_t>(decoded, i), get<std::uint32_t>(voxels, i)) << i;
      }
    }
  }
}

TEST(ZfpRate, SpendsTheRateOnEveryBlock) {
  const BrickShape shape{VoxelType::kF32, 36, 36, 36};
  const Bytes voxels = smooth(shape);
  for (int rate : {1, 4, 12}) {
    const std::size_t size =
        zfpCodec({{"rate", std::to_string(rate)}})->encode(shape, voxels).size();
    const std::size_t stream = shape.voxelCount() * std::size_t(rate) / 8;
    EXPECT_GE(size, stream) << "rate " << rate;
    EXPECT_LE(size, stream + 16) << "rate " << rate;
  }
  // And the error falls as the rate rises.
  double previous = std::numeric_limits<double>::infinity();
  for (const char* rate : {"2", "6", "16"}) {
    const double err =
        measureError(shape, voxels, roundTrip(*zfpCodec({{"rate", rate}}), shape, voxels))
            .maxAbsError;
    EXPECT_LT(err, previous) << "rate " << rate;
    previous = err;
  }
}

TEST(ZfpCodec, DecodesWithTheDefaultInstanceWhateverTheEncoderSettings) {
  const BrickShape shape{VoxelType::kU16, 20, 20, 20};
  const Bytes voxels = smooth(shape);
  for (const CodecParams& params : {CodecParams{{"rate", "3"}}, CodecParams{{"tolerance", "7"}}}) {
    const auto encoder = zfpCodec(params);
    const Bytes payload = encoder->encode(shape, voxels);
    Bytes a(shape.byteSize()), b(shape.byteSize());
    ASSERT_EQ(encoder->decode(shape, payload, a), std::error_code());
    ASSERT_EQ(zfpCodec()->decode(shape, payload, b), std::error_code());
    EXPECT_TRUE(a == b);
  }
}

TEST(ZfpCodec, IsLossyAndStoresRandomBricks) {
  EXPECT_FALSE(zfpCodec()->lossless());
  const BrickShape shape{VoxelType::kU8, 20, 20, 20};
  std::mt19937 rng(3);
  Bytes random(shape.byteSize());
  for (std::byte& b : random) b = std::byte(rng() >> 24);
  const Bytes payload = zfpCodec({{"tolerance", "0.5"}})->encode(shape, random);
  EXPECT_EQ(payload[0], std::byte{0});
  EXPECT_EQ(payload.size(), 5 + random.size());
  EXPECT_EQ(
      zfpCodec()->encode(shape, field(shape, [](double, double, double) { return 0.2; })).size(),
      6u);
}

TEST(ZfpParameters, RejectsBadOnesByName) {
  for (const CodecParams& params :
       {CodecParams{{"precision", "3"}}, CodecParams{{"tolerance", "0"}},
        CodecParams{{"tolerance", "-2"}}, CodecParams{{"rate", "0.01"}},
        CodecParams{{"rate", "33"}}, CodecParams{{"rate", "2"}, {"tolerance", "1"}}}) {
    try {
      zfpCodec(params);
      ADD_FAILURE() << "accepted " << params.begin()->first << "=" << params.begin()->second;
    } catch (const CodecError& e) {
      EXPECT_EQ(e.code(), Errc::kBadParameter);
      EXPECT_NE(std::string(e.what()).find("zfp:"), std::string::npos) << e.what();
    }
  }
}

// ---------------------------------------------------------------------------
// Payloads (FORMAT.md "zfp (id 5)").

// Layout of an accuracy payload of a brick whose extents are < 128 and that has
// no exceptions: kind, type, nx, ny, nz, minexp (2), exception count (1),
// stream bytes (varint), stream.
struct Parsed {
  std::size_t streamOffset = 0, streamBytes = 0;
};

Parsed parseAccuracyPayload(const Bytes& p) {
  EXPECT_EQ(p[0], std::byte{2});
  EXPECT_EQ(p[7], std::byte{0}) << "no exceptions expected";
  std::size_t pos = 8, bytes = 0;
  for (int shift = 0;; shift += 7) {
    const auto b = std::to_integer<unsigned>(p[pos++]);
    bytes |= std::size_t(b & 0x7F) << shift;
    if (!(b & 0x80)) break;
  }
  return {pos, bytes};
}

TEST(ZfpStream, IsLibzfpsOwnOutput) {
  const BrickShape shape{VoxelType::kF32, 36, 20, 12};
  const Bytes voxels = smooth(shape);
  const Bytes payload = zfpCodec({{"tolerance", "0.25"}})->encode(shape, voxels);
  const Parsed parsed = parseAccuracyPayload(payload);
  ASSERT_EQ(payload.size(), parsed.streamOffset + parsed.streamBytes);
  // The same array through libzfp's high-level API.
  std::vector<float> values(shape.voxelCount());
  std::memcpy(values.data(), voxels.data(), voxels.size());
  zfp_field* field = zfp_field_3d(values.data(), zfp_type_float, shape.nx, shape.ny, shape.nz);
  zfp_stream* zfp = zfp_stream_open(nullptr);
  zfp_stream_set_accuracy(zfp, 0.25);
  std::vector<unsigned char> buffer(zfp_stream_maximum_size(zfp, field));
  bitstream* stream = stream_open(buffer.data(), buffer.size());
  zfp_stream_set_bit_stream(zfp, stream);
  zfp_stream_rewind(zfp);
  const std::size_t size = zfp_compress(zfp, field);
  zfp_field_free(field);
  zfp_stream_close(zfp);
  stream_close(stream);
  ASSERT_GE(size, parsed.streamBytes);
  // libzfp pads to its word size; the payload keeps whole bytes only.
  for (std::size_t i = parsed.streamBytes; i < size; ++i) EXPECT_EQ(buffer[i], 0) << i;
  EXPECT_EQ(std::memcmp(buffer.data(), payload.data() + parsed.streamOffset, parsed.streamBytes),
            0);
}

class ZfpPayload : public ::testing::Test {
 protected:
  std::unique_ptr<Codec> codec_ = zfpCodec();
  BrickShape shape_{VoxelType::kF32, 8, 8, 8};
  Bytes payload_ = zfpCodec({{"tolerance", "0.5"}})->encode(shape_, smooth(shape_));
  Bytes out_ = Bytes(shape_.byteSize());
};

TEST_F(ZfpPayload, RejectsUnknownKindsAsBadHeader) {
  for (unsigned kind = 4; kind < 256; kind += 13) {
    Bytes p = payload_;
    p[0] = std::byte(kind);
    EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kBadPayloadHeader) << kind;
  }
}

TEST_F(ZfpPayload, RejectsAnotherTypeOrShapeAsSizeMismatch) {
  Bytes p = payload_;
  p[1] = std::byte{0};
  EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kSizeMismatch);
  p = payload_;
  p[4] = std::byte{9};
  EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kSizeMismatch);
}

TEST_F(ZfpPayload, RejectsParametersOutOfRangeAsBadHeader) {
  for (std::int16_t minexp : {std::int16_t(-1075), std::int16_t(1024), std::int16_t(-32768)}) {
    Bytes p = payload_;
    std::memcpy(p.data() + 5, &minexp, 2);
    EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kBadPayloadHeader) << minexp;
  }
  Bytes rate = zfpCodec({{"rate", "2"}})->encode(shape_, smooth(shape_));
  ASSERT_EQ(rate[0], std::byte{3});
  for (std::uint16_t bits : {std::uint16_t(0), std::uint16_t(ZFP_MAX_BITS + 1)}) {
    Bytes p = rate;
    std::memcpy(p.data() + 5, &bits, 2);
    EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kBadPayloadHeader) << bits;
  }
}

TEST_F(ZfpPayload, RejectsAnEmptyOrOversizedStreamBeforeCopyingIt) {
  Bytes p(payload_.begin(), payload_.begin() + 8);
  p.push_back(std::byte{0});  // stream bytes 0
  EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kBadPayloadHeader);
  p.back() = std::byte{0x81};  // 2049 > S = 2048
  p.push_back(std::byte{0x10});
  EXPECT_EQ(codec_->decode(shape_, p, out_), Errc::kLimitExceeded);
}

TEST_F(ZfpPayload, RejectsBitsAfterTheLastBlockAsCorruptEntropy) {
  // Set the highest bit of the stream's last byte: either a padding bit (must
  // be 0) or a bit the blocks use, which then end elsewhere.
  const Parsed parsed = parseAccuracyPayload(payload_);
  Bytes p = payload_;
  p[parsed.streamOffset + parsed.streamBytes - 1] |= std::byte{0x80};
  const std::error_code ec = codec_->decode(shape_, p, out_);
  EXPECT_TRUE(!ec || ec == Errc::kCorruptEntropy) << ec.message();
  // One more stream byte than the blocks use.
  Bytes longer(payload_.begin(), payload_.begin() + 8);
  for (std::size_t v = parsed.streamBytes + 1;; v >>= 7) {
    longer.push_back(std::byte((v & 0x7F) | (v >= 0x80 ? 0x80 : 0)));
    if (v < 0x80) break;
  }
  longer.insert(longer.end(), payload_.begin() + std::ptrdiff_t(parsed.streamOffset),
                payload_.end());
  longer.push_back(std::byte{0});
  EXPECT_EQ(codec_->decode(shape_, longer, out_), Errc::kCorruptEntropy);
}

TEST_F(ZfpPayload, RejectsExceptionListsThatDisagreeWithTheirCount) {
  // A stored-size-bounded payload with one exception whose gap points past the brick.
  const BrickShape shape{VoxelType::kF32, 8, 8, 8};
  Bytes src = smooth(shape);
  put(src, 3, std::numeric_limits<float>::quiet_NaN());
  Bytes p = zfpCodec({{"tolerance", "0.5"}})->encode(shape, src);
  ASSERT_EQ(p[7], std::byte{1});      // one exception
  ASSERT_EQ(p[8], std::byte{5});      // gap varint (1) + value (4)
  p[p.size() - 5] = std::byte{0x7F};  // gap 127: position 127 is fine...
  EXPECT_EQ(codec_->decode(shape, p, out_), std::error_code());
  p[p.size() - 5] = std::byte{0x80};  // ...a varint that runs into the value bytes is not
  EXPECT_EQ(codec_->decode(shape, p, out_), Errc::kCorruptEntropy);
}

}  // namespace
}  // namespace volstream::codec
