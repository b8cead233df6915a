// The inside of GpuBrickCache, shared with FrameRenderer (frame_renderer.cpp):
// atlases with their page tables and per-slot sub-block ranges, the stores
// with their selectors, CPU caches and unreadable bricks, the upload path and
// the shader variants. GL thread only, except `arrivedMutex` / `arrived`.
#pragma once

#include <volstream/render/gpu_brick_cache.h>

#include <GL/glcorearb.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <unordered_map>
#include <unordered_set>
#include <utility>
#include <vector>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/render/brick_occupancy.h>
#include <volstream/render/frame_renderer.h>
#include <volstream/render/lod_selection.h>
#include <volstream/render/page_table.h>
#include <volstream/render/render_settings.h>

#include "vq_gpu_decoder.h"

namespace volstream::render {

namespace detail {

struct TexelFormat {
  GLenum internal, format, type;
  double valueScale;        // texel value (normalised for integer formats) -> store value
  std::size_t gpuBytes;     // per texel in the atlas
  std::size_t uploadBytes;  // per texel sent by an upload
};

// Slots per atlas axis at most: the ray caster's node record packs a slot's
// grid coordinates in 10 bits each (raycast.glsl, `Node`). (A 3D texture has
// at most 16384 texels per axis, so only bricks under 14 texels reach it.)
constexpr std::uint32_t kMaxSlotsPerAxis = 1024;

// What decides whether two stores' bricks can share an atlas.
struct AtlasShape {
  codec::VoxelType type = codec::VoxelType::kU8;
  std::uint32_t edge = 0;       // stored brick edge E = B + 2A
  std::uint32_t brickSize = 0;  // B: the sub-block grid depends on it
  auto operator<=>(const AtlasShape&) const = default;
};

// One 3D texture of brick slots (plus the gradient atlas of pre-computed
// gradients for non-u8 types) and its page table.
struct Atlas {
  AtlasShape shape;
  TexelFormat texel{};
  bool packedGradients = false;     // u8 + pre-computed gradients: RGBA8 texels
  std::size_t brickBytes = 0;       // one decoded brick in memory (what an upload reads)
  std::size_t slotBytes = 0;        // one brick in the atlas(es)
  std::size_t uploadUnitBytes = 0;  // bytes one brick upload sends
  // The slots the texture holds now; the budget's grid (capacityGrid) has the
  // same width and height and at least its depth (GpuCacheOptions::growAtlas),
  // so that a slot's origin never changes as the texture grows.
  std::array<std::uint32_t, 3> slotGrid{}, capacityGrid{};
  PageTable pageTable{1};
  GLuint texture = 0, gradients = 0;
  // Per slot: the value range and data variation (subBlockVariation, for
  // adaptive sampling) of each sub-block (computed on upload), and the upload
  // that filled it (a cache-wide serial; 0: empty), so that each view
  // re-classifies a slot exactly when its content or the view's transfer
  // function changed.
  SubBlockGrid subBlocks;
  std::vector<std::pair<float, float>> slotRanges;  // slot * subBlocks.count() + s
  std::vector<float> slotVariation;                 // slot * subBlocks.count() + s
  std::vector<std::uint64_t> slotUpload;
  // Changes when the atlas is re-created (a budget re-partition): per-slot
  // state of the views is stale then.
  std::uint64_t epoch = 0;
  // Deferred filtering: the compressed pool of this atlas's vq stores (null
  // when none of them decodes on the GPU, or the share is too small), decided
  // by the atlas's first store. poolSlotBytes: header + that store's body;
  // poolCodebookBytes: the codebooks of the stores using the pool, which the
  // pool's budget (poolBudget) holds besides its slots.
  bool poolWanted = false;
  std::size_t poolSlotBytes = 0;
  std::uint64_t poolCodebookBytes = 0, poolBudget = 0;
  std::unique_ptr<CompressedPool> pool;

  std::uint32_t capacitySlots() const {
    return capacityGrid[0] * capacityGrid[1] * capacityGrid[2];
  }
  std::uint64_t bytes() const { return std::uint64_t(capacitySlots()) * slotBytes; }
  std::uint64_t allocatedBytes() const { return std::uint64_t(pageTable.slotCount()) * slotBytes; }
  std::array<std::uint32_t, 3> slotCoordinates(std::uint32_t slot) const {
    return {slot % slotGrid[0], slot / slotGrid[0] % slotGrid[1],
            slot / (slotGrid[0] * slotGrid[1])};
  }
  std::array<std::uint32_t, 3> slotOrigin(std::uint32_t slot) const {
    const auto at = slotCoordinates(slot);
    return {at[0] * shape.edge, at[1] * shape.edge, at[2] * shape.edge};
  }
  std::array<double, 3> texels() const {
    return {double(slotGrid[0] * shape.edge), double(slotGrid[1] * shape.edge),
            double(slotGrid[2] * shape.edge)};
  }
};

// Bricks whose last load failed. Each is retried after an exponential back-off
// (kFirstRetry, doubling per failure up to kMaxRetry), so one transient EIO
// does not degrade a brick for the life of the process. count() — what
// FrameRenderer asks — is 1 while a brick waits for its retry (its ancestor is
// drawn) and 0 once the retry is due (the next load() reads it again).
class FailedBricks {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr Clock::duration kFirstRetry = std::chrono::seconds(1);
  static constexpr Clock::duration kMaxRetry = std::chrono::seconds(60);

  std::size_t count(const brickstore::BrickKey& key) const {
    if (map_.empty()) return 0;
    auto it = map_.find(key);
    return it != map_.end() && Clock::now() < it->second.retryAt ? 1 : 0;
  }
  // Whether `key` failed before (its next load is a retry).
  bool failedBefore(const brickstore::BrickKey& key) const {
    return !map_.empty() && map_.count(key) != 0;
  }
  // A failed load of `key`: the next retry waits twice as long as the last.
  void insert(const brickstore::BrickKey& key) {
    Failure& f = map_[key];
    f.wait = f.failures++ == 0 ? kFirstRetry : std::min(2 * f.wait, kMaxRetry);
    f.retryAt = Clock::now() + f.wait;
  }
  // A successful load of `key`.
  void erase(const brickstore::BrickKey& key) {
    if (!map_.empty()) map_.erase(key);
  }

 private:
  struct Failure {
    std::uint32_t failures = 0;
    Clock::duration wait{};
    Clock::time_point retryAt;
  };
  std::unordered_map<brickstore::BrickKey, Failure, brickstore::BrickKeyHash> map_;
};

struct StoreEntry {
  std::shared_ptr<const brickstore::Store> store;
  std::unique_ptr<LodSelector> selector;
  AtlasShape shape;
  std::size_t atlas = 0;  // index into GpuBrickCache::Impl::atlases
  FailedBricks failed;    // retried with back-off
  std::uint64_t totalLoadErrors = 0;
  std::uint64_t loadRetries = 0;                     // loads of bricks that had failed before
  std::unique_ptr<brickstore::BrickCache> cpuCache;  // decoded bricks between store and GPU
  // Deferred filtering: the store's vq decoder and numeric id, and its
  // codebooks on the GPU when its bricks go through the atlas's pool.
  const codec::Codec* vqCodec = nullptr;
  std::uint8_t vqCodecId = 0;
  std::unique_ptr<VqCodebookBuffer> vqBooks;
  codec::VqBodyLayout vqLayout;  // of every vq brick of the store
  bool usesPool() const { return vqBooks != nullptr; }
};

}  // namespace detail

struct GpuBrickCache::Impl {
  GlContext& context;
  const codec::CodecRegistry& codecs;
  GpuCacheOptions options;
  std::vector<std::unique_ptr<detail::StoreEntry>> stores;  // by StoreId
  std::vector<std::unique_ptr<detail::Atlas>> atlases;
  PageTableCounters retired;  // counters of atlases dropped by re-partitions
  std::uint64_t nextEpoch = 1, uploadSerial = 0;
  std::uint64_t nextQueue = 1;  // prefetch queue numbers handed to views
  // GPU bytes of every view's colour target and pack buffer (FrameRenderer),
  // counted against the GPU's memory with the atlases when a view grows.
  std::uint64_t viewTargetBytes = 0;

  std::map<int, GLuint> programs;  // shader variants, by variantKey
  GLuint vao = 0;
  // A software rasteriser (llvmpipe, softpipe): PBO uploads are one more copy,
  // and a read-back waits for the rasteriser (FrameRenderer defers it).
  bool softwareGl = false;
  // Persistently mapped pixel-unpack ring for uploads (GpuCacheOptions::pboUploads).
  bool pboWanted = false;
  GLuint pbo = 0;
  std::byte* pboMap = nullptr;
  std::size_t pboBytes = 0, pboOffset = 0;
  GLsync pboFence = nullptr;
  std::vector<std::byte> scratch;
  std::vector<std::int8_t> gradientScratch;  // RGBA8_SNORM directions of one brick
  std::vector<std::byte> packScratch;        // RGBA8 value + gradient texels of one brick
  std::vector<std::pair<float, float>> rangeScratch;
  std::vector<float> variationScratch;
  std::vector<std::byte> payloadScratch;  // one compressed brick (the pool's path)
  detail::VqGpuDecoder vqDecoder;
  // Deferred filtering counters (GpuCacheCounters).
  std::uint64_t gpuDecodes = 0, poolHits = 0, poolUploads = 0, poolUploadBytes = 0;
  std::uint64_t gpuDecodeDispatches = 0;
  std::uint64_t vqCpuFallbacks = 0, bricksRead = 0;

  std::mutex arrivedMutex;
  std::function<void()> arrived;  // setBrickArrivedCallback

  Impl(GlContext& ctx, const codec::CodecRegistry& c, const GpuCacheOptions& o);
  ~Impl();

  detail::StoreEntry& storeEntry(StoreId id) const;
  detail::Atlas& atlasOf(StoreId id) const { return *atlases[storeEntry(id).atlas]; }

  StoreId addStore(std::shared_ptr<const brickstore::Store> store);
  // Creates `atlas`'s textures and page table for `budget` bytes (the slot
  // geometry is already set). Throws nothing; the budget was checked.
  void allocateAtlas(detail::Atlas& atlas, std::uint64_t budget);
  // Doubles the depth of `atlas`'s textures (up to its capacity grid), the
  // bricks copied on the GPU; false when it is whole or the GL is out of
  // memory (its capacity is then what it holds).
  bool growAtlas(detail::Atlas& atlas);
  // A slot for `page` in `atlas` (PageTable::insert), the atlas grown first
  // when no slot is free.
  std::optional<PageTable::Insertion> insertSlot(detail::Atlas& atlas, const PageKey& page);
  void releaseAtlas(detail::Atlas& atlas);
  // (Re-)creates `atlas`'s compressed pool for atlas.poolBudget minus its
  // codebooks; none when that holds no slot.
  void allocatePool(detail::Atlas& atlas);
  void ensurePbo();
  void resplitCpuBudget();

  // What a ray caster variant is compiled for (raycast.glsl's defines).
  struct CasterFeatures {
    RenderMode mode = RenderMode::kDvr;
    bool shading = false;
    bool preintegration = false;  // DVR only
    bool adaptive = false;        // DVR only
    bool jitter = false;
  };

  // The ray caster variant for these features, atlas and entry point,
  // compiled on first use.
  GLuint variant(CasterFeatures features, const detail::Atlas& atlas, RayCaster caster);

  // Reads (or takes from the CPU cache), decodes and uploads `key` of `id` into
  // a fresh slot of its atlas. Returns the slot, or nullopt when no slot is free
  // of pins, the brick is unreadable (counted; retried after a back-off, then
  // read synchronously), or — with `wait` false and a CPU cache — it is not
  // decoded yet.
  std::optional<std::uint32_t> load(StoreId id, const brickstore::BrickKey& key, FrameStats& stats,
                                    bool wait);
  void uploadBrick(const detail::StoreEntry& entry, detail::Atlas& atlas, std::uint32_t slot,
                   std::span<const std::byte> voxels, FrameStats& stats);
  // Sub-block ranges and variation of a decoded brick into rangeScratch and
  // variationScratch (what a slot keeps beside its texels).
  void brickMetadata(const detail::StoreEntry& entry, const detail::Atlas& atlas,
                     std::span<const std::byte> voxels);
  // Deferred filtering: puts the compressed form of `page` (its checked vq
  // `payload`, or none for an empty brick, and its decoded `voxels`) into the
  // atlas's pool; the pool slot, or nullopt when the brick must be uploaded
  // decoded instead (counted).
  std::optional<std::uint32_t> enterPool(detail::StoreEntry& entry, detail::Atlas& atlas,
                                         const PageKey& page, bool empty,
                                         std::span<const std::byte> payload,
                                         std::span<const std::byte> voxels, FrameStats& stats);
  std::vector<std::byte> zeroBody;  // the body of an empty brick: every index and mean 0
  // Queues the GPU decode of pool slot `poolSlot` into atlas slot `slot`
  // (done by finishUploads, one dispatch per batch).
  void decodeFromPool(const detail::StoreEntry& entry, detail::Atlas& atlas, std::uint32_t poolSlot,
                      std::uint32_t slot, FrameStats& stats);
  void markFailed(detail::StoreEntry& entry, const brickstore::BrickKey& key, std::error_code ec,
                  FrameStats& stats);
  // Decodes the queued vq bricks (one dispatch per batch) and fences this
  // frame's uploads from the PBO ring (the next frame's first upload waits
  // for it before overwriting the ring).
  void finishUploads(FrameStats& stats);
  void waitForPbo();
  void notifyArrived();
};

}  // namespace volstream::render
