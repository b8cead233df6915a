// The vq codec (Schneider & Westermann 2003, course notes ch. 48.3): training
// determinism, round trips with their measured error on hard bricks of every
// type, the compression target of issue 4 (>= 20:1 on u8 data, PSNR reported),
// and the payload and state rules of brickstore/FORMAT.md ("vq (id 4)").
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/metrics.h>
#include <volstream/codec/worker_pool.h>

namespace volstream::codec {
namespace {

using Bytes = std::vector<std::byte>;
constexpr std::uint8_t kVqId = 4;

template <typename T>
T at(const Bytes& b, std::size_t i) {
  T v;
  std::memcpy(&v, b.data() + i * sizeof(T), sizeof(T));
  return v;
}
template <typename T>
void set(Bytes& b, std::size_t i, T v) {
  std::memcpy(b.data() + i * sizeof(T), &v, sizeof(T));
}
template <typename T>
void setAt(Bytes& b, std::size_t offset, T v) {
  std::memcpy(b.data() + offset, &v, sizeof(T));
}

/// A brick of `shape` with voxel (x,y,z) = f(x,y,z) in [0,1], scaled to the
/// type's range (u8 0..255, u16 0..65535, i16 -32768..32767, f32 -500..500).
Bytes fieldBrick(const BrickShape& s, const std::function<double(double, double, double)>& f) {
  Bytes b(s.byteSize());
  for (std::uint32_t z = 0; z < s.nz; ++z)
    for (std::uint32_t y = 0; y < s.ny; ++y)
      for (std::uint32_t x = 0; x < s.nx; ++x) {
        const double u = std::clamp(f(x, y, z), 0.0, 1.0);
        const std::size_t i = (std::size_t(z) * s.ny + y) * s.nx + x;
        switch (s.type) {
          case VoxelType::kU8:
            set(b, i, std::uint8_t(std::lround(u * 255)));
            break;
          case VoxelType::kU16:
            set(b, i, std::uint16_t(std::lround(u * 65535)));
            break;
          case VoxelType::kI16:
            set(b, i, std::int16_t(std::lround(u * 65535) - 32768));
            break;
          case VoxelType::kF32:
            set(b, i, float(u * 1000.0 - 500.0));
            break;
        }
      }
  return b;
}

/// Marschner & Lobb's test signal (f_M = 6, alpha = 0.25) on [-1,1]^3.
double marschnerLobb(double x, double y, double z) {
  const double pi = std::numbers::pi;
  const double r = std::sqrt(x * x + y * y);
  const double rho = std::cos(2 * pi * 6 * std::cos(pi * r / 2));
  return (1 - std::sin(pi * z / 2) + 0.25 * (1 + rho)) / (2 * 1.25);
}

/// A head-like phantom: nested ellipsoids of constant density (Shepp-Logan
/// style) smoothed over about one voxel, plus a slow gradient.
double headLike(double x, double y, double z) {
  auto inside = [](double x, double y, double z, double a, double b, double c) {
    const double r = std::sqrt(x * x / (a * a) + y * y / (b * b) + z * z / (c * c));
    return std::clamp((1.0 - r) * 30.0 + 0.5, 0.0, 1.0);
  };
  double v =
      0.8 * inside(x, y, z, 0.69, 0.92, 0.81) - 0.5 * inside(x, y + 0.018, z, 0.66, 0.87, 0.78);
  v += 0.3 * inside(x - 0.22, y, z, 0.11, 0.31, 0.22) +
       0.3 * inside(x + 0.22, y, z, 0.16, 0.41, 0.28);
  v += 0.2 * inside(x, y - 0.35, z, 0.21, 0.25, 0.41) +
       0.1 * (z + 1) * inside(x, y, z, 0.69, 0.92, 0.81);
  return v;
}

/// The 36^3 bricks (32 interior + 2 apron, clamped at the border) of a
/// `edge`^3 volume sampling `f` on [-1,1]^3.
std::vector<Bytes> volumeBricks(VoxelType type, std::uint32_t edge,
                                const std::function<double(double, double, double)>& f) {
  const BrickShape shape{type, 36, 36, 36};
  std::vector<Bytes> bricks;
  const std::uint32_t n = edge / 32;
  for (std::uint32_t k = 0; k < n; ++k)
    for (std::uint32_t j = 0; j < n; ++j)
      for (std::uint32_t i = 0; i < n; ++i)
        bricks.push_back(fieldBrick(shape, [&](double u, double v, double w) {
          auto c = [&](double local, std::uint32_t b) {
            const double g = std::clamp(double(b) * 32 - 2 + local, 0.0, double(edge - 1));
            return (2 * g + 1) / edge - 1;
          };
          return f(c(u, i), c(v, j), c(w, k));
        }));
  return bricks;
}

/// All 4^3 blocks of `bricks` (36^3 each) as a training sample.
Bytes blocksOf(const std::vector<Bytes>& bricks, VoxelType type) {
  const std::size_t w = bytesPerVoxel(type);
  Bytes out;
  for (const Bytes& b : bricks)
    for (std::uint32_t bz = 0; bz < 9; ++bz)
      for (std::uint32_t by = 0; by < 9; ++by)
        for (std::uint32_t bx = 0; bx < 9; ++bx)
          for (std::uint32_t v = 0; v < 64; ++v) {
            const std::size_t x = bx * 4 + v % 4, y = by * 4 + (v / 4) % 4, z = bz * 4 + v / 16;
            const std::size_t i = (z * 36 + y) * 36 + x;
            out.insert(out.end(), b.begin() + std::ptrdiff_t(i * w),
                       b.begin() + std::ptrdiff_t((i + 1) * w));
          }
  return out;
}

std::unique_ptr<Codec> trainedVq(VoxelType type, const std::vector<Bytes>& bricks,
                                 const CodecParams& params = {}, int threads = 2) {
  const auto untrained = CodecRegistry::withBuiltins().create("vq", params);
  const Bytes sample = blocksOf(bricks, type);
  WorkerPool pool(threads);
  return untrained->trained({.type = type, .blockEdge = 4, .voxels = sample, .pool = &pool});
}

/// A mixed training set: smooth, head-like and step bricks.
std::vector<Bytes> mixedBricks(VoxelType type) {
  std::vector<Bytes> bricks = volumeBricks(type, 64, headLike);
  for (Bytes& b : volumeBricks(type, 64, marschnerLobb)) bricks.push_back(std::move(b));
  const BrickShape shape{type, 36, 36, 36};
  bricks.push_back(fieldBrick(shape, [](double x, double, double) { return x < 18 ? 0.0 : 1.0; }));
  return bricks;
}

// ---------------------------------------------------------------------------

TEST(VqCodec, IsRegisteredAsTrainableIdFour) {
  const auto registry = CodecRegistry::withBuiltins();
  const CodecRegistry::Entry* e = registry.find("vq");
  ASSERT_NE(e, nullptr);
  EXPECT_EQ(e->numericId, kVqId);
  EXPECT_TRUE(e->stateful());
  const auto codec = registry.create("vq");
  EXPECT_TRUE(codec->needsTraining());
  EXPECT_FALSE(codec->lossless());
  EXPECT_TRUE(codec->state().empty());
  EXPECT_FALSE(registry.create("zstd")->needsTraining());
}

TEST(VqCodec, UntrainedCodecRefusesToEncodeOrDecode) {
  const auto codec = CodecRegistry::withBuiltins().create("vq");
  const BrickShape shape{VoxelType::kU8, 4, 4, 4};
  Bytes out(shape.byteSize());
  EXPECT_EQ(codec->decode(shape, Bytes(64), out), Errc::kMissingCodecState);
  try {
    codec->encode(shape, Bytes(64));
    ADD_FAILURE() << "untrained encode succeeded";
  } catch (const CodecError& e) {
    EXPECT_EQ(e.code(), Errc::kMissingCodecState) << e.what();
  }
}

TEST(VqCodec, RejectsBadParameters) {
  const auto registry = CodecRegistry::withBuiltins();
  for (const CodecParams& p :
       {CodecParams{{"codebook", "512"}}, CodecParams{{"codebook", "0"}},
        CodecParams{{"zstd", "2"}}, CodecParams{{"levels", "3"}}, CodecParams{{"iterations", "0"}},
        CodecParams{{"iterations", "101"}}}) {
    try {
      registry.create("vq", p);
      ADD_FAILURE() << "accepted " << p.begin()->first << "=" << p.begin()->second;
    } catch (const CodecError& e) {
      EXPECT_EQ(e.code(), Errc::kBadParameter) << e.what();
    }
  }
  try {
    registry.create("vq", {{"codebook", "512"}});
  } catch (const CodecError& e) {
    EXPECT_NE(std::string(e.what()).find("256, 1024, 4096"), std::string::npos) << e.what();
  }
}

TEST(VqCodec, TrainingIsDeterministicWhateverTheThreadCount) {
  const auto bricks = volumeBricks(VoxelType::kU8, 64, headLike);
  const auto a = trainedVq(VoxelType::kU8, bricks, {}, 1);
  const auto b = trainedVq(VoxelType::kU8, bricks, {}, 4);
  ASSERT_FALSE(a->needsTraining());
  EXPECT_TRUE(a->state() == b->state());
  const BrickShape shape{VoxelType::kU8, 36, 36, 36};
  EXPECT_TRUE(a->encode(shape, bricks[3]) == b->encode(shape, bricks[3]));
}

// The LBG iteration count is a trade of training time against error: more
// iterations never leave the codebooks worse on the data they were trained on.
TEST(VqCodec, MoreLbgIterationsNeverRaiseTheErrorOnTheTrainingData) {
  const auto bricks = volumeBricks(VoxelType::kU8, 64, headLike);
  const BrickShape shape{VoxelType::kU8, 36, 36, 36};
  double previous = std::numeric_limits<double>::infinity();
  for (const char* iterations : {"1", "6", "20"}) {
    const auto codec = trainedVq(VoxelType::kU8, bricks, {{"iterations", iterations}});
    double sumSq = 0;
    for (const Bytes& brick : bricks) {
      Bytes decoded(brick.size());
      ASSERT_FALSE(codec->decode(shape, codec->encode(shape, brick), decoded));
      for (std::size_t i = 0; i < brick.size(); ++i) {
        const double d = double(std::to_integer<int>(decoded[i])) - std::to_integer<int>(brick[i]);
        sumSq += d * d;
      }
    }
    std::printf("  iterations %s: sum of squared errors %.0f\n", iterations, sumSq);
    EXPECT_LE(sumSq, previous * 1.001) << iterations;
    previous = sumSq;
  }
  // The default is 6 iterations.
  EXPECT_TRUE(trainedVq(VoxelType::kU8, bricks)->state() ==
              trainedVq(VoxelType::kU8, bricks, {{"iterations", "6"}})->state());
}

// The encoder's indices are the nearest codewords (FORMAT.md, "vq": squared
// Euclidean distance), whatever its search visits or skips: each block's
// chosen entries are checked against a brute-force search over the whole
// codebook read back from the state, in double precision.
TEST(VqCodec, EveryIndexIsTheNearestCodewordOfAFullSearch) {
  const auto bricks = volumeBricks(VoxelType::kU8, 64, headLike);
  const auto codec = trainedVq(VoxelType::kU8, bricks, {{"codebook", "1024"}, {"zstd", "0"}});
  const Bytes state = codec->state();
  const auto u32 = [](const std::byte* p) {
    std::uint32_t v;
    std::memcpy(&v, p, 4);
    return v;
  };
  const std::uint32_t k8 = u32(state.data() + 8), k64 = u32(state.data() + 12);
  ASSERT_EQ(k8, 1024u);
  std::vector<float> c8(std::size_t(k8) * 8), c64(std::size_t(k64) * 64);
  std::memcpy(c8.data(), state.data() + 16, 4 * c8.size());
  std::memcpy(c64.data(), state.data() + 16 + 4 * c8.size(), 4 * c64.size());
  // The least squared distance from `v` to any entry of `book`, and to entry `chosen`.
  const auto distances = [](const std::vector<float>& book, std::size_t dim, const double* v,
                            std::uint32_t chosen) {
    double best = std::numeric_limits<double>::infinity(), mine = 0;
    for (std::size_t k = 0; k < book.size() / dim; ++k) {
      double d = 0;
      for (std::size_t c = 0; c < dim; ++c)
        d += (v[c] - book[k * dim + c]) * (v[c] - book[k * dim + c]);
      best = std::min(best, d);
      if (k == chosen) mine = d;
    }
    return std::pair(best, mine);
  };
  const BrickShape shape{VoxelType::kU8, 36, 36, 36};
  std::size_t blocks = 0, exact = 0;
  for (const std::size_t brickIndex : {std::size_t(0), std::size_t(5)}) {
    const Bytes& brick = bricks[brickIndex];
    const Bytes payload = codec->encode(shape, brick);
    ASSERT_EQ(std::to_integer<int>(payload[0]) & 1, 0);  // body not zstd
    float meanBase, meanStep;
    std::memcpy(&meanBase, payload.data() + 16, 4);
    std::memcpy(&meanStep, payload.data() + 20, 4);
    const std::byte* body = payload.data() + 32;
    // u8 means, u16 indices; each array starts at a multiple of 4.
    const auto pad4 = [](std::size_t n) { return (n + 3) / 4 * 4; };
    const std::size_t nb = 9 * 9 * 9, m8 = pad4(nb), m64 = m8 + pad4(2 * nb);
    ASSERT_EQ(payload.size(), 32 + m64 + pad4(2 * nb));
    for (std::size_t b = 0; b < nb; ++b, ++blocks) {
      const std::size_t bx = b % 9, by = (b / 9) % 9, bz = b / 81;
      double x[64];
      for (std::size_t v = 0; v < 64; ++v) {
        const std::size_t i = ((bz * 4 + v / 16) * 36 + by * 4 + (v / 4) % 4) * 36 + bx * 4 + v % 4;
        x[v] = std::to_integer<int>(brick[i]);
      }
      const float m = meanBase + float(std::to_integer<int>(body[b])) * meanStep;
      std::uint16_t i8, i64;
      std::memcpy(&i8, body + m8 + 2 * b, 2);
      std::memcpy(&i64, body + m64 + 2 * b, 2);
      double d8[8] = {};
      for (std::size_t v = 0; v < 64; ++v) {
        const std::size_t o = ((v / 16) / 2) * 4 + (((v / 4) % 4) / 2) * 2 + (v % 4) / 2;
        d8[o] += x[v] / 8;
      }
      for (double& d : d8) d -= m;
      const auto [best8, mine8] = distances(c8, 8, d8, i8);
      EXPECT_LE(mine8, best8 * (1 + 1e-5) + 1e-9) << "block " << b << " of brick " << brickIndex;
      double r[64];
      for (std::size_t v = 0; v < 64; ++v) {
        const std::size_t o = ((v / 16) / 2) * 4 + (((v / 4) % 4) / 2) * 2 + (v % 4) / 2;
        r[v] = x[v] - double(m + c8[std::size_t(i8) * 8 + o]);
      }
      const auto [best64, mine64] = distances(c64, 64, r, i64);
      EXPECT_LE(mine64, best64 * (1 + 1e-5) + 1e-9) << "block " << b << " of brick " << brickIndex;
      exact += mine8 == best8 && mine64 == best64;
    }
  }
  std::printf("  %zu blocks, %zu with both indices exactly the double-precision nearest\n", blocks,
              exact);
}

TEST(VqCodec, StateRoundTripsThroughTheRegistry) {
  const auto bricks = volumeBricks(VoxelType::kU16, 64, marschnerLobb);
  const auto trained = trainedVq(VoxelType::kU16, bricks);
  const Bytes state = trained->state();
  // Header plus two 256-entry codebooks of f32.
  EXPECT_EQ(state.size(), 16u + 4u * (256 * 8 + 256 * 64));
  const auto restored = CodecRegistry::withBuiltins().createFromState(kVqId, state);
  EXPECT_TRUE(restored->state() == state);
  const BrickShape shape{VoxelType::kU16, 36, 36, 36};
  const Bytes payload = trained->encode(shape, bricks[1]);
  EXPECT_TRUE(restored->encode(shape, bricks[1]) == payload);
  Bytes a(shape.byteSize()), b(shape.byteSize());
  ASSERT_FALSE(trained->decode(shape, payload, a));
  ASSERT_FALSE(restored->decode(shape, payload, b));
  EXPECT_TRUE(a == b);
}

struct PatternCase {
  const char* name;
  std::function<double(double, double, double)> f;
};

std::vector<PatternCase> hardPatterns() {
  return {
      {"smooth",
       [](double x, double y, double z) {
         return 0.5 + 0.5 * std::sin(0.21 * x) * std::cos(0.17 * y) * std::sin(0.13 * z + 1.0);
       }},
      {"constant", [](double, double, double) { return 0.3; }},
      {"step_edge", [](double x, double, double) { return x < 18 ? 0.0 : 1.0; }},
      {"single_voxel_spike",
       [](double x, double y, double z) { return x == 18 && y == 18 && z == 18 ? 1.0 : 0.0; }},
  };
}

TEST(VqCodec, RoundTripsHardBricksOfEveryTypeWithinTheirMeasuredError) {
  for (VoxelType type : {VoxelType::kU8, VoxelType::kU16, VoxelType::kI16, VoxelType::kF32}) {
    const auto codec = trainedVq(type, mixedBricks(type));
    const BrickShape shape{type, 36, 36, 36};
    const double typeRange = type == VoxelType::kU8 ? 255 : type == VoxelType::kF32 ? 1000 : 65535;
    for (const PatternCase& p : hardPatterns()) {
      SCOPED_TRACE(std::string(p.name) + " " + shape.toString());
      const Bytes voxels = fieldBrick(shape, p.f);
      const Bytes payload = codec->encode(shape, voxels);
      Bytes decoded(shape.byteSize());
      ASSERT_EQ(codec->decode(shape, payload, decoded), std::error_code());
      const BrickError e = measureError(shape, voxels, decoded);
      const BrickStats in = brickStats(shape, voxels), out = brickStats(shape, decoded);
      std::printf("[vq] %-18s %-3s  %6zu bytes (%5.1f:1)  %s\n", p.name,
                  std::string(toString(type)).c_str(), payload.size(),
                  double(shape.byteSize()) / double(payload.size()), e.toString().c_str());
      // Decoded values never leave the brick's range.
      EXPECT_GE(out.min, in.min);
      EXPECT_LE(out.max, in.max);
      EXPECT_EQ(e.nanMismatches + e.infMismatches, 0u);
      if (std::string(p.name) == "constant") {
        EXPECT_TRUE(e.exact()) << e.toString();
      } else if (std::string(p.name) == "smooth") {
        EXPECT_GE(e.psnr, 30.0) << e.toString();
        EXPECT_LE(e.maxAbsError, 0.25 * typeRange) << e.toString();
      } else {
        EXPECT_GE(e.psnr, 20.0) << e.toString();
      }
    }
  }
}

TEST(VqCodec, KeepsNanAndInfExactlyAndEverythingElseFinite) {
  const BrickShape shape{VoxelType::kF32, 36, 36, 36};
  const auto codec = trainedVq(VoxelType::kF32, mixedBricks(VoxelType::kF32));
  Bytes voxels =
      fieldBrick(shape, [](double x, double y, double z) { return (x + y + z) / 105.0; });
  const float special[] = {
      std::numeric_limits<float>::quiet_NaN(), std::bit_cast<float>(0x7FA00001u),
      std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity()};
  for (std::size_t i = 5; i < shape.voxelCount(); i += 211) set(voxels, i, special[i % 4]);
  for (std::size_t i = 1000; i < 1100; ++i) set(voxels, i, special[0]);  // one long run
  const Bytes payload = codec->encode(shape, voxels);
  Bytes decoded(shape.byteSize());
  ASSERT_EQ(codec->decode(shape, payload, decoded), std::error_code());
  for (std::size_t i = 0; i < shape.voxelCount(); ++i) {
    const float a = at<float>(voxels, i), b = at<float>(decoded, i);
    if (std::isfinite(a))
      ASSERT_TRUE(std::isfinite(b)) << i;
    else
      ASSERT_EQ(std::bit_cast<std::uint32_t>(a), std::bit_cast<std::uint32_t>(b)) << i;
  }
  const BrickError e = measureError(shape, voxels, decoded);
  EXPECT_GE(e.psnr, 30.0) << e.toString();
}

TEST(VqCodec, ReachesTwentyToOneOnSmoothU8PhantomsAndReportsPsnr) {
  // Issue 4's target: "the VQ codec reaches at least 20:1 on u8 data with its
  // PSNR reported". Bricks of two 128^3 phantoms, trained on their own blocks
  // (as the builder does per volume).
  const BrickShape shape{VoxelType::kU8, 36, 36, 36};
  for (const auto& [name, f] :
       {std::pair<const char*, double (*)(double, double, double)>{"marschner-lobb", marschnerLobb},
        {"head-like", headLike}}) {
    const auto bricks = volumeBricks(VoxelType::kU8, 128, f);
    for (const char* size : {"256", "1024"}) {
      const auto codec = trainedVq(VoxelType::kU8, bricks, {{"codebook", size}});
      std::size_t raw = 0, stored = 0;
      double sumSq = 0, lo = 255, hi = 0, maxAbs = 0;
      for (const Bytes& b : bricks) {
        const Bytes payload = codec->encode(shape, b);
        Bytes decoded(shape.byteSize());
        ASSERT_EQ(codec->decode(shape, payload, decoded), std::error_code());
        const BrickError e = measureError(shape, b, decoded);
        const BrickStats s = brickStats(shape, b);
        raw += shape.byteSize();
        stored += payload.size();
        sumSq += e.rmsError * e.rmsError * double(shape.voxelCount());
        lo = std::min(lo, s.min);
        hi = std::max(hi, s.max);
        maxAbs = std::max(maxAbs, e.maxAbsError);
      }
      const double rms = std::sqrt(sumSq / double(bricks.size() * shape.voxelCount()));
      const double psnr = 20 * std::log10((hi - lo) / rms);
      const double ratio = double(raw) / double(stored);
      const double withBooks = double(raw) / double(stored + codec->state().size());
      std::printf(
          "[vq] %s u8 128^3, codebook %s: ratio %.1f:1 (%.1f:1 with codebooks), "
          "%.3f bits/voxel, PSNR %.2f dB, rms %.3f, max abs %.0f\n",
          name, size, ratio, withBooks, 8.0 / ratio, psnr, rms, maxAbs);
      RecordProperty(std::string(name) + "_" + size + "_ratio", std::to_string(ratio));
      RecordProperty(std::string(name) + "_" + size + "_psnr", std::to_string(psnr));
      if (std::string(size) == "256") {
        EXPECT_GE(ratio, 20.0);
      }
      EXPECT_GE(psnr, 30.0);
    }
  }
}

TEST(VqCodec, LargeCodebooksUseSixteenBitIndicesAndSurviveTinySamples) {
  // 300 blocks cannot fill 4096 entries: training stops splitting when no cell
  // can be split and the unused entries stay zero (valid, never chosen).
  const BrickShape shape{VoxelType::kU8, 12, 12, 12};
  std::vector<Bytes> bricks = {fieldBrick({VoxelType::kU8, 36, 36, 36}, headLike)};
  Bytes sample = blocksOf(bricks, VoxelType::kU8);
  sample.resize(300 * 64);
  const auto codec = CodecRegistry::withBuiltins()
                         .create("vq", {{"codebook", "4096"}, {"zstd", "0"}})
                         ->trained({.type = VoxelType::kU8, .blockEdge = 4, .voxels = sample});
  EXPECT_EQ(codec->state().size(), 16u + 4u * (4096 * 8 + 4096 * 64));
  const Bytes voxels = fieldBrick(shape, [](double x, double y, double) { return (x + y) / 22; });
  const Bytes payload = codec->encode(shape, voxels);
  // 27 blocks: 32-byte header, 27 means (u8, padded to 28), 27 + 27 u16 indices.
  EXPECT_EQ(payload.size(), 32u + 28 + 56 + 56);
  EXPECT_EQ(payload[0], std::byte{0x0C});
  Bytes decoded(shape.byteSize());
  ASSERT_EQ(codec->decode(shape, payload, decoded), std::error_code());
  // An index of 4096 is out of range.
  Bytes bad = payload;
  setAt<std::uint16_t>(bad, 32 + 28 + 56 + 2 * 5, 4096);
  EXPECT_EQ(codec->decode(shape, bad, decoded), Errc::kBadPayloadHeader);
  bad = payload;
  setAt<std::uint16_t>(bad, 32 + 28 + 2 * 26, 4096);
  EXPECT_EQ(codec->decode(shape, bad, decoded), Errc::kBadPayloadHeader);
}

// ---------------------------------------------------------------------------
// Payload rules (brickstore/FORMAT.md, "vq (id 4)").

class VqPayload : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    u8_ = trainedVq(VoxelType::kU8, mixedBricks(VoxelType::kU8), {{"zstd", "0"}}).release();
    f32_ = trainedVq(VoxelType::kF32, mixedBricks(VoxelType::kF32)).release();
  }
  static void TearDownTestSuite() {
    delete u8_;
    delete f32_;
  }
  static const Codec* u8_;
  static const Codec* f32_;
  const BrickShape u8Shape_{VoxelType::kU8, 9, 6, 5};  // 3 x 2 x 2 = 12 blocks
  const BrickShape f32Shape_{VoxelType::kF32, 36, 36, 36};

  Bytes u8Payload() const {
    return u8_->encode(u8Shape_, fieldBrick(u8Shape_, [](double x, double y, double z) {
                         return (x * x + y + 3 * z) / 110;
                       }));
  }
  Bytes f32Payload() const {
    Bytes v = fieldBrick(f32Shape_, headLike);
    for (std::size_t i = 7; i < 400; i += 13) set(v, i, std::numeric_limits<float>::quiet_NaN());
    return f32_->encode(f32Shape_, v);
  }
  std::error_code decodeU8(const Bytes& p) const {
    Bytes out(u8Shape_.byteSize());
    return u8_->decode(u8Shape_, p, out);
  }
  std::error_code decodeF32(const Bytes& p) const {
    Bytes out(f32Shape_.byteSize());
    return f32_->decode(f32Shape_, p, out);
  }
};
const Codec* VqPayload::u8_ = nullptr;
const Codec* VqPayload::f32_ = nullptr;

TEST_F(VqPayload, HasTheDocumentedLayout) {
  const Bytes p = u8Payload();
  // 12 blocks: header 32, means 12, index8 12, index64 12 (each already a multiple of 4).
  ASSERT_EQ(p.size(), 32u + 12 + 12 + 12);
  EXPECT_EQ(p[0], std::byte{0x00});        // raw body, u8 means, 8-bit indices
  EXPECT_EQ(at<std::uint32_t>(p, 1), 0u);  // run count (bytes 4..7)
  EXPECT_EQ(at<std::uint16_t>(p, 4), 9u);
  EXPECT_EQ(at<std::uint16_t>(p, 5), 6u);
  EXPECT_EQ(at<std::uint16_t>(p, 6), 5u);
  EXPECT_EQ(at<std::uint16_t>(p, 7), 0u);
  const Bytes f = f32Payload();
  EXPECT_EQ(f[0] & std::byte{0x03}, std::byte{0x03});  // zstd body, u16 means
  EXPECT_EQ(at<std::uint32_t>(f, 1), 31u);             // 31 single-voxel NaN runs
}

TEST_F(VqPayload, DecodesAHandMadePayloadFromTheSpec) {
  // A 2x1x1 u8 brick is one padded block. mean = base + q * step = 10 + 4 * 2.5
  // = 20; both indices 0 (the zero vectors): every voxel decodes to 20. With
  // lo = hi = 7 the clamp gives 7.
  const BrickShape shape{VoxelType::kU8, 2, 1, 1};
  Bytes p(32 + 4 + 4 + 4);
  setAt<std::uint16_t>(p, 8, 2);
  setAt<std::uint16_t>(p, 10, 1);
  setAt<std::uint16_t>(p, 12, 1);
  setAt<float>(p, 16, 10.f);
  setAt<float>(p, 20, 2.5f);
  setAt<float>(p, 24, 0.f);
  setAt<float>(p, 28, 255.f);
  p[32] = std::byte{4};
  Bytes out(2);
  ASSERT_EQ(u8_->decode(shape, p, out), std::error_code());
  EXPECT_EQ(out, (Bytes{std::byte{20}, std::byte{20}}));
  setAt<float>(p, 24, 7.f);
  setAt<float>(p, 28, 7.f);
  ASSERT_EQ(u8_->decode(shape, p, out), std::error_code());
  EXPECT_EQ(out, (Bytes{std::byte{7}, std::byte{7}}));
}

TEST_F(VqPayload, RejectsEveryTruncationAndExtension) {
  const auto check = [](const Bytes& p,
                        const std::function<std::error_code(const Bytes&)>& decode) {
    for (std::size_t n = 0; n < p.size(); n += (n < 64 ? 1 : 7)) {
      const Bytes prefix(p.begin(), p.begin() + std::ptrdiff_t(n));
      EXPECT_EQ(decode(prefix), Errc::kTruncatedPayload) << n << " of " << p.size();
    }
    Bytes longer = p;
    longer.push_back(std::byte{0});
    EXPECT_EQ(decode(longer), Errc::kTrailingBytes);
  };
  check(u8Payload(), [&](const Bytes& p) { return decodeU8(p); });
  check(f32Payload(), [&](const Bytes& p) { return decodeF32(p); });
}

TEST_F(VqPayload, RejectsReservedBitsAndBadHeaderFields) {
  const Bytes good = u8Payload();
  ASSERT_EQ(decodeU8(good), std::error_code());
  auto expectBad = [&](const std::function<void(Bytes&)>& edit, std::error_code want,
                       const char* what) {
    Bytes p = good;
    edit(p);
    EXPECT_EQ(decodeU8(p), want) << what;
  };
  for (int bit = 4; bit < 8; ++bit)
    expectBad([bit](Bytes& p) { p[0] |= std::byte(1u << bit); }, Errc::kBadPayloadHeader,
              "reserved flag");
  expectBad([](Bytes& p) { p[0] |= std::byte{0x02}; }, Errc::kBadPayloadHeader, "u16 means on u8");
  expectBad([](Bytes& p) { p[0] |= std::byte{0x04}; }, Errc::kBadPayloadHeader,
            "index width vs state");
  expectBad([](Bytes& p) { p[2] = std::byte{1}; }, Errc::kBadPayloadHeader, "reserved byte 2");
  expectBad([](Bytes& p) { p[15] = std::byte{1}; }, Errc::kBadPayloadHeader,
            "reserved bytes 14..15");
  expectBad([](Bytes& p) { setAt<std::uint32_t>(p, 4, 1); }, Errc::kBadPayloadHeader, "runs on u8");
  expectBad([](Bytes& p) { setAt<std::uint16_t>(p, 8, 10); }, Errc::kSizeMismatch, "extent x");
  expectBad([](Bytes& p) { setAt<std::uint16_t>(p, 12, 4); }, Errc::kSizeMismatch, "extent z");
  expectBad([](Bytes& p) { setAt<float>(p, 16, NAN); }, Errc::kBadPayloadHeader, "NaN base");
  expectBad([](Bytes& p) { setAt<float>(p, 20, -1.f); }, Errc::kBadPayloadHeader, "negative step");
  expectBad([](Bytes& p) { setAt<float>(p, 24, 300.f); }, Errc::kBadPayloadHeader, "lo > hi");
  expectBad([](Bytes& p) { setAt<float>(p, 24, 0.5f); }, Errc::kBadPayloadHeader, "fractional lo");
  expectBad([](Bytes& p) { setAt<float>(p, 28, 256.f); }, Errc::kBadPayloadHeader, "hi > 255");
}

TEST_F(VqPayload, RejectsBadRunsInFloatBricks) {
  const Bytes good = f32Payload();
  ASSERT_EQ(decodeF32(good), std::error_code());
  auto expectBad = [&](const std::function<void(Bytes&)>& edit, const char* what) {
    Bytes p = good;
    edit(p);
    EXPECT_EQ(decodeF32(p), Errc::kBadPayloadHeader) << what;
  };
  expectBad([](Bytes& p) { setAt<std::uint32_t>(p, 32 + 4, 0); }, "zero length");
  expectBad([](Bytes& p) { setAt<std::uint32_t>(p, 32 + 12, 7); }, "overlapping start");
  expectBad([](Bytes& p) { setAt<float>(p, 32 + 8, 1.5f); }, "finite value");
  expectBad([](Bytes& p) { setAt<std::uint32_t>(p, 32 + 12 * 30, 36 * 36 * 36); },
            "past the brick");
  expectBad([](Bytes& p) { setAt<std::uint32_t>(p, 4, 36 * 36 * 36 + 1); },
            "more runs than voxels");
}

TEST_F(VqPayload, RejectsIndexPaddingAndGarbageBodies) {
  const BrickShape shape{VoxelType::kU8, 9, 6, 6};  // 3 x 2 x 2 = 12 blocks
  const Bytes voxels(shape.byteSize(), std::byte{9});
  Bytes p = u8_->encode(shape, voxels);
  ASSERT_EQ(p.size(), 32u + 12 * 3);
  Bytes out(shape.byteSize());
  ASSERT_EQ(u8_->decode(shape, p, out), std::error_code());
  EXPECT_EQ(out, voxels);
  // 17x4x4 is 5 blocks: each array is padded from 5 to 8 bytes with zeros.
  const BrickShape padded{VoxelType::kU8, 17, 4, 4};
  Bytes q = u8_->encode(padded, Bytes(padded.byteSize(), std::byte{3}));
  ASSERT_EQ(q.size(), 32u + 3 * 8);
  Bytes o2(padded.byteSize());
  ASSERT_EQ(u8_->decode(padded, q, o2), std::error_code());
  for (std::size_t off : {32 + 5, 32 + 8 + 7, 32 + 16 + 6}) {
    Bytes bad = q;
    bad[off] = std::byte{1};
    EXPECT_EQ(u8_->decode(padded, bad, o2), Errc::kBadPayloadHeader) << off;
  }
  // zstd flag on a body that is not a zstd frame.
  Bytes z = q;
  z[0] |= std::byte{0x01};
  EXPECT_EQ(u8_->decode(padded, z, o2), Errc::kCorruptEntropy);
}

TEST_F(VqPayload, RejectsAZstdBodyOfTheWrongSize) {
  // Encode a 36^3 brick, then decode as 36x36x32: the header extents catch it
  // first; with the extents patched the frame's content size does.
  Bytes p = f32Payload();
  const BrickShape other{VoxelType::kF32, 36, 36, 32};
  Bytes out(other.byteSize());
  EXPECT_EQ(f32_->decode(other, p, out), Errc::kSizeMismatch);
  setAt<std::uint16_t>(p, 12, 32);
  EXPECT_EQ(f32_->decode(other, p, out), Errc::kSizeMismatch);
}

// ---------------------------------------------------------------------------
// State rules.

TEST(VqState, RejectsEveryMalformedState) {
  const auto trained = trainedVq(VoxelType::kU8, volumeBricks(VoxelType::kU8, 64, headLike));
  const Bytes good = trained->state();
  const auto registry = CodecRegistry::withBuiltins();
  auto expectBad = [&](const std::function<void(Bytes&)>& edit, const char* what) {
    Bytes s = good;
    edit(s);
    try {
      registry.createFromState(kVqId, s);
      ADD_FAILURE() << "accepted: " << what;
    } catch (const CodecError& e) {
      EXPECT_EQ(e.code(), Errc::kBadCodecState) << what << ": " << e.what();
    }
  };
  expectBad([](Bytes& s) { s.clear(); }, "empty");
  expectBad([](Bytes& s) { s.resize(15); }, "short header");
  expectBad([](Bytes& s) { s.pop_back(); }, "truncated");
  expectBad([](Bytes& s) { s.push_back(std::byte{0}); }, "extended");
  expectBad([](Bytes& s) { s[0] = std::byte{'X'}; }, "magic");
  expectBad([](Bytes& s) { s[4] = std::byte{2}; }, "version");
  expectBad([](Bytes& s) { s[6] = std::byte{1}; }, "reserved");
  expectBad([](Bytes& s) { setAt<std::uint32_t>(s, 8, 512); }, "codebook size");
  expectBad([](Bytes& s) { setAt<std::uint32_t>(s, 12, 1024); }, "size vs length");
  expectBad([](Bytes& s) { setAt<float>(s, 16 + 4 * 9, NAN); }, "NaN entry");
  expectBad([](Bytes& s) { setAt<float>(s, s.size() - 4, INFINITY); }, "Inf entry");
  expectBad([](Bytes& s) { setAt<float>(s, 16 + 4 * 3, 1.f); }, "nonzero 8-vector entry 0");
  expectBad([](Bytes& s) { setAt<float>(s, 16 + 4 * 256 * 8, -0.f); }, "-0 in 64-vector entry 0");
  try {
    registry.createFromState(2, good);
    ADD_FAILURE() << "zstd accepted a state";
  } catch (const CodecError& e) {
    EXPECT_EQ(e.code(), Errc::kBadCodecState) << e.what();
  }
}

TEST(VqState, RejectsTrainingSamplesOfAnotherBlockEdge) {
  const auto codec = CodecRegistry::withBuiltins().create("vq");
  const Bytes sample(8 * 8 * 8);
  try {
    codec->trained({.type = VoxelType::kU8, .blockEdge = 8, .voxels = sample});
    ADD_FAILURE() << "accepted 8^3 blocks";
  } catch (const CodecError& e) {
    EXPECT_EQ(e.code(), Errc::kBadParameter) << e.what();
  }
  try {
    CodecRegistry::withBuiltins().create("zstd")->trained(
        {.type = VoxelType::kU8, .blockEdge = 4, .voxels = Bytes(64)});
    ADD_FAILURE() << "zstd trained";
  } catch (const CodecError& e) {
    EXPECT_EQ(e.code(), Errc::kBadParameter) << e.what();
  }
}

}  // namespace
}  // namespace volstream::codec
