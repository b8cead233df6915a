// Conformance suite over every codec in CodecRegistry::withBuiltins() (STYLE.md,
// "One conformance suite runs over every registered codec"): round trips on hard
// bricks, determinism, and hostile payloads (empty, truncated, extended,
// bit-flipped, garbage, wrong output size). Codec-specific payload rules from
// brickstore/FORMAT.md ("Brick payloads") follow in the RawPayload and ZstdPayload tests.
#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <limits>
#include <map>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/metrics.h>
#include <volstream/codec/worker_pool.h>

// The range coder is private to codec/; its contract is tested directly here
// (the wavelet codec's kind 4 is its only user, tested through the codec below).
#include "../../codec/src/range_coder.h"

namespace volstream::codec {
namespace {

using Bytes = std::vector<std::byte>;

// ---------------------------------------------------------------------------
// Codec configurations: every registered codec with its defaults, plus a few
// non-default settings of codecs whose parameters change the payload layout.

struct CodecConfig {
  std::string id;
  CodecParams params;
  std::string name;  // for test names: letters, digits and '_' only
};

std::vector<CodecConfig> codecConfigs() {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  std::vector<CodecConfig> configs;
  for (const std::string& id : registry.ids()) configs.push_back({id, {}, id});
  if (registry.find("zstd")) {
    configs.push_back({"zstd", {{"shuffle", "0"}}, "zstd_shuffle0"});
    configs.push_back({"zstd", {{"level", "19"}}, "zstd_level19"});
  }
  if (registry.find("wavelet")) {
    configs.push_back({"wavelet", {{"mode", "lossless"}}, "wavelet_lossless"});
    configs.push_back({"wavelet", {{"max_error", "0.25"}}, "wavelet_max_error_0_25"});
    configs.push_back({"wavelet", {{"max_error", "40"}, {"levels", "1"}}, "wavelet_levels1"});
    // The octree coder (kind 4) beside the default run-length + zstd layout (kind 2).
    configs.push_back({"wavelet", {{"entropy", "octree"}}, "wavelet_entropy_octree"});
    configs.push_back(
        {"wavelet", {{"entropy", "octree"}, {"max_error", "0.25"}}, "wavelet_entropy_octree_0_25"});
  }
  if (registry.find("zfp")) {
    configs.push_back({"zfp", {{"tolerance", "0.5"}}, "zfp_tolerance_0_5"});
    configs.push_back({"zfp", {{"rate", "4"}}, "zfp_rate4"});
  }
  return configs;
}

// Hook for trainable codecs (vq, codec.h "trained"): a trained instance whose
// training set is the blocks of this suite's own 36^3 patterns of `type`.
std::unique_ptr<Codec> trainedForSuite(const CodecConfig& config, const Codec& untrained,
                                       VoxelType type);

std::unique_ptr<Codec> createCodec(const CodecConfig& config, VoxelType type = VoxelType::kU8) {
  std::unique_ptr<Codec> codec = CodecRegistry::withBuiltins().create(config.id, config.params);
  if (codec->needsTraining()) codec = trainedForSuite(config, *codec, type);
  return codec;
}

// The stated max-abs error bound of a lossy codec configuration on a brick of
// `type`, or nullopt when none is stated (which fails the suite: every lossy
// codec must state and meet one, STYLE.md "Tests").
std::optional<double> lossyMaxAbsBound(const CodecConfig& config, VoxelType type) {
  // vq clamps every decoded voxel to its brick's finite range, so its error is
  // at most that range, and so at most the type's (FORMAT.md "vq (id 4)").
  if (config.id == "vq") {
    switch (type) {
      case VoxelType::kU8:
        return 255.0;
      case VoxelType::kU16:
      case VoxelType::kI16:
        return 65535.0;
      case VoxelType::kF32:
        return 2.0 * double(std::numeric_limits<float>::max());
    }
  }
  // wavelet max_error and zfp tolerance are guarantees on every voxel (integer
  // types: after rounding, so below 1 they mean exact); both default to 1.
  if (config.id == "wavelet") {
    const auto it = config.params.find("max_error");
    return it == config.params.end() ? 1.0 : std::stod(it->second);
  }
  if (config.id == "zfp") {
    if (const auto it = config.params.find("tolerance"); it != config.params.end())
      return std::stod(it->second);
    if (!config.params.contains("rate")) return 1.0;
    // Fixed rate bounds the size, not the error: integer types are bounded by
    // their range only, f32 not at all (the suite still checks its decoder).
    switch (type) {
      case VoxelType::kU8:
        return 255.0;
      case VoxelType::kU16:
      case VoxelType::kI16:
        return 65535.0;
      case VoxelType::kF32:
        return std::numeric_limits<double>::infinity();
    }
  }
  return std::nullopt;
}

// ---------------------------------------------------------------------------
// Test bricks.

struct Dims {
  std::uint32_t nx, ny, nz;
};

BrickShape shapeOf(VoxelType type, Dims d) {
  return {type, d.nx, d.ny, d.nz};
}

template <typename T>
void put(Bytes& bytes, std::size_t index, T value) {
  std::memcpy(bytes.data() + index * sizeof(T), &value, sizeof(T));
}

// Stores `value` (in [0,1] of the type's useful range) as voxel `index`.
void putUnit(Bytes& bytes, VoxelType type, std::size_t index, double unit) {
  switch (type) {
    case VoxelType::kU8:
      return put(bytes, index, std::uint8_t(std::lround(unit * 255)));
    case VoxelType::kU16:
      return put(bytes, index, std::uint16_t(std::lround(unit * 65535)));
    case VoxelType::kI16:
      return put(bytes, index, std::int16_t(std::lround(unit * 65535) - 32768));
    case VoxelType::kF32:
      return put(bytes, index, float(unit * 1000.0 - 500.0));
  }
}

using UnitField = std::function<double(std::uint32_t, std::uint32_t, std::uint32_t)>;

Bytes fieldBrick(const BrickShape& shape, const UnitField& f) {
  Bytes bytes(shape.byteSize());
  for (std::uint32_t z = 0; z < shape.nz; ++z)
    for (std::uint32_t y = 0; y < shape.ny; ++y)
      for (std::uint32_t x = 0; x < shape.nx; ++x)
        putUnit(bytes, shape.type, (std::size_t(z) * shape.ny + y) * shape.nx + x, f(x, y, z));
  return bytes;
}

struct Pattern {
  std::string name;
  std::function<Bytes(const BrickShape&)> make;
};

std::vector<Pattern> patternsFor(VoxelType type) {
  std::vector<Pattern> patterns = {
      // Random bit patterns: for f32 these include NaNs with arbitrary payloads,
      // infinities, denormals and -0, all of which a lossless codec must keep.
      {"random",
       [](const BrickShape& s) {
         std::mt19937_64 rng(42);
         Bytes b(s.byteSize());
         for (std::byte& v : b) v = std::byte(rng() >> 56);
         return b;
       }},
      {"smooth",
       [](const BrickShape& s) {
         return fieldBrick(s, [](std::uint32_t x, std::uint32_t y, std::uint32_t z) {
           return 0.5 + 0.5 * std::sin(0.21 * x) * std::cos(0.17 * y) * std::sin(0.13 * z + 1.0);
         });
       }},
      {"constant",
       [](const BrickShape& s) {
         return fieldBrick(s, [](std::uint32_t, std::uint32_t, std::uint32_t) { return 0.3; });
       }},
      {"step_edge",
       [](const BrickShape& s) {
         return fieldBrick(s, [&s](std::uint32_t x, std::uint32_t, std::uint32_t) {
           return x < s.nx / 2 ? 0.0 : 1.0;
         });
       }},
      {"single_voxel_spike",
       [](const BrickShape& s) {
         return fieldBrick(s, [&s](std::uint32_t x, std::uint32_t y, std::uint32_t z) {
           return x == s.nx / 2 && y == s.ny / 2 && z == s.nz / 2 ? 1.0 : 0.0;
         });
       }},
  };
  if (type == VoxelType::kF32) {
    patterns.push_back({"all_nan", [](const BrickShape& s) {
                          Bytes b(s.byteSize());
                          for (std::size_t i = 0; i < s.voxelCount(); ++i)
                            put(b, i, std::numeric_limits<float>::quiet_NaN());
                          return b;
                        }});
    patterns.push_back(
        {"mixed_nan_inf", [](const BrickShape& s) {
           Bytes b(s.byteSize());
           const float special[] = {
               std::numeric_limits<float>::quiet_NaN(),
               -std::numeric_limits<float>::quiet_NaN(),
               std::bit_cast<float>(0x7FA00001u),  // signalling NaN payload
               std::numeric_limits<float>::infinity(),
               -std::numeric_limits<float>::infinity(),
               -0.0f,
               std::numeric_limits<float>::denorm_min(),
               std::numeric_limits<float>::max(),
           };
           for (std::size_t i = 0; i < s.voxelCount(); ++i)
             put(b, i, i % 3 == 0 ? special[(i / 3) % std::size(special)] : float(i) * 0.25f);
           return b;
         }});
  }
  return patterns;
}

std::unique_ptr<Codec> trainedForSuite(const CodecConfig& config, const Codec& untrained,
                                       VoxelType type) {
  // Training once per configuration and type; every instance is rebuilt from
  // the cached state (which is also what a store reader does).
  static std::mutex mutex;
  static std::map<std::string, Bytes> states;
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  const std::string key = config.name + "/" + std::string(toString(type));
  std::lock_guard lock(mutex);
  auto it = states.find(key);
  if (it == states.end()) {
    const TrainingRequest request = *untrained.trainingRequest();
    const BrickShape shape{type, 36, 36, 36};
    const std::size_t w = bytesPerVoxel(type), e = request.blockEdge;
    Bytes blocks;
    for (const Pattern& p : patternsFor(type)) {
      const Bytes brick = p.make(shape);
      for (std::size_t z0 = 0; z0 + e <= 36; z0 += e)
        for (std::size_t y0 = 0; y0 + e <= 36; y0 += e)
          for (std::size_t x0 = 0; x0 + e <= 36; x0 += e)
            for (std::size_t v = 0; v < e * e * e; ++v) {
              const std::size_t i = ((z0 + v / (e * e)) * 36 + y0 + (v / e) % e) * 36 + x0 + v % e;
              blocks.insert(blocks.end(), brick.begin() + std::ptrdiff_t(i * w),
                            brick.begin() + std::ptrdiff_t((i + 1) * w));
            }
    }
    WorkerPool pool(2);
    const Bytes state =
        untrained
            .trained(
                {.type = type, .blockEdge = request.blockEdge, .voxels = blocks, .pool = &pool})
            ->state();
    it = states.emplace(key, state).first;
  }
  return registry.createFromState(registry.find(untrained.id())->numericId, it->second);
}

// ---------------------------------------------------------------------------
// Helpers for hostile decoding.

// True if `ec` is one of the codec module's error codes.
bool isCodecError(std::error_code ec) {
  return ec && ec.category() == errorCategory() && ec.value() >= 1 && ec.value() <= 8;
}

// Decodes `payload` twice into buffers pre-filled with different bytes. Returns
// the error; on success also checks that both outputs agree, i.e. that the
// decoder wrote every output byte rather than leaving some untouched.
std::error_code decodeChecked(const Codec& codec, const BrickShape& shape,
                              std::span<const std::byte> payload) {
  Bytes a(shape.byteSize(), std::byte{0x00});
  Bytes b(shape.byteSize(), std::byte{0xFF});
  // A heap copy of exactly the payload's size, so reading past it is visible to ASan.
  const Bytes exact(payload.begin(), payload.end());
  const std::error_code ea = codec.decode(shape, exact, a);
  const std::error_code eb = codec.decode(shape, exact, b);
  EXPECT_EQ(ea, eb) << "decoding the same payload twice disagreed";
  if (!ea) {
    EXPECT_TRUE(a == b) << "a successful decode left output bytes unwritten";
  }
  return ea;
}

// Prefix lengths to try: all of them for small payloads, a sample for large ones.
std::vector<std::size_t> prefixLengths(std::size_t size) {
  std::vector<std::size_t> lengths;
  if (size <= 512) {
    for (std::size_t n = 0; n < size; ++n) lengths.push_back(n);
    return lengths;
  }
  for (std::size_t n = 0; n < 64; ++n) lengths.push_back(n);
  for (std::size_t k = 1; k < 64; ++k) lengths.push_back(size * k / 64);
  for (std::size_t n = size - 64; n < size; ++n) lengths.push_back(n);
  std::sort(lengths.begin(), lengths.end());
  lengths.erase(std::unique(lengths.begin(), lengths.end()), lengths.end());
  return lengths;
}

// ---------------------------------------------------------------------------
// The parameterised suite: codec configuration x voxel type x brick shape.

using ConformanceParam = std::tuple<CodecConfig, VoxelType, Dims>;

class CodecConformance : public ::testing::TestWithParam<ConformanceParam> {
 protected:
  void SetUp() override {
    config_ = std::get<0>(GetParam());
    shape_ = shapeOf(std::get<1>(GetParam()), std::get<2>(GetParam()));
    codec_ = createCodec(config_, shape_.type);
  }

  Bytes encode(const Bytes& voxels) const { return codec_->encode(shape_, voxels); }

  // Payloads of a few representative bricks for the hostile-input tests.
  std::vector<std::pair<std::string, Bytes>> samplePayloads() const {
    std::vector<std::pair<std::string, Bytes>> out;
    for (const Pattern& p : patternsFor(shape_.type))
      if (p.name == "random" || p.name == "smooth" || p.name == "constant")
        out.emplace_back(p.name, encode(p.make(shape_)));
    return out;
  }

  CodecConfig config_;
  BrickShape shape_;
  std::unique_ptr<Codec> codec_;
};

TEST_P(CodecConformance, RoundTripsEveryPattern) {
  for (const Pattern& pattern : patternsFor(shape_.type)) {
    SCOPED_TRACE(pattern.name + " " + shape_.toString());
    const Bytes voxels = pattern.make(shape_);
    const Bytes payload = encode(voxels);
    Bytes decoded(shape_.byteSize());
    ASSERT_EQ(codec_->decode(shape_, payload, decoded), std::error_code());
    const BrickError error = measureError(shape_, voxels, decoded);
    if (codec_->lossless()) {
      EXPECT_TRUE(decoded == voxels) << "lossless codec changed bits: " << error.toString();
    } else {
      const std::optional<double> bound = lossyMaxAbsBound(config_, shape_.type);
      ASSERT_TRUE(bound.has_value()) << config_.name << " is lossy but states no error bound";
      EXPECT_LE(error.maxAbsError, *bound) << error.toString();
    }
  }
}

TEST_P(CodecConformance, EncodesDeterministically) {
  const std::unique_ptr<Codec> second = createCodec(config_, shape_.type);
  for (const Pattern& pattern : patternsFor(shape_.type)) {
    SCOPED_TRACE(pattern.name);
    const Bytes voxels = pattern.make(shape_);
    const Bytes first = encode(voxels);
    EXPECT_TRUE(encode(voxels) == first) << "same codec, second encode differs";
    EXPECT_TRUE(second->encode(shape_, voxels) == first) << "a second instance encodes differently";
    Bytes fromThread;
    std::thread([&] { fromThread = encode(voxels); }).join();
    EXPECT_TRUE(fromThread == first) << "another thread encodes differently";
  }
}

TEST_P(CodecConformance, RejectsEncodeOfWrongSizedInput) {
  const Bytes tooShort(shape_.byteSize() - 1);
  const Bytes tooLong(shape_.byteSize() + 1);
  for (const Bytes* input : {&tooShort, &tooLong}) {
    try {
      codec_->encode(shape_, *input);
      ADD_FAILURE() << "encode accepted " << input->size() << " bytes for " << shape_.toString();
    } catch (const CodecError& e) {
      EXPECT_EQ(e.code(), Errc::kSizeMismatch) << e.what();
    }
  }
}

TEST_P(CodecConformance, RejectsEmptyPayloadAsTruncated) {
  EXPECT_EQ(decodeChecked(*codec_, shape_, {}), Errc::kTruncatedPayload);
}

TEST_P(CodecConformance, RejectsEveryTruncationAsTruncated) {
  for (const auto& [name, payload] : samplePayloads()) {
    SCOPED_TRACE(name);
    for (std::size_t n : prefixLengths(payload.size()))
      ASSERT_EQ(decodeChecked(*codec_, shape_, std::span(payload).first(n)),
                Errc::kTruncatedPayload)
          << "prefix of " << n << " of " << payload.size() << " bytes";
  }
}

TEST_P(CodecConformance, RejectsExtendedPayloadsAsTrailingBytes) {
  for (const auto& [name, payload] : samplePayloads()) {
    SCOPED_TRACE(name);
    for (std::byte extra : {std::byte{0x00}, std::byte{0xFF}}) {
      Bytes extended = payload;
      extended.push_back(extra);
      EXPECT_EQ(decodeChecked(*codec_, shape_, extended), Errc::kTrailingBytes);
    }
    Bytes doubled = payload;
    doubled.insert(doubled.end(), payload.begin(), payload.end());
    EXPECT_EQ(decodeChecked(*codec_, shape_, doubled), Errc::kTrailingBytes);
  }
}

TEST_P(CodecConformance, RejectsWrongSizedOutput) {
  const Bytes payload = encode(patternsFor(shape_.type)[1].make(shape_));
  for (std::size_t size : {shape_.byteSize() - 1, shape_.byteSize() + 1, std::size_t{0}}) {
    Bytes out(size);
    EXPECT_EQ(codec_->decode(shape_, payload, out), Errc::kSizeMismatch) << "output of " << size;
  }
}

TEST_P(CodecConformance, RejectsPayloadOfAnotherShape) {
  const Bytes payload = encode(patternsFor(shape_.type)[1].make(shape_));
  for (Dims other : {Dims{shape_.nx + 1, shape_.ny, shape_.nz}, Dims{2, 2, 2}}) {
    const BrickShape otherShape = shapeOf(shape_.type, other);
    if (otherShape.byteSize() == shape_.byteSize()) continue;
    const std::error_code ec = decodeChecked(*codec_, otherShape, payload);
    EXPECT_TRUE(isCodecError(ec)) << "decoded a " << shape_.toString() << " payload as "
                                  << otherShape.toString() << ": " << ec.message();
  }
}

TEST_P(CodecConformance, SurvivesBitFlipsWithAnErrorOrAFullBrick) {
  std::mt19937_64 rng(7);
  for (const auto& [name, payload] : samplePayloads()) {
    SCOPED_TRACE(name);
    std::vector<std::size_t> bits;
    // Every bit of the first 16 bytes (all headers), then a sample of the body.
    for (std::size_t bit = 0; bit < std::min<std::size_t>(payload.size(), 16) * 8; ++bit)
      bits.push_back(bit);
    for (int k = 0; k < 64; ++k) bits.push_back(rng() % (payload.size() * 8));
    for (std::size_t bit : bits) {
      Bytes flipped = payload;
      flipped[bit / 8] ^= std::byte(1u << (bit % 8));
      const std::error_code ec = decodeChecked(*codec_, shape_, flipped);
      EXPECT_TRUE(!ec || isCodecError(ec)) << "bit " << bit << ": " << ec.message();
    }
  }
}

TEST_P(CodecConformance, SurvivesGarbageWithAnErrorOrAFullBrick) {
  std::mt19937_64 rng(11);
  for (std::size_t size : {std::size_t{1}, std::size_t{2}, std::size_t{5}, std::size_t{9},
                           std::size_t{100}, shape_.byteSize(), shape_.byteSize() + 9}) {
    for (int trial = 0; trial < 8; ++trial) {
      Bytes garbage(size);
      for (std::byte& b : garbage) b = std::byte(rng() >> 56);
      const std::error_code ec = decodeChecked(*codec_, shape_, garbage);
      EXPECT_TRUE(!ec || isCodecError(ec)) << size << " bytes: " << ec.message();
    }
  }
}

TEST_P(CodecConformance, DecodesConcurrentlyFromOneInstance) {
  const Bytes voxels = patternsFor(shape_.type)[1].make(shape_);
  const Bytes payload = encode(voxels);
  // Lossy codecs do not give back `voxels`; every thread must give what one
  // decode gives.
  Bytes expected(shape_.byteSize());
  ASSERT_EQ(codec_->decode(shape_, payload, expected), std::error_code());
  if (codec_->lossless()) {
    EXPECT_TRUE(expected == voxels);
  }
  std::vector<std::thread> threads;
  std::array<int, 4> mismatches{};
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      Bytes out(shape_.byteSize());
      for (int i = 0; i < 20; ++i)
        if (codec_->decode(shape_, payload, out) || out != expected) ++mismatches[t];
    });
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(mismatches, (std::array<int, 4>{}));
}

std::string conformanceName(const ::testing::TestParamInfo<ConformanceParam>& info) {
  const auto& [config, type, dims] = info.param;
  return config.name + "_" + std::string(toString(type)) + "_" + std::to_string(dims.nx) + "x" +
         std::to_string(dims.ny) + "x" + std::to_string(dims.nz);
}

INSTANTIATE_TEST_SUITE_P(AllBuiltins, CodecConformance,
                         ::testing::Combine(::testing::ValuesIn(codecConfigs()),
                                            ::testing::Values(VoxelType::kU8, VoxelType::kU16,
                                                              VoxelType::kI16, VoxelType::kF32),
                                            ::testing::Values(Dims{36, 36, 36}, Dims{1, 1, 1},
                                                              Dims{5, 7, 3})),
                         conformanceName);

// ---------------------------------------------------------------------------
// raw (brickstore/FORMAT.md ("Brick payloads"), "raw").

TEST(RawPayload, IsTheVoxelsVerbatim) {
  const auto codec = CodecRegistry::withBuiltins().create("raw");
  const BrickShape shape{VoxelType::kU16, 2, 1, 1};
  const Bytes voxels = {std::byte{0x34}, std::byte{0x12}, std::byte{0xCD}, std::byte{0xAB}};
  EXPECT_TRUE(codec->encode(shape, voxels) == voxels);
}

TEST(RawPayload, RejectsShortAndLongPayloadsBySize) {
  const auto codec = CodecRegistry::withBuiltins().create("raw");
  const BrickShape shape{VoxelType::kF32, 3, 2, 1};  // 24 bytes
  Bytes out(shape.byteSize());
  EXPECT_EQ(codec->decode(shape, Bytes(23), out), Errc::kTruncatedPayload);
  EXPECT_EQ(codec->decode(shape, Bytes(25), out), Errc::kTrailingBytes);
  EXPECT_EQ(codec->decode(shape, Bytes(1000), out), Errc::kTrailingBytes);
  EXPECT_EQ(codec->decode(shape, Bytes(24, std::byte{0x5A}), out), std::error_code());
  EXPECT_TRUE(out == Bytes(24, std::byte{0x5A}));
}

// ---------------------------------------------------------------------------
// zstd (brickstore/FORMAT.md ("Brick payloads"), "zstd"). Hand-made frames below follow RFC 8878:
// magic, frame header descriptor, optional window descriptor / content size,
// then blocks with a 3-byte little-endian header (last flag, type, size).

Bytes bytesOf(std::initializer_list<unsigned> values) {
  Bytes out;
  for (unsigned v : values) out.push_back(std::byte(v));
  return out;
}

// A zstd payload with flags `flags` and a single-segment frame declaring
// `contentSize` (1-byte field, < 256) whose only block is a raw block of `data`.
Bytes handMadePayload(std::uint8_t flags, unsigned contentSize, const Bytes& data) {
  Bytes p = bytesOf({flags, 0x28, 0xB5, 0x2F, 0xFD, 0x20, contentSize});
  const unsigned header = unsigned(data.size()) << 3 | 1u;  // raw block, last
  for (unsigned v : {header & 0xFF, (header >> 8) & 0xFF, header >> 16}) p.push_back(std::byte(v));
  p.insert(p.end(), data.begin(), data.end());
  return p;
}

class ZstdPayload : public ::testing::Test {
 protected:
  std::unique_ptr<Codec> codec_ = CodecRegistry::withBuiltins().create("zstd");
  BrickShape u8Shape_{VoxelType::kU8, 4, 2, 1};    // 8 bytes
  BrickShape u16Shape_{VoxelType::kU16, 4, 1, 1};  // 8 bytes
  Bytes out_ = Bytes(8);
  Bytes data_ = bytesOf({1, 2, 3, 4, 5, 6, 7, 8});
};

TEST_F(ZstdPayload, DecodesAHandMadeFrameFromTheSpec) {
  ASSERT_EQ(codec_->decode(u8Shape_, handMadePayload(0x00, 8, data_), out_), std::error_code());
  EXPECT_TRUE(out_ == data_);
  // Shuffled u16: planes of low bytes (1 2 3 4) then high bytes (5 6 7 8).
  ASSERT_EQ(codec_->decode(u16Shape_, handMadePayload(0x01, 8, data_), out_), std::error_code());
  EXPECT_TRUE(out_ == bytesOf({1, 5, 2, 6, 3, 7, 4, 8}));
}

TEST_F(ZstdPayload, SetsTheShuffleFlagOnlyForMultiByteVoxels) {
  const auto noShuffle = CodecRegistry::withBuiltins().create("zstd", {{"shuffle", "0"}});
  EXPECT_EQ(codec_->encode(u16Shape_, data_)[0], std::byte{0x01});
  EXPECT_EQ(codec_->encode(u8Shape_, data_)[0], std::byte{0x00});
  EXPECT_EQ(noShuffle->encode(u16Shape_, data_)[0], std::byte{0x00});
}

TEST_F(ZstdPayload, RejectsEachReservedFlagBitAsBadHeader) {
  for (int bit = 1; bit < 8; ++bit) {
    Bytes p = codec_->encode(u16Shape_, data_);
    p[0] ^= std::byte(1u << bit);
    EXPECT_EQ(codec_->decode(u16Shape_, p, out_), Errc::kBadPayloadHeader) << "bit " << bit;
  }
}

TEST_F(ZstdPayload, RejectsTheShuffleFlagOnOneByteVoxelsAsBadHeader) {
  EXPECT_EQ(codec_->decode(u8Shape_, handMadePayload(0x01, 8, data_), out_),
            Errc::kBadPayloadHeader);
}

TEST_F(ZstdPayload, RejectsEachFrameMagicBitFlipAsCorruptEntropy) {
  const Bytes payload = codec_->encode(u16Shape_, data_);
  for (std::size_t bit = 8; bit < 5 * 8; ++bit) {
    Bytes p = payload;
    p[bit / 8] ^= std::byte(1u << (bit % 8));
    EXPECT_EQ(codec_->decode(u16Shape_, p, out_), Errc::kCorruptEntropy) << "bit " << bit;
  }
}

TEST_F(ZstdPayload, RejectsGarbageAfterTheFlagsAsCorruptEntropy) {
  std::mt19937_64 rng(3);
  for (std::size_t size : {5, 16, 200}) {
    Bytes p(size);
    for (std::byte& b : p) b = std::byte(rng() >> 56);
    p[0] = std::byte{0x01};
    p[1] = std::byte{0x00};  // not the first magic byte 0x28
    EXPECT_EQ(codec_->decode(u16Shape_, p, out_), Errc::kCorruptEntropy) << size << " bytes";
  }
}

TEST_F(ZstdPayload, RejectsASkippableFrameAsCorruptEntropy) {
  const Bytes p = bytesOf({0x00, 0x50, 0x2A, 0x4D, 0x18, 0x00, 0x00, 0x00, 0x00});
  EXPECT_EQ(codec_->decode(u8Shape_, p, out_), Errc::kCorruptEntropy);
}

TEST_F(ZstdPayload, RejectsAFrameWithoutContentSizeAsLimitExceeded) {
  // Frame header descriptor 0x00: no content size, one window descriptor byte.
  Bytes p = bytesOf({0x00, 0x28, 0xB5, 0x2F, 0xFD, 0x00, 0x00, 8 << 3 | 1, 0, 0});
  p.insert(p.end(), data_.begin(), data_.end());
  EXPECT_EQ(codec_->decode(u8Shape_, p, out_), Errc::kLimitExceeded);
}

TEST_F(ZstdPayload, RejectsADeclaredContentSizeOtherThanTheBricksAsSizeMismatch) {
  EXPECT_EQ(codec_->decode(u8Shape_, handMadePayload(0x00, 7, Bytes(7)), out_),
            Errc::kSizeMismatch);
  // An 8-byte content size field declaring 2^40 bytes: rejected before any allocation.
  Bytes p = bytesOf({0x00, 0x28, 0xB5, 0x2F, 0xFD, 0xE0, 0, 0, 0, 0, 0, 1, 0, 0, 8 << 3 | 1, 0, 0});
  p.insert(p.end(), data_.begin(), data_.end());
  EXPECT_EQ(codec_->decode(u8Shape_, p, out_), Errc::kSizeMismatch);
}

TEST_F(ZstdPayload, RejectsBlocksThatDisagreeWithTheContentSizeAsCorruptEntropy) {
  EXPECT_EQ(codec_->decode(u8Shape_, handMadePayload(0x00, 8, Bytes(7)), out_),
            Errc::kCorruptEntropy);
}

TEST_F(ZstdPayload, RejectsASecondFrameAsTrailingBytes) {
  Bytes p = handMadePayload(0x00, 8, data_);
  const Bytes again = handMadePayload(0x00, 8, data_);
  p.insert(p.end(), again.begin() + 1, again.end());
  EXPECT_EQ(codec_->decode(u8Shape_, p, out_), Errc::kTrailingBytes);
}

// ---------------------------------------------------------------------------
// The zstd frame rules are one definition (FORMAT.md "zstd frames") shared by
// every codec that stores a frame: a frame whose declared content size is not
// the one its container expects is kSizeMismatch in each of them (the wavelet
// codec used to call it kCorruptEntropy).

void append(Bytes& to, const Bytes& more) {
  to.insert(to.end(), more.begin(), more.end());
}

// One frame with a raw block of `content` (< 256 bytes), declaring its size.
Bytes oneRawBlockFrame(const Bytes& content) {
  Bytes f = bytesOf({0x28, 0xB5, 0x2F, 0xFD, 0x20, unsigned(content.size())});
  const unsigned header = unsigned(content.size()) << 3 | 1u;  // raw block, last
  for (unsigned v : {header & 0xFF, (header >> 8) & 0xFF, header >> 16}) f.push_back(std::byte(v));
  f.insert(f.end(), content.begin(), content.end());
  return f;
}

TEST(ZstdFrameRules, AContentSizeMismatchIsSizeMismatchInEveryCodecThatStoresAFrame) {
  const CodecRegistry registry = CodecRegistry::withBuiltins();
  const Bytes wrong = oneRawBlockFrame(bytesOf({7}));

  // zstd: flags byte, then the frame; the brick is 8 bytes.
  {
    const BrickShape shape{VoxelType::kU8, 8, 1, 1};
    Bytes out(shape.byteSize());
    Bytes p = bytesOf({0});
    append(p, oneRawBlockFrame(Bytes(8, std::byte{1})));
    ASSERT_EQ(registry.create("zstd")->decode(shape, p, out), std::error_code());
    p.resize(1);
    append(p, wrong);
    EXPECT_EQ(registry.create("zstd")->decode(shape, p, out), Errc::kSizeMismatch);
  }
  // wavelet, kind 3 (lossless) on a 2x1x1 u8 brick: levels 0, two tokens
  // (runs 0 0, mags 4 6), no corrections or exceptions, signs 0; content 4 bytes.
  {
    const BrickShape shape{VoxelType::kU8, 2, 1, 1};
    Bytes out(shape.byteSize());
    const Bytes head = bytesOf({3, 0, 2, 1, 1, /*levels*/ 0, /*count*/ 2, /*runs*/ 2,
                                /*mags*/ 2, /*corrections*/ 0, /*exceptions*/ 0, /*signs*/ 0});
    Bytes p = head;
    append(p, oneRawBlockFrame(bytesOf({0, 0, 4, 6})));
    ASSERT_EQ(registry.create("wavelet")->decode(shape, p, out), std::error_code());
    EXPECT_TRUE(out == bytesOf({5, 7}));
    p = head;
    append(p, wrong);
    EXPECT_EQ(registry.create("wavelet")->decode(shape, p, out), Errc::kSizeMismatch);
  }
  // vq with its zstd body: the frame follows the header (and the run list, empty
  // for finite voxels); replace it by one that holds a single byte.
  {
    const BrickShape shape{VoxelType::kF32, 36, 36, 36};
    const auto vq = createCodec({"vq", {}, "vq"}, VoxelType::kF32);
    Bytes out(shape.byteSize());
    Bytes p =
        vq->encode(shape, fieldBrick(shape, [](std::uint32_t x, std::uint32_t y, std::uint32_t z) {
                     return 0.5 + 0.4 * std::sin(0.2 * x) * std::cos(0.15 * y + 0.1 * z);
                   }));
    ASSERT_EQ(std::to_integer<unsigned>(p[0]) & 1u, 1u) << "the body is not zstd-compressed";
    ASSERT_EQ(vq->decode(shape, p, out), std::error_code());
    const Bytes magic = bytesOf({0x28, 0xB5, 0x2F, 0xFD});
    const auto at = std::search(p.begin() + 1, p.end(), magic.begin(), magic.end());
    ASSERT_NE(at, p.end());
    p.erase(at, p.end());
    append(p, wrong);
    EXPECT_EQ(vq->decode(shape, p, out), Errc::kSizeMismatch);
  }
}

// ---------------------------------------------------------------------------
// The adaptive binary range coder (codec/src/range_coder.h; FORMAT.md "wavelet",
// "Range coder"): exact round trips, deterministic output, and a decoder that
// tells an encoder's exact output from a truncated, extended or altered one.

struct CodedSymbols {
  std::vector<unsigned> bits;      // modelled bits, model = index % kModels
  std::vector<std::uint32_t> raw;  // direct values of rawWidth bits, one after each 16th bit
  std::vector<std::uint8_t> stream;
};

constexpr int kModels = 5;
constexpr int kRawWidth = 7;

CodedSymbols codeSymbols(std::uint32_t seed, std::size_t count) {
  std::mt19937 rng(seed);
  CodedSymbols c;
  // Skewed sources (p(1) from 1% to 70%) so the models matter.
  const double p1[kModels] = {0.01, 0.1, 0.3, 0.5, 0.7};
  std::array<detail::BitModel, kModels> models{};
  detail::RangeEncoder enc(c.stream);
  for (std::size_t i = 0; i < count; ++i) {
    const unsigned b = std::uniform_real_distribution<double>(0, 1)(rng) < p1[i % kModels];
    c.bits.push_back(b);
    enc.bit(models[i % kModels], b);
    if (i % 16 == 15) {
      c.raw.push_back(rng() & ((1u << kRawWidth) - 1));
      enc.direct(c.raw.back(), kRawWidth);
    }
  }
  enc.finish();
  return c;
}

// Decodes `c`'s symbols from `stream`; true if they all match and the decoder
// reports the stream as exactly an encoder's output.
bool decodesExactly(const CodedSymbols& c, const std::vector<std::uint8_t>& stream) {
  detail::RangeDecoder dec(stream.data(), stream.size());
  if (!dec.validStart()) return false;
  std::array<detail::BitModel, kModels> models{};
  bool same = true;
  std::size_t r = 0;
  for (std::size_t i = 0; i < c.bits.size(); ++i) {
    same &= dec.bit(models[i % kModels]) == c.bits[i];
    if (i % 16 == 15) same &= dec.direct(kRawWidth) == c.raw[r++];
  }
  return same && dec.finishedExactly();
}

TEST(RangeCoder, RoundTripsModelledAndDirectBitsExactly) {
  for (std::size_t count : {std::size_t{0}, std::size_t{1}, std::size_t{17}, std::size_t{20000}}) {
    const CodedSymbols c = codeSymbols(7, count);
    ASSERT_GE(c.stream.size(), 5u);
    EXPECT_EQ(c.stream[0], 0u) << "every stream starts with a 0 byte";
    EXPECT_TRUE(decodesExactly(c, c.stream)) << count << " symbols";
  }
}

TEST(RangeCoder, IsDeterministicAndCompressesSkewedBits) {
  const CodedSymbols a = codeSymbols(11, 20000), b = codeSymbols(11, 20000);
  EXPECT_EQ(a.stream, b.stream);
  // The five sources' mean entropy is 0.662 bits per modelled bit (H(0.01) =
  // 0.081, H(0.1) = 0.469, H(0.3) = H(0.7) = 0.881, H(0.5) = 1), plus 7/16
  // direct bits per symbol: 1.100 bits per symbol; adaptation may cost 3 %.
  const double bitsPerSymbol = 8.0 * double(a.stream.size()) / 20000.0;
  EXPECT_LT(bitsPerSymbol, 1.100 * 1.03);
  EXPECT_GT(bitsPerSymbol, 1.100 * 0.99);
}

TEST(RangeCoder, RejectsTruncatedExtendedAndNonzeroStartStreams) {
  const CodedSymbols c = codeSymbols(3, 3000);
  for (std::size_t cut = 0; cut < c.stream.size(); ++cut) {
    const std::vector<std::uint8_t> shorter(c.stream.begin(),
                                            c.stream.begin() + std::ptrdiff_t(cut));
    EXPECT_FALSE(decodesExactly(c, shorter)) << "cut to " << cut << " bytes";
  }
  for (std::uint8_t extra : {0x00, 0x5A, 0xFF}) {
    std::vector<std::uint8_t> longer = c.stream;
    longer.push_back(extra);
    EXPECT_FALSE(decodesExactly(c, longer)) << "extra byte " << int(extra);
  }
  std::vector<std::uint8_t> start = c.stream;
  start[0] = 1;
  detail::RangeDecoder dec(start.data(), start.size());
  EXPECT_FALSE(dec.validStart());
}

TEST(RangeCoder, DetectsEveryBitFlipOfAStream) {
  // The final code-is-zero check makes an undetected change about as likely as
  // 2^-24 per flip; this stream has about 3000 flips, all caught.
  const CodedSymbols c = codeSymbols(5, 3000);
  for (std::size_t bit = 0; bit < 8 * c.stream.size(); ++bit) {
    std::vector<std::uint8_t> flipped = c.stream;
    flipped[bit / 8] ^= std::uint8_t(1u << (bit % 8));
    EXPECT_FALSE(decodesExactly(c, flipped)) << "bit " << bit;
  }
}

TEST(RangeCoder, ADecoderReadsNothingOutsideItsSpan) {
  // Garbage of every small length: the decoder may only see those bytes (ASan
  // builds check it) and must not report an exact end for most of them.
  std::mt19937 rng(1);
  int exact = 0;
  for (std::size_t size = 0; size < 64; ++size) {
    std::vector<std::uint8_t> garbage(size);
    for (auto& g : garbage) g = std::uint8_t(rng());
    if (!garbage.empty()) garbage[0] = 0;
    detail::RangeDecoder dec(garbage.data(), garbage.size());
    detail::BitModel m;
    for (int i = 0; i < 200; ++i) dec.bit(m), dec.direct(3);
    exact += dec.finishedExactly();
  }
  EXPECT_EQ(exact, 0);
}

TEST(ZstdCompression, ShufflingShrinksASmoothU16Brick) {
  // The measurement behind the default shuffle=1 (brickstore/FORMAT.md ("Brick payloads")), on a
  // smaller smooth brick: it must keep holding for the default to stay.
  const BrickShape shape{VoxelType::kU16, 36, 36, 36};
  const Bytes voxels = fieldBrick(shape, [](std::uint32_t x, std::uint32_t y, std::uint32_t z) {
    const double r = std::sqrt(double(x * x + y * y + z * z)) / 62.4;
    return 0.5 + 0.5 * std::cos(3.0 * r) * std::cos(0.05 * z);
  });
  const auto registry = CodecRegistry::withBuiltins();
  const std::size_t shuffled = registry.create("zstd")->encode(shape, voxels).size();
  const std::size_t plain =
      registry.create("zstd", {{"shuffle", "0"}})->encode(shape, voxels).size();
  EXPECT_LT(shuffled, plain) << "shuffle " << shuffled << " bytes vs " << plain;
}

}  // namespace
}  // namespace volstream::codec
