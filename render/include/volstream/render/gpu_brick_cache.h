// The GPU brick cache shared by every view of a render server (DESIGN.md
// "Serving model"): 3D texture atlases of brick slots with their page tables,
// the uploads into them (through a persistently mapped PBO ring), the ray
// caster's shader variants, and per store the octree selector, the CPU cache of
// decoded bricks with its loader threads, and the bricks known to be
// unreadable. Frame renderers (frame_renderer.h, one per view) draw through it;
// several views of one store share its resident bricks, and all stores share
// one byte budget.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/page_table.h>

namespace volstream::render {

struct GpuCacheOptions {
  /// Bytes of brick slots in all atlases together (stored bricks are (B+2A)^3
  /// voxels of the store's type). Divided equally between the atlases of
  /// different shapes (see GpuBrickCache::addStore); an atlas never exceeds its
  /// share, and each share must hold at least one slot.
  std::uint64_t gpuBudgetBytes = std::uint64_t{256} << 20;
  /// Bricks read and uploaded per frame (per FrameRenderer frame) stop after
  /// this many bytes (at least one brick per frame is always loaded, so every
  /// view converges); the rest waits for later frames and the nearest resident
  /// ancestor stands in meanwhile.
  std::uint64_t uploadBytesPerFrame = std::uint64_t{64} << 20;
  /// Uploads go through a persistently mapped pixel-unpack buffer ring (of
  /// min(uploadBytesPerFrame, 64 MiB)) instead of straight from client memory.
  /// nullopt: on, except on software rasterisers (llvmpipe, softpipe), where
  /// the ring is one more memory copy (render_bench "uploads": 970-1260 vs
  /// 2230-2640 MiB/s on llvmpipe).
  std::optional<bool> pboUploads;
  /// f32 stores: atlas texels as R16F (half the GPU memory per brick, 11-bit
  /// mantissa, finite up to 65504) instead of R32F.
  bool halfFloatAtlas = false;
  /// Shading reads gradients pre-computed once per uploaded brick (u8: packed
  /// with the value in one RGBA8 texel; other types: a second RGBA8_SNORM
  /// atlas, 4 more GPU bytes per voxel counted in the budget) instead of six
  /// extra samples per shaded sample.
  bool precomputedGradients = false;
  /// A CPU cache of decoded bricks (brickstore::BrickCache) between each store
  /// and the GPU; this is the total for all stores, split equally between the
  /// registered stores (re-split on every addStore: each store's cache gets
  /// cpuCacheBytes / stores, at least one brick). 0: none (bricks are read and
  /// decoded on the render thread when a frame wants them). With a cache, the
  /// bricks a frame wants but does not upload are requested from its loader
  /// threads by priority, so that later frames find them decoded.
  std::uint64_t cpuCacheBytes = 0;
  /// Loader threads of each store's CPU cache.
  int loaderThreads = 2;
  /// Deferred filtering of VQ bricks (course notes ch. 52): the atlas of a
  /// store with vq bricks gives vqPoolFraction of its budget share to a
  /// compressed pool on the GPU (the store's codebooks and, per brick, its
  /// entropy-decoded index and mean arrays); a brick whose compressed form is
  /// in the pool is decoded into its atlas slot by a compute shader, without
  /// reading the store or uploading its voxels. A brick enters the pool when
  /// it is first read (its compressed arrays are uploaded, then decoded on the
  /// GPU). nullopt: on for u8, u16 and i16 stores with vq bricks. Off (or
  /// f32, pre-computed gradients, bricks with NaN/Inf runs, a store whose
  /// payloads code only the interior, brickstore::ApronCoding::kRebuilt): vq
  /// bricks are decoded on the CPU and uploaded decoded.
  std::optional<bool> gpuVqDecode;
  /// Share of a pooled atlas's budget that its compressed pool gets (the rest
  /// holds decoded slots); 0 < fraction < 1.
  double vqPoolFraction = 0.25;
  /// Atlas textures start with one layer of slots of their budget's grid and
  /// double in depth (GPU-side copy) when a brick finds no free slot, up to
  /// the budget, instead of allocating the whole budget at start. A software
  /// rasteriser zero-fills a texture when it is created: a 256 MiB atlas cost
  /// 0.9 s of start-up on llvmpipe. Slot numbers, residency and the budget
  /// the LOD selection sees are the same either way. false: the whole grid
  /// at once.
  bool growAtlas = true;
};

/// Identifies a store registered with a GpuBrickCache (dense, from 0).
using StoreId = std::uint32_t;

struct GpuCacheCounters {
  std::uint64_t hits = 0, misses = 0, uploads = 0, evictions = 0;  ///< all atlases, ever
  std::uint64_t residentSlots = 0, slotCount = 0;                  ///< all atlases, now
  std::uint64_t atlasBytes = 0;  ///< all atlases, their whole budget grids
  /// Slots and bytes the atlas textures hold now (GpuCacheOptions::growAtlas:
  /// at most slotCount / atlasBytes).
  std::uint64_t allocatedSlots = 0, allocatedAtlasBytes = 0;
  std::uint32_t atlases = 0;  ///< atlases of distinct shapes
  /// Deferred filtering (GpuCacheOptions::gpuVqDecode), all atlases: pool
  /// bytes (slots and codebooks, within the budget), its slots, the bricks in
  /// it, distinct bricks resident on the GPU in either form, and since the
  /// cache was made: bricks decoded on the GPU (from the pool), of those the
  /// ones that found their compressed form already in the pool (no read, no
  /// upload), compressed bricks uploaded into the pool and their bytes, and
  /// vq bricks the GPU could not decode (decoded on the CPU and uploaded).
  std::uint64_t poolBytes = 0, poolSlots = 0, poolResident = 0, gpuResidentBricks = 0;
  std::uint64_t gpuDecodes = 0, poolHits = 0, poolUploads = 0, poolUploadBytes = 0;
  std::uint64_t vqCpuFallbacks = 0;
  /// Compute dispatches that did the GPU decodes (one per batch of a frame).
  std::uint64_t gpuDecodeDispatches = 0;
  /// Bricks load() read from the store or took from a CPU cache, ever.
  std::uint64_t bricksRead = 0;
  /// The CPU caches' counters, summed over the stores (zero without CPU caches).
  brickstore::BrickCacheCounters cpu;
  /// "atlases 1, resident 12/64 slots (1.2 MiB), hits 40 misses 3 uploads 15 evictions 0; cpu ...".
  std::string toString() const;
};

/// Owns the GPU-side brick cache of one GL context. GL thread only (the thread
/// that created `context` and renders), except where a method says otherwise.
/// Store ids stay valid for the cache's lifetime; the stores and `codecs` must
/// outlive it. Every FrameRenderer must be destroyed before its cache.
///
/// Atlases: bricks of stores with the same voxel type, stored brick edge
/// (B + 2A) and brick size B (the sub-block grid of empty-space skipping
/// depends on B) share one atlas and one page table; page keys carry the
/// StoreId. Pins: each FrameRenderer frame starts a page-table frame of its
/// atlas; a brick is pinned from its use until the next frame starts. Frames are
/// serial on the render thread and GL executes commands in order, so a brick
/// evicted and overwritten by a later frame is never seen by an earlier draw
/// still running on the GPU (the read-back in flight reads the framebuffer, not
/// the atlas).
class GpuBrickCache {
 public:
  /// Makes `context` current and creates the shared pipeline pieces. Atlases are
  /// created by addStore.
  GpuBrickCache(GlContext& context, const codec::CodecRegistry& codecs,
                const GpuCacheOptions& options = {});
  ~GpuBrickCache();
  GpuBrickCache(const GpuBrickCache&) = delete;
  GpuBrickCache& operator=(const GpuBrickCache&) = delete;

  /// Registers a store (the same pointer again returns its existing id). A store
  /// whose shape (type, stored edge, brick size) has no atlas yet re-partitions
  /// the budget: every shape gets gpuBudgetBytes / shapes, and the existing
  /// atlases are re-created at their new size (their resident bricks are
  /// dropped and load again on demand; adding stores is rare). The CPU cache
  /// budget is re-split between all stores. Throws Error(kInvalidArgument) when
  /// a share cannot hold one brick of its shape (nothing is changed then).
  StoreId addStore(std::shared_ptr<const brickstore::Store> store);
  std::uint32_t storeCount() const;
  /// VS_CHECKs that `id` is registered.
  const brickstore::Store& store(StoreId id) const;

  /// Called from a loader thread whenever a CPU-cache loader finished a brick
  /// (loaded or failed), so a render thread waiting for work can wake and
  /// refine. Set it before the first addStore or before any frame is drawn;
  /// setting it is thread-safe, the callback itself must be.
  void setBrickArrivedCallback(std::function<void()> callback);

  GpuCacheCounters counters() const;
  /// Bytes of all atlases' slot grids (<= GpuCacheOptions::gpuBudgetBytes;
  /// a growing atlas's texture reaches it when its bricks need it).
  std::uint64_t atlasBytes() const;
  /// Slots of the atlas `id`'s bricks live in (shared with stores of its
  /// shape): its whole grid, allocated or not yet.
  std::uint32_t slotCount(StoreId id) const;
  /// The page table of that atlas (keys carry the StoreId).
  const PageTable& pageTable(StoreId id) const;
  /// The CPU cache of decoded bricks of `id`; nullptr without one
  /// (cpuCacheBytes == 0). Thread-safe object.
  const brickstore::BrickCache* cpuCache(StoreId id) const;
  const GpuCacheOptions& options() const;
  /// Whether bricks of `id` are decoded on the GPU from a compressed pool.
  bool gpuVqDecode(StoreId id) const;
  /// The voxels of `key`'s atlas slot read back from the GPU
  /// (glGetTextureSubImage; brickShape().byteSize() bytes as the store's
  /// decoder writes them, so tests and diagnostics can compare the two);
  /// nullopt when the brick is not resident. Waits for the GPU.
  std::optional<std::vector<std::byte>> readBackSlot(StoreId id,
                                                     const brickstore::BrickKey& key) const;

  struct Impl;  // render/src/gpu_brick_cache_impl.h, used by FrameRenderer

 private:
  friend class FrameRenderer;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::render
