// Lossy codec bounds on real volumes: bricks (32^3 interior + 2-voxel apron,
// clamped at the borders, as the store cuts them) of the Debian mricron-data
// MRI templates ch2better (u8) and inia19-t1-brain (f32), coded with wavelet
// max_error / psnr / lossless and zfp tolerance, checked on every voxel. A
// separate binary because it needs brickstore's importers (codec_tests link
// volstream::codec only); tests skip when the data package is not installed.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/brickstore/importer.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/metrics.h>

namespace volstream::codec {
namespace {

namespace bs = brickstore;
using Bytes = std::vector<std::byte>;

constexpr const char* kCh2better = "/usr/share/mricron/templates/ch2better.nii.gz";
constexpr const char* kInia19 = "/usr/share/mricron/templates/inia19-t1-brain.nii.gz";
constexpr std::uint32_t kBrick = 32, kApron = 2, kEdge = kBrick + 2 * kApron;

struct Volume {
  bs::Dims dims;
  VoxelType type = VoxelType::kU8;
  Bytes voxels;
  double range = 0;
};

// Loaded once per path for the whole binary.
const Volume* volume(const std::string& path) {
  static std::map<std::string, std::unique_ptr<Volume>> cache;
  if (auto it = cache.find(path); it != cache.end()) return it->second.get();
  if (!std::filesystem::exists(path)) return nullptr;
  auto source = bs::ImporterRegistry::withBuiltins().open(path);
  auto v = std::make_unique<Volume>();
  v->dims = source->desc().dims;
  v->type = source->desc().type;
  v->voxels.resize(source->desc().totalBytes());
  source->readSlab(0, v->dims.z, v->voxels);
  const BrickStats stats = brickStats(
      {v->type, std::uint32_t(v->dims.x), std::uint32_t(v->dims.y), std::uint32_t(v->dims.z)},
      v->voxels);
  v->range = stats.max - stats.min;
  return cache.emplace(path, std::move(v)).first->second.get();
}

// Brick (i, j, k): voxel (x, y, z) is the volume's (iB + x - A, ...) clamped.
Bytes cutBrick(const Volume& v, std::uint64_t i, std::uint64_t j, std::uint64_t k) {
  const std::size_t w = bytesPerVoxel(v.type);
  Bytes out(std::size_t(kEdge) * kEdge * kEdge * w);
  auto clampAxis = [](std::int64_t c, std::uint64_t n) {
    return std::uint64_t(std::clamp<std::int64_t>(c, 0, std::int64_t(n) - 1));
  };
  std::size_t o = 0;
  for (std::uint32_t z = 0; z < kEdge; ++z)
    for (std::uint32_t y = 0; y < kEdge; ++y)
      for (std::uint32_t x = 0; x < kEdge; ++x, o += w) {
        const std::uint64_t gx = clampAxis(std::int64_t(i * kBrick + x) - kApron, v.dims.x);
        const std::uint64_t gy = clampAxis(std::int64_t(j * kBrick + y) - kApron, v.dims.y);
        const std::uint64_t gz = clampAxis(std::int64_t(k * kBrick + z) - kApron, v.dims.z);
        std::memcpy(out.data() + o, v.voxels.data() + ((gz * v.dims.y + gy) * v.dims.x + gx) * w,
                    w);
      }
  return out;
}

// Every `stride`-th brick of the volume in index order, always including the
// first and the last (which reach past the volume's far borders).
std::vector<Bytes> sampleBricks(const Volume& v, std::uint64_t stride) {
  const std::uint64_t bx = (v.dims.x + kBrick - 1) / kBrick, by = (v.dims.y + kBrick - 1) / kBrick,
                      bz = (v.dims.z + kBrick - 1) / kBrick, count = bx * by * bz;
  std::vector<Bytes> bricks;
  for (std::uint64_t n = 0; n < count; n += stride)
    bricks.push_back(cutBrick(v, n % bx, (n / bx) % by, n / (bx * by)));
  bricks.push_back(cutBrick(v, bx - 1, by - 1, bz - 1));
  return bricks;
}

// A parameter value and the bound it means: the test compares against the
// value the codec parses, not against a double that only prints the same.
std::string text(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}

#define VS_REQUIRE_VOLUME(var, path) \
  const Volume* var = volume(path);  \
  ASSERT_NE(var, nullptr) << path << " is missing: run scripts/setup (Debian mricron-data)"

// Checks `params` on every voxel of every sampled brick: max abs error within
// `bound`, non-finite voxels exact, and (when given) the brick PSNR reached.
void expectBound(const Volume& v, const std::vector<Bytes>& bricks, const std::string& id,
                 const CodecParams& params, double bound, double minPsnr = 0) {
  const auto codec = CodecRegistry::withBuiltins().create(id, params);
  const BrickShape shape{v.type, kEdge, kEdge, kEdge};
  Bytes decoded(shape.byteSize());
  for (std::size_t b = 0; b < bricks.size(); ++b) {
    const Bytes payload = codec->encode(shape, bricks[b]);
    ASSERT_EQ(codec->decode(shape, payload, decoded), std::error_code()) << "brick " << b;
    const BrickError err = measureError(shape, bricks[b], decoded);
    ASSERT_LE(err.maxAbsError, bound) << id << " brick " << b << ": " << err.toString();
    ASSERT_EQ(err.nanMismatches + err.infMismatches, 0u) << "brick " << b;
    if (minPsnr > 0) {
      ASSERT_GE(err.psnr, minPsnr) << id << " brick " << b << ": " << err.toString();
    }
  }
}

TEST(CodecRealData, WaveletMaxErrorHoldsOnEveryVoxelOfCh2betterBricks) {
  VS_REQUIRE_VOLUME(v, kCh2better);
  const std::vector<Bytes> bricks = sampleBricks(*v, 7);
  for (double e : {1.0, 2.0, 5.0, 12.0})
    expectBound(*v, bricks, "wavelet", {{"max_error", text(e)}}, e);
}

TEST(CodecRealData, WaveletMaxErrorHoldsOnEveryVoxelOfInia19Bricks) {
  VS_REQUIRE_VOLUME(v, kInia19);
  const std::vector<Bytes> bricks = sampleBricks(*v, 7);
  for (double f : {0.0005, 0.005, 0.05}) {
    const std::string e = text(f * v->range);
    expectBound(*v, bricks, "wavelet", {{"max_error", e}}, std::stod(e));
  }
}

TEST(CodecRealData, WaveletPsnrReachesTheTargetOnEveryBrick) {
  for (const char* path : {kCh2better, kInia19}) {
    VS_REQUIRE_VOLUME(v, path);
    const std::vector<Bytes> bricks = sampleBricks(*v, 31);
    for (double p : {35.0, 50.0})
      expectBound(*v, bricks, "wavelet", {{"psnr", text(p)}}, v->range, p);
  }
}

TEST(CodecRealData, WaveletLosslessIsExactOnEveryBrick) {
  for (const char* path : {kCh2better, kInia19}) {
    VS_REQUIRE_VOLUME(v, path);
    expectBound(*v, sampleBricks(*v, 29), "wavelet", {{"mode", "lossless"}}, 0.0);
  }
}

TEST(CodecRealData, ZfpToleranceHoldsOnEveryVoxelOfEveryBrick) {
  VS_REQUIRE_VOLUME(ch2, kCh2better);
  for (double t : {4.0, 16.0, 64.0})
    expectBound(*ch2, sampleBricks(*ch2, 17), "zfp", {{"tolerance", text(t)}}, t);
  VS_REQUIRE_VOLUME(inia, kInia19);
  for (double f : {0.001, 0.01, 0.1}) {
    const std::string t = text(f * inia->range);
    expectBound(*inia, sampleBricks(*inia, 7), "zfp", {{"tolerance", t}}, std::stod(t));
  }
}

}  // namespace
}  // namespace volstream::codec
