// The builder against a brute-force model: every stored voxel of every brick of
// every level, every index statistic and error, recomputed independently here
// from the documented formulas (brickstore/FORMAT.md "Geometry", "Levels").
#include <volstream/brickstore/builder.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <map>

#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/store_access.h>
#include <volstream/codec/check.h>
#include <volstream/codec/metrics.h>

#include "brickstore_testing.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

// A volume in memory.
template <typename T>
struct Volume {
  Dims dims;
  std::vector<T> v;
  T at(std::uint64_t x, std::uint64_t y, std::uint64_t z) const {
    return v[(z * dims.y + y) * dims.x + x];
  }
};

template <typename T>
bool finite(T v) {
  if constexpr (std::is_floating_point_v<T>) return std::isfinite(v);
  return true;
}

// The documented level filter, written out independently of the builder.
template <typename T>
Volume<T> halve(const Volume<T>& a) {
  Volume<T> o;
  o.dims = {(a.dims.x + 1) / 2, (a.dims.y + 1) / 2, (a.dims.z + 1) / 2};
  o.v.resize(o.dims.voxelCount());
  for (std::uint64_t z = 0; z < o.dims.z; ++z)
    for (std::uint64_t y = 0; y < o.dims.y; ++y)
      for (std::uint64_t x = 0; x < o.dims.x; ++x) {
        double sum = 0;
        int n = 0;
        T first{};
        bool haveFirst = false;
        for (int dz = 0; dz < 2; ++dz)
          for (int dy = 0; dy < 2; ++dy)
            for (int dx = 0; dx < 2; ++dx) {
              const T s =
                  a.at(std::min(2 * x + dx, a.dims.x - 1), std::min(2 * y + dy, a.dims.y - 1),
                       std::min(2 * z + dz, a.dims.z - 1));
              if (!haveFirst) first = s, haveFirst = true;
              if (finite(s)) sum += double(s), ++n;
            }
        T r = first;
        if (n > 0) {
          const double m = sum / n;
          if constexpr (std::is_floating_point_v<T>)
            r = T(m);
          else
            r = T(std::clamp(std::round(m), double(std::numeric_limits<T>::lowest()),
                             double(std::numeric_limits<T>::max())));
        }
        o.v[(z * o.dims.y + y) * o.dims.x + x] = r;
      }
  return o;
}

template <typename T>
Volume<T> makeVolume(Dims dims, std::uint64_t seed, bool withNonFinite = false) {
  Volume<T> vol{dims, std::vector<T>(dims.voxelCount())};
  std::uint64_t s = seed;
  for (std::size_t i = 0; i < vol.v.size(); ++i) {
    s = s * 6364136223846793005ull + 1442695040888963407ull;
    const std::uint64_t x = i % dims.x, y = (i / dims.x) % dims.y, z = i / (dims.x * dims.y);
    // Smooth ramp plus noise; a zero region so some bricks are empty.
    const double smooth = double(x + 2 * y + 3 * z) / double(dims.x + 2 * dims.y + 3 * dims.z);
    const double noise = double(s >> 40) / double(1ull << 24);
    double v = x < dims.x / 3 ? 0.0 : 0.7 * smooth + 0.3 * noise;
    if constexpr (std::is_floating_point_v<T>) {
      vol.v[i] = T(v * 1000.0 - 200.0);
      if (x < dims.x / 3) vol.v[i] = T(-200.0);
      if (withNonFinite && i % 97 == 5) vol.v[i] = std::numeric_limits<T>::quiet_NaN();
      if (withNonFinite && i % 211 == 7) vol.v[i] = std::numeric_limits<T>::infinity();
    } else {
      const double lo = std::is_signed_v<T> ? -1000.0 : 0.0;
      const double hi = std::is_same_v<T, std::uint8_t> ? 255.0 : 30000.0;
      vol.v[i] = T(std::round(lo + v * (hi - lo)));
    }
  }
  return vol;
}

constexpr VoxelType typeFor(std::uint8_t) {
  return VoxelType::kU8;
}
constexpr VoxelType typeFor(std::uint16_t) {
  return VoxelType::kU16;
}
constexpr VoxelType typeFor(std::int16_t) {
  return VoxelType::kI16;
}
constexpr VoxelType typeFor(float) {
  return VoxelType::kF32;
}

// Checks every brick of `store` against the brute-force pyramid of `level0`.
template <typename T>
void expectStoreMatchesModel(const Store& store, const Volume<T>& level0, double background) {
  const OctreeLayout& layout = store.layout();
  const auto codecs = codec::CodecRegistry::withBuiltins();
  std::vector<Volume<T>> pyramid{level0};
  for (int L = 1; L < layout.levelCount(); ++L) pyramid.push_back(halve(pyramid.back()));
  const std::uint32_t B = layout.brickSize(), A = layout.apron(), n = layout.storedEdge();
  std::vector<std::byte> bytes(store.brickShape().byteSize());
  std::uint64_t emptySeen = 0;
  for (std::uint64_t idx = 0; idx < layout.totalBricks(); ++idx) {
    const BrickKey key = layout.keyAt(idx);
    const Volume<T>& lv = pyramid[key.level];
    ASSERT_EQ(lv.dims, layout.levelDims(int(key.level)));
    ASSERT_FALSE(store.readBrick(key, codecs, bytes)) << key.toString();
    const T* b = reinterpret_cast<const T*>(bytes.data());
    const BrickInfo& info = *store.find(key);
    double lo = INFINITY, hi = -INFINITY, sum = 0;
    std::uint64_t count = 0;
    bool allBackground = true;
    const T bg = T(background);
    for (std::uint32_t w = 0; w < n; ++w)
      for (std::uint32_t v = 0; v < n; ++v)
        for (std::uint32_t u = 0; u < n; ++u) {
          auto clampAxis = [](std::int64_t c, std::uint64_t size) {
            return std::uint64_t(std::clamp<std::int64_t>(c, 0, std::int64_t(size) - 1));
          };
          const std::int64_t gx = std::int64_t(key.i) * B - A + u,
                             gy = std::int64_t(key.j) * B - A + v,
                             gz = std::int64_t(key.k) * B - A + w;
          const T want =
              lv.at(clampAxis(gx, lv.dims.x), clampAxis(gy, lv.dims.y), clampAxis(gz, lv.dims.z));
          const T got = b[(std::size_t(w) * n + v) * n + u];
          ASSERT_EQ(std::memcmp(&want, &got, sizeof(T)), 0)
              << key.toString() << " stored voxel " << u << "," << v << "," << w << ": "
              << double(got) << " != " << double(want);
          allBackground &= std::memcmp(&got, &bg, sizeof(T)) == 0;
          if (!finite(got)) continue;
          lo = std::min(lo, double(got));
          hi = std::max(hi, double(got));
          const bool interior = u >= A && v >= A && w >= A && u < A + B && v < A + B && w < A + B &&
                                std::uint64_t(gx) < lv.dims.x && std::uint64_t(gy) < lv.dims.y &&
                                std::uint64_t(gz) < lv.dims.z;
          if (interior) sum += double(got), ++count;
        }
    EXPECT_EQ(info.empty(), allBackground) << key.toString();
    if (info.empty()) {
      ++emptySeen;
      continue;
    }
    EXPECT_EQ(info.min, float(lo)) << key.toString();
    EXPECT_EQ(info.max, float(hi)) << key.toString();
    EXPECT_NEAR(info.mean, count ? sum / double(count) : 0.0,
                1e-4 * std::max(1.0, std::abs(sum / double(count))))
        << key.toString();
    // Error against level 0 over the footprint, nearest (x >> L) reconstruction.
    const VoxelBox fp = layout.footprint(key);
    double maxAbs = 0, sumSq = 0;
    std::uint64_t m = 0;
    for (std::uint64_t z = fp.lo[2]; z < fp.hi[2]; ++z)
      for (std::uint64_t y = fp.lo[1]; y < fp.hi[1]; ++y)
        for (std::uint64_t x = fp.lo[0]; x < fp.hi[0]; ++x) {
          const T a = level0.at(x, y, z), c = lv.at(x >> key.level, y >> key.level, z >> key.level);
          if (!finite(a) || !finite(c)) continue;
          const double e = std::abs(double(a) - double(c));
          maxAbs = std::max(maxAbs, e);
          sumSq += e * e;
          ++m;
        }
    EXPECT_FLOAT_EQ(info.maxError, float(maxAbs)) << key.toString();
    EXPECT_NEAR(info.rmsError, m ? std::sqrt(sumSq / double(m)) : 0.0, 1e-3 + 1e-5 * maxAbs)
        << key.toString();
    if (key.level == 0) {
      EXPECT_EQ(info.maxError, 0.f);
    }
  }
  std::uint64_t emptyIndexed = 0;
  for (int L = 0; L < layout.levelCount(); ++L)
    emptyIndexed += layout.brickCount(L) - store.level(L).storedBricks;
  EXPECT_EQ(emptySeen, emptyIndexed);
}

template <typename T>
void roundTrip(Dims dims, const std::string& codecName, std::uint32_t brick, std::uint32_t apron,
               bool withNonFinite = false, ApronCoding coding = ApronCoding::kStored) {
  testing::TestDir dir;
  const std::string path = dir.file("v.vbs");
  const Volume<T> vol = makeVolume<T>(dims, dims.voxelCount() * 31 + brick, withNonFinite);
  testing::MemorySource<T> src(vol.dims, typeFor(T{}), vol.v);
  BuildOptions o;
  o.brickSize = brick;
  o.apron = apron;
  o.codec = codecName;
  o.threads = 2;
  o.apronCoding = coding;
  const auto summary = buildStore(src, path, o, codec::CodecRegistry::withBuiltins());
  auto store = Store::open(path);
  EXPECT_EQ(store->header().dims, dims);
  EXPECT_EQ(store->header().apronCoding, apron ? coding : ApronCoding::kStored);
  EXPECT_EQ(summary.bricksStored + summary.bricksEmpty, store->layout().totalBricks());

  // Level 0 extracted whole equals the input voxel for voxel.
  std::vector<std::byte> extracted;
  readRegion(*store, codec::CodecRegistry::withBuiltins(), 0, {{0, 0, 0}, {dims.x, dims.y, dims.z}},
             [&](std::uint64_t, std::uint64_t, std::span<const std::byte> b) {
               extracted.insert(extracted.end(), b.begin(), b.end());
             });
  ASSERT_EQ(extracted.size(), vol.v.size() * sizeof(T));
  EXPECT_EQ(std::memcmp(extracted.data(), vol.v.data(), extracted.size()), 0);
  expectStoreMatchesModel(*store, vol, store->header().background);
}

TEST(Builder, RoundTripsU8WithOddDimsExactly) {
  roundTrip<std::uint8_t>({37, 23, 19}, "zstd", 8, 2);
}
TEST(Builder, RoundTripsU16WithOddDimsExactly) {
  roundTrip<std::uint16_t>({29, 31, 17}, "raw", 8, 1);
}
TEST(Builder, RoundTripsI16WithOddDimsExactly) {
  roundTrip<std::int16_t>({21, 18, 40}, "zstd", 8, 2);
}
TEST(Builder, RoundTripsF32WithNanAndInfExactly) {
  roundTrip<float>({33, 17, 20}, "zstd", 8, 2, true);
}
TEST(Builder, RoundTripsOneByOneByN) {
  roundTrip<std::uint16_t>({1, 1, 70}, "zstd", 8, 2);
}
TEST(Builder, RoundTripsASingleVoxel) {
  roundTrip<float>({1, 1, 1}, "raw", 4, 2);
}
TEST(Builder, RoundTripsWithoutApron) {
  roundTrip<std::uint8_t>({40, 9, 9}, "zstd", 4, 0);
}
TEST(Builder, RoundTripsBrick32WithApron4) {
  roundTrip<std::uint8_t>({70, 40, 35}, "zstd", 32, 4);
}
// Payloads that code only the interior: every stored voxel of every brick,
// the rebuilt apron and the clamped voxels beyond the volume included, is the
// model's (FORMAT.md "Apron coding").
TEST(Builder, RoundTripsWithRebuiltApronsExactly) {
  roundTrip<std::uint8_t>({37, 23, 19}, "zstd", 8, 2, false, ApronCoding::kRebuilt);
  roundTrip<std::uint16_t>({1, 1, 70}, "zstd", 8, 2, false, ApronCoding::kRebuilt);
  roundTrip<float>({33, 17, 20}, "zstd", 8, 2, true, ApronCoding::kRebuilt);
  roundTrip<std::int16_t>({21, 30, 9}, "raw", 4, 2, false, ApronCoding::kRebuilt);
  roundTrip<std::uint8_t>({70, 40, 35}, "zstd", 32, 4, false, ApronCoding::kRebuilt);
  roundTrip<std::uint8_t>({40, 9, 9}, "zstd", 4, 0, false, ApronCoding::kRebuilt);
}

// A lossy codec with rebuilt aprons: every voxel a stored brick shares with a
// neighbour is the neighbour's decoded voxel (no seams), the bound holds on
// aprons too, and the payloads are smaller than with the apron coded.
TEST(Builder, RebuiltApronsAreTheNeighboursDecodedVoxels) {
  const auto codecs = codec::CodecRegistry::withBuiltins();
  testing::TestDir dir;
  const PhantomSpec spec{PhantomKind::kSheppLogan, {45, 38, 33}, VoxelType::kU16};
  auto build = [&](ApronCoding coding, const std::string& name) {
    auto src = makePhantomSource(spec);
    BuildOptions o;
    o.brickSize = 8;
    o.codec = "wavelet";
    o.codecParams = {{"max_error", "40"}};
    o.threads = 2;
    o.apronCoding = coding;
    const auto summary = buildStore(*src, dir.file(name), o, codecs);
    return summary.payloadBytes;
  };
  const std::uint64_t rebuiltBytes = build(ApronCoding::kRebuilt, "r.vbs");
  const std::uint64_t storedBytes = build(ApronCoding::kStored, "s.vbs");
  EXPECT_LT(double(rebuiltBytes), 0.8 * double(storedBytes));
  const auto store = Store::open(dir.file("r.vbs"));
  ASSERT_EQ(store->header().apronCoding, ApronCoding::kRebuilt);
  auto src = makePhantomSource(spec);
  std::vector<std::uint16_t> original(spec.dims.voxelCount());
  src->readSlab(0, spec.dims.z, std::as_writable_bytes(std::span(original)));
  const OctreeLayout& layout = store->layout();
  const std::uint32_t B = layout.brickSize(), A = layout.apron(), n = layout.storedEdge();
  const Dims& d = layout.levelDims(0);
  // Level 0's decoded voxels, taken from each brick's interior.
  std::vector<std::uint16_t> decoded(d.voxelCount());
  std::vector<std::byte> bytes(store->brickShape().byteSize());
  std::map<BrickKey, std::vector<std::uint16_t>> bricks;
  for (std::uint64_t idx = 0; idx < layout.brickCount(0); ++idx) {
    const BrickKey key = layout.keyAt(idx);
    ASSERT_FALSE(store->readBrick(key, codecs, bytes)) << key.toString();
    const auto* v = reinterpret_cast<const std::uint16_t*>(bytes.data());
    bricks[key].assign(v, v + store->brickShape().voxelCount());
    const VoxelBox box = layout.interiorBox(key);
    for (std::uint64_t z = box.lo[2]; z < box.hi[2]; ++z)
      for (std::uint64_t y = box.lo[1]; y < box.hi[1]; ++y)
        for (std::uint64_t x = box.lo[0]; x < box.hi[0]; ++x)
          decoded[(z * d.y + y) * d.x + x] =
              v[((z - box.lo[2] + A) * n + (y - box.lo[1] + A)) * n + (x - box.lo[0] + A)];
  }
  std::uint64_t lossy = 0;
  for (const auto& [key, v] : bricks)
    for (std::uint32_t w = 0; w < n; ++w)
      for (std::uint32_t t = 0; t < n; ++t)
        for (std::uint32_t u = 0; u < n; ++u) {
          auto at = [&](std::uint32_t b, std::uint32_t c, std::uint64_t size) {
            return std::uint64_t(
                std::clamp<std::int64_t>(std::int64_t(b) * B - A + c, 0, std::int64_t(size) - 1));
          };
          const std::uint64_t x = at(key.i, u, d.x), y = at(key.j, t, d.y), z = at(key.k, w, d.z);
          const std::uint16_t got = v[(std::size_t(w) * n + t) * n + u];
          // An empty brick is the background throughout (its source voxels
          // all were), whatever its neighbours decode to.
          if (store->find(key)->empty())
            ASSERT_EQ(got, store->header().background) << key.toString();
          else
            ASSERT_EQ(got, decoded[(z * d.y + y) * d.x + x])
                << key.toString() << " stored voxel " << u << "," << t << "," << w;
          const int err = std::abs(int(got) - int(original[(z * d.y + y) * d.x + x]));
          ASSERT_LE(err, 40) << key.toString();
          lossy += err > 0;
        }
  EXPECT_GT(lossy, 0u) << "the codec was lossless here: the test shows nothing";
  EXPECT_FALSE(verifyStore(*store, codecs).firstFailure);
}

TEST(Builder, ReadsTheSourceOncePerPassInAscendingSlabs) {
  testing::TestDir dir;
  const auto vol = makeVolume<std::uint8_t>({16, 16, 30}, 3);
  testing::MemorySource<std::uint8_t> src(vol.dims, VoxelType::kU8, vol.v);
  BuildOptions o;
  o.brickSize = 8;
  o.memoryLimitBytes = 64ull << 20;
  buildStore(src, dir.file("a.vbs"), o, codec::CodecRegistry::withBuiltins());
  // Scan and build: integer voxels with a lossless codec have their errors
  // measured by the build pass (one slab holds all 30 slices).
  EXPECT_EQ(src.reads, 2);
  src.reads = 0;
  o.codec = "wavelet";
  o.codecParams = {{"max_error", "2"}};
  buildStore(src, dir.file("b.vbs"), o, codec::CodecRegistry::withBuiltins());
  EXPECT_EQ(src.reads, 3);  // scan, build, errors: a lossy codec's decoded bricks
}

// The errors the build pass folds in (integers, lossless codec) against the
// separate error pass (the wavelet codec at max_error 0.5, lossless on integers
// but not declared so) and against sums written out here: equal bit for bit.
template <typename T>
void expectFoldedErrorsEqualTheErrorPass(Dims dims, std::uint32_t brick) {
  testing::TestDir dir;
  const Volume<T> vol = makeVolume<T>(dims, 7);
  auto build = [&](const std::string& codecName, const codec::CodecParams& params,
                   const std::string& name) {
    testing::MemorySource<T> src(vol.dims, typeFor(T{}), vol.v);
    BuildOptions o;
    o.brickSize = brick;
    o.codec = codecName;
    o.codecParams = params;
    o.threads = 2;
    buildStore(src, dir.file(name), o, codec::CodecRegistry::withBuiltins());
    return Store::open(dir.file(name));
  };
  const auto folded = build("zstd", {}, "folded.vbs");
  const auto pass = build("wavelet", {{"max_error", "0.5"}}, "pass.vbs");
  const OctreeLayout& layout = folded->layout();
  ASSERT_GT(layout.levelCount(), 2);
  ASSERT_EQ(pass->level(0).maxError, 0.f);  // so its levels are zstd's too
  std::vector<Volume<T>> pyramid{vol};
  for (int L = 1; L < layout.levelCount(); ++L) pyramid.push_back(halve(pyramid.back()));
  for (std::uint64_t idx = layout.firstIndexOfLevel(1); idx < layout.totalBricks(); ++idx) {
    const BrickKey key = layout.keyAt(idx);
    const BrickInfo& a = folded->info(idx);
    const BrickInfo& b = pass->info(idx);
    EXPECT_EQ(a.maxError, b.maxError) << key.toString();
    EXPECT_EQ(a.rmsError, b.rmsError) << key.toString();
    // Integer squares: the double sum is exact at this size.
    const VoxelBox fp = layout.footprint(key);
    const Volume<T>& lv = pyramid[key.level];
    double maxAbs = 0, sumSq = 0;
    std::uint64_t m = 0;
    for (std::uint64_t z = fp.lo[2]; z < fp.hi[2]; ++z)
      for (std::uint64_t y = fp.lo[1]; y < fp.hi[1]; ++y)
        for (std::uint64_t x = fp.lo[0]; x < fp.hi[0]; ++x) {
          const double e = std::abs(double(vol.at(x, y, z)) -
                                    double(lv.at(x >> key.level, y >> key.level, z >> key.level)));
          maxAbs = std::max(maxAbs, e);
          sumSq += e * e;
          ++m;
        }
    EXPECT_EQ(a.maxError, float(maxAbs)) << key.toString();
    EXPECT_EQ(a.rmsError, float(std::sqrt(sumSq / double(m)))) << key.toString();
  }
  for (int L = 1; L < layout.levelCount(); ++L) {
    EXPECT_EQ(folded->level(L).maxError, pass->level(L).maxError) << "level " << L;
    EXPECT_EQ(folded->level(L).rmsError, pass->level(L).rmsError) << "level " << L;
  }
}

TEST(Builder, FoldedErrorsEqualTheErrorPassForU16) {
  expectFoldedErrorsEqualTheErrorPass<std::uint16_t>({37, 29, 45}, 4);
}
TEST(Builder, FoldedErrorsEqualTheErrorPassForI16) {
  expectFoldedErrorsEqualTheErrorPass<std::int16_t>({33, 40, 17}, 4);
}
TEST(Builder, FoldedErrorsEqualTheErrorPassForU8) {
  expectFoldedErrorsEqualTheErrorPass<std::uint8_t>({50, 21, 31}, 8);
}

TEST(Builder, IsDeterministicAcrossThreadCountsForEachTypeAndCodec) {
  testing::TestDir dir;
  struct Case {
    PhantomKind kind;
    VoxelType type;
    const char* codec;
    const char* param;
    const char* value;
  };
  for (const Case& c :
       {Case{PhantomKind::kSheppLogan, VoxelType::kU8, "zstd", "level", "1"},
        Case{PhantomKind::kSheppLogan, VoxelType::kI16, "zstd", "level", "1"},
        Case{PhantomKind::kMarschnerLobb, VoxelType::kF32, "zstd", "level", "1"},
        Case{PhantomKind::kSheppLogan, VoxelType::kU16, "wavelet", "max_error", "3"},
        Case{PhantomKind::kMarschnerLobb, VoxelType::kF32, "wavelet", "max_error", "0.01"}}) {
    auto build = [&](int threads) {
      auto src = makePhantomSource({c.kind, {41, 36, 50}, c.type});
      BuildOptions o;
      o.brickSize = 8;
      o.threads = threads;
      o.codec = c.codec;
      o.codecParams = {{c.param, c.value}};
      const std::string path = dir.file("t" + std::to_string(threads) + ".vbs");
      buildStore(*src, path, o, codec::CodecRegistry::withBuiltins());
      return testing::readBytes(path);
    };
    const auto one = build(1);
    EXPECT_EQ(one, build(2)) << c.codec << " " << codec::toString(c.type);
    EXPECT_EQ(one, build(4)) << c.codec << " " << codec::toString(c.type);
  }
}

TEST(Builder, IsDeterministicAcrossThreadCounts) {
  testing::TestDir dir;
  auto build = [&](int threads, const std::string& name) {
    auto src = makePhantomSource({PhantomKind::kSheppLogan, {45, 40, 33}, VoxelType::kU16});
    BuildOptions o;
    o.brickSize = 8;
    o.threads = threads;
    buildStore(*src, dir.file(name), o, codec::CodecRegistry::withBuiltins());
    return testing::readBytes(dir.file(name));
  };
  EXPECT_EQ(build(1, "a.vbs"), build(3, "b.vbs"));
}

// --psnr P is the volume's: level 0 as a whole (every voxel, empty bricks
// included, the volume's finite value range as the peak) lands in [P, P + 0.5]
// dB, whether the quantiser step is searched on every brick or on a sample of
// 1024 of them (the Shepp-Logan case has about 1500 non-empty 8^3 bricks). The
// PSNR is recomputed here from the decoded store against the source, and the
// store's level-0 RMS error is that exact figure.
TEST(Builder, WaveletPsnrTargetIsTheVolumesWithinHalfADecibel) {
  struct Case {
    PhantomSpec spec;
    std::uint32_t brick;
    double psnr;
  };
  const Case cases[] = {
      {{PhantomKind::kSheppLogan, {96, 80, 72}, VoxelType::kU16}, 16, 40},
      {{PhantomKind::kSheppLogan, {128, 128, 128}, VoxelType::kU8}, 8, 45},
      {{PhantomKind::kCloud, {64, 64, 64}, VoxelType::kF32}, 16, 50},
  };
  const auto codecs = codec::CodecRegistry::withBuiltins();
  for (const Case& c : cases) {
    SCOPED_TRACE(c.spec.dims.toString() + " " + std::string(codec::toString(c.spec.type)));
    testing::TestDir dir;
    auto src = makePhantomSource(c.spec);
    BuildOptions o;
    o.brickSize = c.brick;
    o.codec = "wavelet";
    o.codecParams = {{"psnr", std::to_string(c.psnr)}};
    o.threads = 2;
    buildStore(*src, dir.file("w.vbs"), o, codecs);
    const auto store = Store::open(dir.file("w.vbs"));
    const Dims& d = c.spec.dims;
    std::vector<std::byte> original(d.voxelCount() * codec::bytesPerVoxel(c.spec.type)), decoded;
    src->readSlab(0, d.z, original);
    readRegion(*store, codecs, 0, {{0, 0, 0}, {d.x, d.y, d.z}},
               [&](std::uint64_t, std::uint64_t, std::span<const std::byte> b) {
                 decoded.insert(decoded.end(), b.begin(), b.end());
               });
    ASSERT_EQ(decoded.size(), original.size());
    const codec::BrickShape whole{c.spec.type, std::uint32_t(d.x), std::uint32_t(d.y),
                                  std::uint32_t(d.z)};
    const codec::BrickError e = codec::measureError(whole, original, decoded);
    ASSERT_EQ(e.finiteVoxels, d.voxelCount());
    EXPECT_GE(e.psnr, c.psnr) << e.toString();
    EXPECT_LE(e.psnr, c.psnr + 0.5) << e.toString();
    EXPECT_NEAR(store->level(0).rmsError, e.rmsError, 1e-4 * e.rmsError);
    EXPECT_DOUBLE_EQ(store->header().valueMax - store->header().valueMin, e.range);
    std::printf("[psnr] %s %s brick %u: target %.0f dB, level 0 %.2f dB over %llu stored bricks\n",
                d.toString().c_str(), std::string(codec::toString(c.spec.type)).c_str(), c.brick,
                c.psnr, e.psnr, (unsigned long long)store->level(0).storedBricks);
  }
}

// --codec auto --max-error E: each brick keeps the smallest payload of
// wavelet (max_error E), zfp (tolerance E) and zstd, so the store's payload is
// no larger than any of the three alone, both kinds of brick are chosen on a
// volume that is half smooth texture (the transforms win) and half flat
// blocks (zstd wins), and every voxel is within E.
TEST(Builder, AutoCodecKeepsEachBricksSmallestPayloadWithinTheBound) {
  const Dims d{64, 32, 32};
  std::vector<std::uint16_t> v(d.voxelCount());
  std::uint32_t noise = 12345;
  for (std::uint64_t z = 0; z < d.z; ++z)
    for (std::uint64_t y = 0; y < d.y; ++y)
      for (std::uint64_t x = 0; x < d.x; ++x) {
        noise = noise * 1664525u + 1013904223u;
        const double smooth = 20000 + 8000 * std::sin(0.3 * double(x)) * std::cos(0.2 * double(y)) +
                              3000 * std::sin(0.25 * double(z)) + double(noise >> 29);
        v[(z * d.y + y) * d.x + x] =
            x < 32 ? std::uint16_t(smooth) : std::uint16_t(((x / 8 + y / 8 + z / 8) % 3) * 10000);
      }
  const auto codecs = codec::CodecRegistry::withBuiltins();
  testing::TestDir dir;
  auto build = [&](const std::string& name, codec::CodecParams params) {
    testing::MemorySource<std::uint16_t> src(d, VoxelType::kU16, v);
    BuildOptions o;
    o.brickSize = 16;
    o.codec = name;
    o.codecParams = std::move(params);
    o.threads = 2;
    return buildStore(src, dir.file(name + ".vbs"), o, codecs).payloadBytes;
  };
  const std::uint64_t autoBytes = build("auto", {{"max_error", "4"}});
  EXPECT_LE(autoBytes, build("wavelet", {{"max_error", "4"}}));
  EXPECT_LE(autoBytes, build("zfp", {{"tolerance", "4"}}));
  EXPECT_LE(autoBytes, build("zstd", {}));

  const auto store = Store::open(dir.file("auto.vbs"));
  std::map<std::uint8_t, int> mix;
  for (std::uint64_t i = 0; i < store->layout().totalBricks(); ++i) ++mix[store->info(i).codecId];
  EXPECT_GE(mix.size(), 2u) << "one codec won every brick";
  EXPECT_TRUE(mix.contains(codecs.find("zstd")->numericId));
  std::vector<std::byte> decoded;
  readRegion(*store, codecs, 0, {{0, 0, 0}, {d.x, d.y, d.z}},
             [&](std::uint64_t, std::uint64_t, std::span<const std::byte> b) {
               decoded.insert(decoded.end(), b.begin(), b.end());
             });
  ASSERT_EQ(decoded.size(), v.size() * 2);
  const codec::BrickShape whole{VoxelType::kU16, 64, 32, 32};
  const codec::BrickError e = codec::measureError(whole, std::as_bytes(std::span(v)), decoded);
  EXPECT_LE(e.maxAbsError, 4.0) << e.toString();
  EXPECT_GT(e.maxAbsError, 0.0) << "lossy codecs were never chosen";

  BuildOptions bad;
  bad.codec = "auto";
  testing::MemorySource<std::uint16_t> src(d, VoxelType::kU16, v);
  try {
    buildStore(src, dir.file("bad.vbs"), bad, codecs);
    ADD_FAILURE() << "auto without max_error was accepted";
  } catch (const Error& err) {
    EXPECT_NE(std::string(err.what()).find("max_error"), std::string::npos) << err.what();
  }
}

TEST(Builder, CloudPhantomIsMostlyEmptyBricks) {
  testing::TestDir dir;
  auto src = makePhantomSource({PhantomKind::kCloud, {128, 128, 128}, VoxelType::kU8});
  BuildOptions o;
  o.brickSize = 16;
  const auto s = buildStore(*src, dir.file("c.vbs"), o, codec::CodecRegistry::withBuiltins());
  EXPECT_GT(double(s.bricksEmpty) / double(s.bricksTotal), 0.5);
  EXPECT_GT(s.bricksStored, 0u);
  EXPECT_EQ(s.background, 0.0);
}

TEST(Builder, GivenBackgroundSkipsTheScanAndDefinesEmptiness) {
  testing::TestDir dir;
  Volume<std::uint8_t> vol{{16, 16, 16}, std::vector<std::uint8_t>(16 * 16 * 16, 7)};
  vol.v[0] = 9;
  testing::MemorySource<std::uint8_t> src(vol.dims, VoxelType::kU8, vol.v);
  BuildOptions o;
  o.brickSize = 8;
  o.background = 7;
  o.measureErrors = false;
  buildStore(src, dir.file("b.vbs"), o, codec::CodecRegistry::withBuiltins());
  EXPECT_EQ(src.reads, 1);  // build pass only
  auto store = Store::open(dir.file("b.vbs"));
  EXPECT_EQ(store->header().background, 7.0);
  EXPECT_FALSE(store->find({0, 0, 0, 0})->empty());
  EXPECT_TRUE(store->find({0, 1, 1, 1})->empty());
  EXPECT_TRUE(std::isnan(store->find({1, 0, 0, 0})->maxError));  // not measured
}

TEST(Builder, RejectsAMemoryLimitTooSmallForTheSlices) {
  testing::TestDir dir;
  auto src = makePhantomSource({PhantomKind::kCloud, {2048, 2048, 8}, VoxelType::kU8});
  BuildOptions o;
  o.memoryLimitBytes = 16ull << 20;
  try {
    buildStore(*src, dir.file("m.vbs"), o, codec::CodecRegistry::withBuiltins());
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kInvalidArgument);
    EXPECT_NE(std::string(e.what()).find("--memory-limit 16 MB is too small"), std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(std::filesystem::exists(dir.file("m.vbs")));
}

TEST(Builder, RejectsUnknownCodecsAndBadGeometry) {
  testing::TestDir dir;
  auto src = makePhantomSource({PhantomKind::kCloud, {8, 8, 8}, VoxelType::kU8});
  BuildOptions o;
  o.codec = "lzma";
  EXPECT_THROW(buildStore(*src, dir.file("x.vbs"), o, codec::CodecRegistry::withBuiltins()),
               codec::CodecError);
  o.codec = "zstd";
  o.brickSize = 24;
  EXPECT_THROW(buildStore(*src, dir.file("x.vbs"), o, codec::CodecRegistry::withBuiltins()), Error);
  EXPECT_FALSE(std::filesystem::exists(dir.file("x.vbs")));
}

TEST(Builder, CancellationLeavesNoFile) {
  testing::TestDir dir;
  auto src = makePhantomSource({PhantomKind::kSheppLogan, {64, 64, 64}, VoxelType::kU8});
  std::atomic<bool> cancel{true};
  BuildOptions o;
  o.background = 0;
  try {
    buildStore(*src, dir.file("c.vbs"), o, codec::CodecRegistry::withBuiltins(), {}, &cancel);
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kCancelled);
  }
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir.path()), {}), 0);
}

}  // namespace
}  // namespace volstream::brickstore
