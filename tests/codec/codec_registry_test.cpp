// The shared code around codecs: the registry, parameter parsing and the error
// metrics (codec/metrics.h).
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/metrics.h>

// The private parameter parser is header-only; it is tested directly, as
// brickstore_tests do with brickstore's private parsers.
#include "../../codec/src/params.h"

namespace volstream::codec {
namespace {

using Bytes = std::vector<std::byte>;

// The CodecError message of `f()`, or a failure if it does not throw one with `code`.
template <typename F>
std::string codecErrorMessage(F&& f, Errc code) {
  try {
    f();
  } catch (const CodecError& e) {
    EXPECT_EQ(e.code(), code) << e.what();
    return e.what();
  }
  ADD_FAILURE() << "no CodecError thrown";
  return {};
}

// ---------------------------------------------------------------------------
// Registry.

TEST(CodecRegistry, BuiltinNumericIdsAreStable) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  ASSERT_NE(registry.find("raw"), nullptr);
  ASSERT_NE(registry.find("zstd"), nullptr);
  EXPECT_EQ(registry.find("raw")->numericId, 1);
  EXPECT_EQ(registry.find("zstd")->numericId, 2);
  EXPECT_EQ(registry.findNumeric(1)->id, "raw");
  EXPECT_EQ(registry.findNumeric(2)->id, "zstd");
  // 0 means "empty brick, no payload" in the store and is never a codec.
  EXPECT_EQ(registry.findNumeric(0), nullptr);
}

TEST(CodecRegistry, EveryBuiltinCreatesACodecWithItsOwnIdAndDocumentsIt) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  for (const std::string& id : registry.ids()) {
    SCOPED_TRACE(id);
    const CodecRegistry::Entry* entry = registry.find(id);
    ASSERT_NE(entry, nullptr);
    EXPECT_FALSE(entry->summary.empty());
    EXPECT_FALSE(entry->parameters.empty());
    EXPECT_EQ(registry.create(id)->id(), id);
  }
}

TEST(CodecRegistry, UnknownCodecErrorListsTheKnownIds) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  const std::string message =
      codecErrorMessage([&] { registry.create("lz4"); }, Errc::kUnknownCodec);
  // Every registered id, in registration order (raw and zstd first).
  std::string known;
  for (const std::string& id : registry.ids()) known += (known.empty() ? "" : ", ") + id;
  EXPECT_EQ(known.rfind("raw, zstd", 0), 0u) << known;
  EXPECT_EQ(message, "unknown codec 'lz4' (known: " + known + ")");
}

TEST(CodecRegistry, UnknownParameterIsNamedWithTheAcceptedOnes) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  EXPECT_EQ(codecErrorMessage(
                [&] {
                  registry.create("zstd", {{"lvl", "3"}});
                },
                Errc::kBadParameter),
            "zstd: unknown parameter 'lvl' (accepted: level, shuffle)");
  EXPECT_EQ(codecErrorMessage(
                [&] {
                  registry.create("raw", {{"level", "3"}});
                },
                Errc::kBadParameter),
            "raw: unknown parameter 'level' (accepted: none)");
}

TEST(CodecRegistry, BadParameterValuesAreRejectedWithTheAcceptedRange) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  for (const char* bad :
       {"25", "0", "-1", "abc", "3.5", "", " 3", "3 ", "+3", "0x3", "99999999999999999999999"}) {
    EXPECT_EQ(codecErrorMessage(
                  [&] {
                    registry.create("zstd", {{"level", bad}});
                  },
                  Errc::kBadParameter),
              std::string("zstd: level must be an integer in 1..19, got '") + bad + "'");
  }
  EXPECT_EQ(codecErrorMessage(
                [&] {
                  registry.create("zstd", {{"shuffle", "2"}});
                },
                Errc::kBadParameter),
            "zstd: shuffle must be an integer in 0..1, got '2'");
}

TEST(CodecRegistry, AcceptsEveryZstdLevelInRange) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  const BrickShape shape{VoxelType::kU16, 4, 4, 4};
  const Bytes voxels(shape.byteSize(), std::byte{7});
  for (int level = 1; level <= 19; ++level) {
    const auto codec = registry.create("zstd", {{"level", std::to_string(level)}});
    const Bytes payload = codec->encode(shape, voxels);
    Bytes out(shape.byteSize());
    EXPECT_EQ(codec->decode(shape, payload, out), std::error_code()) << "level " << level;
    EXPECT_TRUE(out == voxels);
  }
}

TEST(CodecRegistry, CanBeBuiltAndThrownAwayByATest) {
  CodecRegistry registry;
  EXPECT_TRUE(registry.ids().empty());
  registry.add({"fake", 200, "test codec", "none",
                [](const CodecParams&) { return CodecRegistry::withBuiltins().create("raw"); }});
  EXPECT_EQ(registry.ids(), std::vector<std::string>{"fake"});
  EXPECT_EQ(registry.findNumeric(200)->id, "fake");
  EXPECT_EQ(registry.find("raw"), nullptr);
}

TEST(CodecRegistryDeathTest, AddingATakenIdIsAProgrammingError) {
  CodecRegistry registry = CodecRegistry::withBuiltins();
  const auto factory = [](const CodecParams&) {
    return CodecRegistry::withBuiltins().create("raw");
  };
  EXPECT_DEATH(registry.add({"raw", 201, "dup", "none", factory}), "VS_CHECK failed");
  EXPECT_DEATH(registry.add({"other", 2, "dup", "none", factory}), "VS_CHECK failed");
}

// ---------------------------------------------------------------------------
// Parameter parsing (codec/src/params.h).

TEST(ParamReader, ReadsDefaultsAndValuesInRange) {
  const CodecParams params = {{"n", "-4"}, {"t", "0.25"}};
  const detail::ParamReader reader("demo", params, {"n", "t", "absent"});
  EXPECT_EQ(reader.integer("n", -10, 10, 0), -4);
  EXPECT_EQ(reader.integer("absent", 0, 10, 6), 6);
  EXPECT_DOUBLE_EQ(reader.real("t", 0.0, 1.0, 0.5), 0.25);
  EXPECT_DOUBLE_EQ(reader.real("absent", 0.0, 1.0, 0.5), 0.5);
}

TEST(ParamReader, RejectsBadRealsWithTheRange) {
  for (const char* bad : {"2", "-0.1", "nan", "x", "", "1e999", "0.5x"}) {
    const CodecParams params = {{"t", bad}};
    const detail::ParamReader reader("demo", params, {"t"});
    EXPECT_EQ(codecErrorMessage([&] { reader.real("t", 0.0, 1.0, 0.5); }, Errc::kBadParameter),
              std::string("demo: t must be a number in 0..1, got '") + bad + "'");
  }
}

// ---------------------------------------------------------------------------
// Metrics.

template <typename T>
Bytes bytesOf(std::initializer_list<T> values) {
  Bytes out(values.size() * sizeof(T));
  std::size_t i = 0;
  for (T v : values) std::memcpy(out.data() + sizeof(T) * i++, &v, sizeof(T));
  return out;
}

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr float kInf = std::numeric_limits<float>::infinity();

TEST(BrickError, IsZeroWithInfinitePsnrForAnExactCopy) {
  const BrickShape shape{VoxelType::kU8, 2, 2, 1};
  const Bytes a = bytesOf<std::uint8_t>({0, 100, 200, 255});
  const BrickError e = measureError(shape, a, a);
  EXPECT_TRUE(e.exact());
  EXPECT_EQ(e.maxAbsError, 0);
  EXPECT_EQ(e.rmsError, 0);
  EXPECT_TRUE(std::isinf(e.psnr) && e.psnr > 0);
  EXPECT_EQ(e.comparedVoxels, 4u);
  EXPECT_EQ(e.finiteVoxels, 4u);
}

TEST(BrickError, HasKnownValuesOnAHandMadeBrick) {
  const BrickShape shape{VoxelType::kU8, 2, 2, 1};
  const Bytes original = bytesOf<std::uint8_t>({0, 100, 200, 255});
  const Bytes decoded = bytesOf<std::uint8_t>({1, 100, 198, 255});
  const BrickError e = measureError(shape, original, decoded);
  EXPECT_FALSE(e.exact());
  EXPECT_DOUBLE_EQ(e.maxAbsError, 2.0);
  EXPECT_DOUBLE_EQ(e.rmsError, std::sqrt(5.0 / 4.0));  // (1 + 0 + 4 + 0) / 4
  EXPECT_DOUBLE_EQ(e.range, 255.0);
  EXPECT_DOUBLE_EQ(e.psnr, 20.0 * std::log10(255.0 / std::sqrt(1.25)));
  EXPECT_NE(e.toString().find("max abs 2"), std::string::npos) << e.toString();
}

TEST(BrickError, HandlesNegativeI16Values) {
  const BrickShape shape{VoxelType::kI16, 3, 1, 1};
  const BrickError e = measureError(shape, bytesOf<std::int16_t>({-32768, 0, 32767}),
                                    bytesOf<std::int16_t>({-32765, 0, 32767}));
  EXPECT_DOUBLE_EQ(e.maxAbsError, 3.0);
  EXPECT_DOUBLE_EQ(e.rmsError, std::sqrt(3.0));
  EXPECT_DOUBLE_EQ(e.range, 65535.0);
}

TEST(BrickError, CountsOnlyTheRegion) {
  // 3x3x3 brick, error only in the apron: the 1-voxel interior is exact.
  const BrickShape shape{VoxelType::kU16, 3, 3, 3};
  Bytes original(shape.byteSize(), std::byte{0});
  Bytes decoded = original;
  decoded[0] = std::byte{9};  // voxel (0,0,0)
  const BrickRegion interior = BrickRegion::interior(shape, 1);
  EXPECT_EQ(interior, (BrickRegion{1, 1, 1, 1, 1, 1}));
  EXPECT_EQ(interior.toString(), "[1,2)x[1,2)x[1,2)");
  const BrickError inside = measureError(shape, original, decoded, interior);
  EXPECT_TRUE(inside.exact());
  EXPECT_EQ(inside.comparedVoxels, 1u);
  const BrickError whole = measureError(shape, original, decoded);
  EXPECT_DOUBLE_EQ(whole.maxAbsError, 9.0);
  EXPECT_EQ(whole.comparedVoxels, 27u);
}

TEST(BrickError, RequiresNaNToStayNaNAndExcludesItFromTheSums) {
  const BrickShape shape{VoxelType::kF32, 4, 1, 1};
  const float otherNaN = std::bit_cast<float>(0xFFC00123u);
  // NaN -> another NaN payload is fine; NaN -> 0 and 2 -> NaN are mismatches.
  const BrickError e = measureError(shape, bytesOf<float>({kNaN, kNaN, 1.0f, 2.0f}),
                                    bytesOf<float>({otherNaN, 0.0f, 1.5f, kNaN}));
  EXPECT_EQ(e.nanMismatches, 2u);
  EXPECT_EQ(e.infMismatches, 0u);
  EXPECT_EQ(e.finiteVoxels, 1u);
  EXPECT_DOUBLE_EQ(e.maxAbsError, 0.5);
  EXPECT_DOUBLE_EQ(e.rmsError, 0.5);
  EXPECT_FALSE(e.exact());

  const BrickError same = measureError(shape, bytesOf<float>({kNaN, kNaN, 1.0f, 2.0f}),
                                       bytesOf<float>({otherNaN, kNaN, 1.0f, 2.0f}));
  EXPECT_TRUE(same.exact());
  EXPECT_TRUE(std::isinf(same.psnr) && same.psnr > 0);
}

TEST(BrickError, RequiresInfinitiesToMatchExactly) {
  const BrickShape shape{VoxelType::kF32, 5, 1, 1};
  const float big = std::numeric_limits<float>::max();
  const BrickError e = measureError(shape, bytesOf<float>({kInf, kInf, -kInf, 1.0f, -kInf}),
                                    bytesOf<float>({kInf, -kInf, -big, kInf, -kInf}));
  EXPECT_EQ(e.infMismatches, 3u);
  EXPECT_EQ(e.nanMismatches, 0u);
  EXPECT_EQ(e.finiteVoxels, 0u);
  EXPECT_EQ(e.maxAbsError, 0);
  EXPECT_FALSE(e.exact());
}

TEST(BrickError, PsnrIsMinusInfinityWhenAConstantOriginalIsNotMatched) {
  const BrickShape shape{VoxelType::kU8, 2, 1, 1};
  const BrickError e =
      measureError(shape, bytesOf<std::uint8_t>({5, 5}), bytesOf<std::uint8_t>({5, 6}));
  EXPECT_EQ(e.range, 0);
  EXPECT_TRUE(std::isinf(e.psnr) && e.psnr < 0);
}

TEST(BrickStats, ReportsRangeMeanAndConstancy) {
  const BrickShape shape{VoxelType::kU16, 4, 1, 1};
  const BrickStats s = brickStats(shape, bytesOf<std::uint16_t>({10, 20, 30, 60000}));
  EXPECT_EQ(s.min, 10);
  EXPECT_EQ(s.max, 60000);
  EXPECT_DOUBLE_EQ(s.mean, 15015.0);
  EXPECT_EQ(s.finiteCount, 4u);
  EXPECT_FALSE(s.isConstant);
  EXPECT_EQ(s.toString(), "min 10, max 60000, mean 15015, 4 finite, 0 NaN, 0 Inf, varying");

  EXPECT_TRUE(brickStats(shape, bytesOf<std::uint16_t>({7, 7, 7, 7})).isConstant);
}

TEST(BrickStats, SkipsNonFiniteValuesAndComparesBits) {
  const BrickShape shape{VoxelType::kF32, 5, 1, 1};
  const BrickStats s = brickStats(shape, bytesOf<float>({kNaN, -kInf, 2.0f, kInf, -1.0f}));
  EXPECT_EQ(s.nanCount, 1u);
  EXPECT_EQ(s.infCount, 2u);
  EXPECT_EQ(s.finiteCount, 2u);
  EXPECT_EQ(s.min, -1.0);
  EXPECT_EQ(s.max, 2.0);
  EXPECT_DOUBLE_EQ(s.mean, 0.5);

  const BrickShape two{VoxelType::kF32, 2, 1, 1};
  EXPECT_FALSE(brickStats(two, bytesOf<float>({0.0f, -0.0f})).isConstant);
  const BrickStats allNaN = brickStats(two, bytesOf<float>({kNaN, kNaN}));
  EXPECT_TRUE(allNaN.isConstant);
  EXPECT_EQ(allNaN.finiteCount, 0u);
  EXPECT_TRUE(std::isnan(allNaN.min) && std::isnan(allNaN.max) && std::isnan(allNaN.mean));
}

}  // namespace
}  // namespace volstream::codec
