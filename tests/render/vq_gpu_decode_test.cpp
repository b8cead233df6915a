// Deferred filtering of VQ bricks (course notes ch. 52; issue 10 item 4): a
// brick decoded on the GPU from the compressed pool equals the CPU decoder's
// output bit for bit (u8, u16, i16; edge bricks whose extent is no multiple
// of 4, aprons, with and without a CPU cache), the codec's unpacked arrays
// agree with its decoder, and a working set whose decoded form exceeds the
// GPU budget but whose compressed form fits renders after warm-up without
// reading the store again, with the decoded-only path's images.
#include <atomic>
#include <cmath>
#include <cstring>
#include <memory>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <volstream/brickstore/byte_source.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/vq.h>
#include <volstream/render/frame_renderer.h>
#include <volstream/render/gpu_brick_cache.h>
#include <volstream/render/renderer.h>

#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::buildPhantomStore;
using testing::codecs;
using testing::expectNoGlErrors;
using testing::glContext;
using testing::kSlotPlacementTolerance;
using volstream::testing::TestDir;

// A store's bytes, counting every read (the test's measure of "re-reading
// the disk").
class CountingSource final : public brickstore::ByteSource {
 public:
  explicit CountingSource(std::shared_ptr<const brickstore::ByteSource> inner)
      : inner_(std::move(inner)) {}
  const std::string& name() const override { return inner_->name(); }
  std::uint64_t size() const override { return inner_->size(); }
  std::string identity() const override { return inner_->identity(); }
  brickstore::IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    reads_.fetch_add(1);
    return inner_->readSome(offset, out);
  }
  std::uint64_t reads() const { return reads_.load(); }

 private:
  std::shared_ptr<const brickstore::ByteSource> inner_;
  mutable std::atomic<std::uint64_t> reads_{0};
};

std::shared_ptr<const brickstore::Store> buildVqStore(const TestDir& dir, const std::string& spec,
                                                      std::uint32_t brickSize,
                                                      std::uint32_t apron) {
  return buildPhantomStore(dir, "vq", spec, brickSize, apron, "vq");
}

RenderSettings settingsOf(int size, RenderMode mode, double tolerance) {
  RenderSettings s;
  s.width = s.height = size;
  s.mode = mode;
  s.lodTolerancePx = tolerance;
  s.errorBudget = -1;
  return s;
}

TransferFunction grayscale() {
  return *TransferFunctionPresets::builtin().find("grayscale");
}

// Every brick of `store` resident in the cache, read back from its atlas slot,
// against Store::readBrick (the CPU decoder). Returns how many were compared.
int expectResidentSlotsEqualCpuDecode(const GpuBrickCache& cache, StoreId id,
                                      const brickstore::Store& store) {
  const auto& layout = store.layout();
  std::vector<std::byte> cpu(store.brickShape().byteSize());
  int compared = 0;
  for (std::uint64_t n = 0; n < layout.totalBricks(); ++n) {
    const brickstore::BrickKey key = layout.keyAt(n);
    const auto gpu = cache.readBackSlot(id, key);
    if (!gpu) continue;
    if (store.readBrick(key, codecs(), cpu) || gpu->size() != cpu.size()) {
      ADD_FAILURE() << key.toString() << ": unreadable, or a read-back of " << gpu->size()
                    << " bytes";
      continue;
    }
    if (std::memcmp(gpu->data(), cpu.data(), cpu.size()) != 0) {
      std::size_t first = 0;
      while ((*gpu)[first] == cpu[first]) ++first;
      ADD_FAILURE() << key.toString() << ": GPU slot differs from the CPU decode from byte "
                    << first << " (" << int((*gpu)[first]) << " vs " << int(cpu[first]) << ")";
    }
    ++compared;
  }
  return compared;
}

struct DecodeCase {
  const char* spec;
  std::uint32_t brickSize, apron;
  std::uint64_t cpuCacheBytes;
};

// Renders every level of the store (LOD tolerance from coarse to 0) with the
// GPU decoder on, then compares every resident slot with the CPU decoder.
void expectGpuDecodeExact(const DecodeCase& c) {
  SCOPED_TRACE(
      fmt::format("{} B={} A={} cpu cache {}", c.spec, c.brickSize, c.apron, c.cpuCacheBytes));
  TestDir dir;
  auto store = buildVqStore(dir, c.spec, c.brickSize, c.apron);
  RendererOptions options;
  options.gpuBudgetBytes = 64u << 20;
  options.cpuCacheBytes = c.cpuCacheBytes;
  Renderer renderer(glContext(), store, codecs(), options);
  ASSERT_TRUE(renderer.cache().gpuVqDecode(0));
  const Camera camera = orbitCamera(worldBox(store->header()), 1, 8);
  for (double tolerance : {8.0, 2.0, 0.0})
    testing::renderConverged(renderer, camera, grayscale(),
                             settingsOf(48, RenderMode::kDvr, tolerance));
  const GpuCacheCounters counters = renderer.cache().counters();
  EXPECT_GT(counters.gpuDecodes, 0u);
  // Batched: a frame's decodes share dispatches (the slots still equal the
  // CPU decoder's, below).
  EXPECT_GT(counters.gpuDecodeDispatches, 0u);
  EXPECT_LT(2 * counters.gpuDecodeDispatches, counters.gpuDecodes);
  EXPECT_EQ(counters.vqCpuFallbacks, 0u);
  EXPECT_EQ(counters.poolUploads, counters.poolResident);
  const int compared = expectResidentSlotsEqualCpuDecode(renderer.cache(), 0, *store);
  EXPECT_EQ(std::uint64_t(compared), counters.residentSlots);
  EXPECT_GT(compared, 8);
  expectNoGlErrors();
}

TEST(VqGpuDecode, DecodedSlotsEqualTheCpuDecoderU8) {
  // Stored edge 18 (two voxels of a partial block), volume 37x29x23: bricks
  // at the faces hold clamped apron copies.
  expectGpuDecodeExact({"phantom:shepp-logan:37x29x23:u8", 16, 1, 0});
}

TEST(VqGpuDecode, DecodedSlotsEqualTheCpuDecoderU16WithACpuCache) {
  // Stored edge 10 (8 + 2 apron), a CPU cache between store and GPU.
  expectGpuDecodeExact({"phantom:marschner-lobb:27x21x30:u16", 8, 1, 8u << 20});
}

TEST(VqGpuDecode, DecodedSlotsEqualTheCpuDecoderI16WithWideApron) {
  expectGpuDecodeExact({"phantom:shepp-logan:30x33x19:i16", 16, 2, 0});
}

TEST(VqGpuDecode, UnpackedArraysReconstructToTheDecodersOutput) {
  // The formula vq.h states, evaluated on the CPU from vqUnpack's arrays,
  // against Codec::decode: the contract the shader implements.
  TestDir dir;
  auto store = buildVqStore(dir, "phantom:shepp-logan:37x29x23:u8", 16, 1);
  const std::uint8_t vqId = codecs().find("vq")->numericId;
  const codec::Codec* vq = store->decoder(vqId, codecs());
  ASSERT_NE(vq, nullptr);
  const auto books = codec::vqCodebooks(*vq);
  ASSERT_TRUE(books);
  EXPECT_FALSE(codec::vqCodebooks(*codecs().find("zstd")->decoder));
  const codec::BrickShape shape = store->brickShape();
  std::vector<std::byte> payload, cpu(shape.byteSize());
  int checked = 0;
  for (std::uint64_t n = 0; n < store->layout().totalBricks(); ++n) {
    const auto key = store->layout().keyAt(n);
    const auto* info = store->find(key);
    if (!info || info->codecId != vqId) continue;
    ASSERT_FALSE(store->readPayload(key, payload));
    ASSERT_FALSE(vq->decode(shape, payload, cpu));
    codec::VqBrickArrays a;
    ASSERT_FALSE(codec::vqUnpack(*vq, shape, payload, a));
    const codec::VqBodyLayout expected = codec::vqBodyLayout(shape, *books);
    EXPECT_EQ(a.layout.bodySize, expected.bodySize);
    EXPECT_EQ(a.body.size(), a.layout.bodySize);
    auto field = [&](std::size_t offset, std::size_t width) {
      return width == 1 ? std::uint32_t(a.body[offset])
                        : std::uint32_t(a.body[offset]) | std::uint32_t(a.body[offset + 1]) << 8;
    };
    for (std::uint32_t z = 0; z < shape.nz; ++z)
      for (std::uint32_t y = 0; y < shape.ny; ++y)
        for (std::uint32_t x = 0; x < shape.nx; ++x) {
          const std::size_t b = (std::size_t(z / 4) * a.layout.nby + y / 4) * a.layout.nbx + x / 4;
          const std::uint32_t v = ((z % 4) * 4 + y % 4) * 4 + x % 4;
          const std::uint32_t octant = ((z % 4) / 2) * 4 + ((y % 4) / 2) * 2 + (x % 4) / 2;
          const float mean =
              a.base + float(field(b * a.layout.meanWidth, a.layout.meanWidth)) * a.step;
          const std::uint32_t i8 =
              field(a.layout.index8Offset + b * a.layout.index8Width, a.layout.index8Width);
          const std::uint32_t i64 =
              field(a.layout.index64Offset + b * a.layout.index64Width, a.layout.index64Width);
          const float value = std::fmax(a.lo, std::fmin(a.hi, (mean + books->cb8[i8 * 8 + octant]) +
                                                                  books->cb64[i64 * 64 + v]));
          const auto expectedByte = std::uint8_t(std::round(value));
          ASSERT_EQ(std::uint8_t(cpu[(std::size_t(z) * shape.ny + y) * shape.nx + x]), expectedByte)
              << key.toString() << " voxel " << x << "," << y << "," << z;
        }
    // A truncated payload is rejected as decode rejects it.
    codec::VqBrickArrays t;
    EXPECT_EQ(codec::vqUnpack(*vq, shape, std::span(payload).first(payload.size() - 1), t),
              vq->decode(shape, std::span(payload).first(payload.size() - 1), cpu));
    ++checked;
  }
  EXPECT_GT(checked, 4);
  codec::VqBrickArrays none;
  EXPECT_EQ(codec::vqUnpack(*codecs().find("zstd")->decoder, shape, payload, none),
            std::error_code(codec::Errc::kMissingCodecState));
}

// Four axial slices, each cutting its own layer of level-0 bricks: each
// frame's bricks fit the atlas, all four layers do not (decoded), but their
// compressed forms fit the pool. After one round the pooled renderer draws
// every slice again without one read of the store, with the same images as
// the decoded-only renderer, which keeps re-reading.
TEST(VqGpuDecode, WorkingSetOverTheBudgetRendersFromThePoolWithoutReads) {
  TestDir dir;
  const std::string path = [&] {
    buildVqStore(dir, "phantom:shepp-logan:64x64x64:u8", 16, 1);
    return dir.file("vq.vbs");
  }();
  auto counting = std::make_shared<CountingSource>(brickstore::openFileSource(path));
  auto pooledStore = brickstore::Store::open(counting, codecs());
  auto plainStore = brickstore::Store::open(path);
  const std::uint64_t slotBytes = pooledStore->brickShape().byteSize();  // 18^3 u8
  // 16 bricks per slice plus ancestors and the free slot: 24 decoded slots.
  RendererOptions pooled;
  pooled.gpuBudgetBytes = 48 * slotBytes;
  pooled.vqPoolFraction = 0.5;
  RendererOptions plain = pooled;
  plain.gpuVqDecode = false;
  Renderer a(glContext(), pooledStore, codecs(), pooled);
  Renderer b(glContext(), plainStore, codecs(), plain);
  ASSERT_TRUE(a.cache().gpuVqDecode(0));
  ASSERT_FALSE(b.cache().gpuVqDecode(0));
  EXPECT_LE(a.cache().atlasBytes() + a.cache().counters().poolBytes, pooled.gpuBudgetBytes);

  const TransferFunction tf = grayscale();
  const RenderSettings s = settingsOf(48, RenderMode::kSlice, 0);
  auto slice = [](double z) {
    Camera c;
    c.projection = Projection::kOrthographic;
    c.eye = {32, 32, 200};
    c.target = {32, 32, z};
    c.orthoHeight = 70;
    return c;
  };
  const double zs[] = {8.3, 24.3, 40.3, 56.3};
  std::uint64_t readsAfterWarmUp = 0, plainReadsAfter = 0, wanted = 0;
  for (int round = 0; round < 3; ++round) {
    if (round == 1) {
      readsAfterWarmUp = counting->reads();
      plainReadsAfter = b.cache().counters().bricksRead;
    }
    for (double z : zs) {
      const Frame fa = testing::renderConverged(a, slice(z), tf, s);
      const Frame fb = testing::renderConverged(b, slice(z), tf, s);
      ASSERT_EQ(fa.stats.completeness, 1.0) << fa.stats.toString();
      ASSERT_EQ(fb.stats.completeness, 1.0) << fb.stats.toString();
      EXPECT_LE(fa.stats.bricksWanted, 16u);
      EXPECT_EQ(fa.stats.bricksWanted, fb.stats.bricksWanted);
      if (round == 0) wanted += fa.stats.bricksWanted;
      if (round > 0) {
        EXPECT_EQ(fa.stats.bricksRead, 0u) << "z " << z << ": " << fa.stats.toString();
        EXPECT_EQ(fa.stats.poolUploads, 0u);
      }
      const ImageDiff diff = compareImages(fa.image, fb.image);
      // (The slots are the CPU decoder's, checked below; they lie elsewhere.)
      EXPECT_LT(diff.maxError, kSlotPlacementTolerance) << "z " << z << ": " << diff.toString();
    }
  }
  EXPECT_EQ(counting->reads(), readsAfterWarmUp);  // not one read after warm-up
  // The slices' decoded bricks exceed the decoded-only atlas, which re-reads.
  ASSERT_GT(wanted * slotBytes, pooled.gpuBudgetBytes);
  EXPECT_GT(b.cache().counters().bricksRead, plainReadsAfter + wanted / 2);
  const GpuCacheCounters c = a.cache().counters();
  EXPECT_GT(c.poolHits, wanted);
  EXPECT_GE(c.gpuResidentBricks, wanted);
  EXPECT_LT(b.cache().counters().residentSlots, wanted);
  // Every resident slot, empty bricks (constant vq arrays) among them, is the
  // CPU decoder's.
  EXPECT_GT(expectResidentSlotsEqualCpuDecode(a.cache(), 0, *pooledStore), 16);
  std::printf(
      "  pooled: %s\n  GPU-resident bricks %llu (pool %llu of %llu slots, %llu bytes), "
      "decoded-only resident %llu\n",
      c.toString().c_str(), (unsigned long long)c.gpuResidentBricks,
      (unsigned long long)c.poolResident, (unsigned long long)c.poolSlots,
      (unsigned long long)c.poolBytes, (unsigned long long)b.cache().counters().residentSlots);
  expectNoGlErrors();
}

TEST(VqGpuDecode, OffOrUnsupportedTypesDecodeOnTheCpu) {
  TestDir dir;
  auto f32 = buildVqStore(dir, "phantom:marschner-lobb:20x20x20:f32", 8, 1);
  Renderer r(glContext(), f32, codecs());
  EXPECT_FALSE(r.cache().gpuVqDecode(0));  // f32: the CPU decoder
  const Frame f = testing::renderConverged(r, orbitCamera(worldBox(f32->header()), 0, 8),
                                           grayscale(), settingsOf(32, RenderMode::kDvr, 0));
  EXPECT_EQ(f.stats.gpuDecodes, 0u);
  EXPECT_EQ(f.stats.completeness, 1.0);
  EXPECT_EQ(r.cache().counters().poolBytes, 0u);
  auto zstd = buildPhantomStore(dir, "z", "phantom:shepp-logan:20x20x20:u8", 8);
  Renderer z(glContext(), zstd, codecs());
  EXPECT_FALSE(z.cache().gpuVqDecode(0));  // no vq bricks
  expectNoGlErrors();
}

}  // namespace
}  // namespace volstream::render
