// One view's frames through a shared GpuBrickCache (DESIGN.md "Serving
// model"): the view's own transfer-function tables, sub-block classification,
// framebuffer, read-back buffer and node/lookup buffers, and the stages of a
// frame — select (multi-resolution selection with culling, lod_selection.h),
// page (pin the resident bricks, stand in ancestors for missing ones, load
// within the upload budget, request the rest from the loaders), classify
// (sub-block masks and node records under this view's transfer function), cast
// (the GLSL ray caster) and read back. A frame never has holes: a brick not
// resident yet is drawn from its nearest resident ancestor, and the frame
// reports how complete it is.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <volstream/render/adaptive_sampling.h>
#include <volstream/render/camera.h>
#include <volstream/render/gpu_brick_cache.h>
#include <volstream/render/image.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

/// Which GLSL entry point casts the rays (the same code, raycast.glsl).
enum class RayCaster {
  kFragment,  ///< one fragment per pixel of a viewport-filling triangle
  kCompute,   ///< one compute invocation per pixel, 8x8 work groups
};

struct RenderSettings {
  int width = 256, height = 256;
  RenderMode mode = RenderMode::kDvr;
  double lodTolerancePx = 1.0;  ///< see SelectionSettings
  double errorBudget = -1.0;    ///< see SelectionSettings (negative: ignore stored errors)
  /// Ray step as a fraction of the sampled brick's voxel size (level L: 2^L
  /// level-0 voxels of the smallest spacing); ch. 20 asks for at most 0.5.
  double stepFactor = 0.5;
  /// Early ray termination once accumulated opacity reaches this (>= 1: off).
  /// The default leaves at most 0.2% of a pixel's colour out: below one step
  /// of 8-bit output.
  double ertThreshold = 0.998;
  /// Empty-space culling and skipping: whole nodes and sub-blocks of bricks
  /// whose value range is invisible (DVR; iso: below the iso value; MIP and
  /// slice always sample everything).
  bool emptySpaceSkipping = true;
  /// DVR: Blinn-Phong shading with on-the-fly gradients. Iso always shades.
  bool shading = false;
  Lighting lighting{};
  /// Iso mode: the iso value in store units; NaN: resolveIsoValue's default.
  double isoValue = std::numeric_limits<double>::quiet_NaN();
  /// DVR: pre-integrated classification (preintegration.h, ch. 22): each
  /// segment between consecutive samples is classified by a 2D table over
  /// (s_front, s_back), one per level drawn (its step length), built on the
  /// CPU when the transfer function or step changes.
  bool preintegration = false;
  int preintegrationTableSize = 256;  ///< entries per table axis
  /// Jittered ray starts (ch. 20): the first sample of each ray is offset by a
  /// per-pixel hash of (pixel, jitterFrame) in [0, 1) steps, so under-sampling
  /// shows as fine noise, not rings; averaging frames with different
  /// jitterFrame converges to the integral (FrameAccumulator).
  bool jitter = false;
  std::uint32_t jitterFrame = 0;
  /// DVR: adaptive sampling (adaptive_sampling.h, ch. 20): each sub-block of a
  /// brick is crossed in strides of 2^k steps, k <= kMaxStepLog2 the largest
  /// with 2^k * (the most one classified sample can change from the next:
  /// the data's variation in the sub-block times the transfer function's
  /// slope over its value range) < adaptiveTolerance; each sample
  /// opacity-corrected to its stride. Off, or a tolerance of 0: the fixed step
  /// (the same image).
  bool adaptive = false;
  /// The most a classified sample (premultiplied colour or opacity for one
  /// step) may change between consecutive samples of a longer stride.
  double adaptiveTolerance = 0.01;
};

/// What one frame did; every field is for this frame alone unless it says so.
struct FrameStats {
  std::uint64_t frame = 0;  ///< of this view (FrameRenderer), from 1
  /// CPU wall time of the frame: render(), or submit() plus collect()'s read-back.
  double ms = 0;
  /// Stage wall times (CPU) of ms: selection; paging (pins, loads, uploads,
  /// requests); classification (transfer-function tables, sub-block masks,
  /// node records and their buffers); cast (issuing the draw); read-back
  /// (render(): the synchronous read; collect(): waiting, mapping and copying).
  double selectMs = 0, pageMs = 0, classifyMs = 0, castMs = 0, readbackMs = 0;
  std::vector<std::uint32_t> bricksDrawnPerLevel;  ///< by the level actually sampled
  std::uint32_t bricksDrawn = 0;
  std::uint32_t bricksWanted = 0;    ///< non-empty nodes the selection chose
  std::uint32_t bricksResident = 0;  ///< of those, resident when drawn
  std::uint32_t emptyNodes = 0;      ///< nodes skipped whole as empty
  double completeness = 1;           ///< bricksResident / bricksWanted (1 when none wanted)
  /// Wanted bricks not resident that are still coming: requested from the
  /// CPU cache's loaders (or, without one, left for a later frame's uploads)
  /// and not known to be unreadable.
  std::uint32_t pendingBricks = 0;
  /// Levels actually sampled (finest = smallest); -1 when nothing was drawn.
  int finestLevelDrawn = -1, coarsestLevelDrawn = -1;
  /// Largest BrickInfo::maxError (store units) of the bricks drawn; NaN when
  /// the store has no measured errors (or nothing was drawn).
  float maxStoredError = std::numeric_limits<float>::quiet_NaN();
  /// Bricks whose sub-block visibility masks were classified this frame (a
  /// slot is classified again only when it was uploaded anew or this view's
  /// transfer function changed).
  std::uint32_t slotsClassified = 0;
  /// Of the atlas this view draws from (shared with other views and stores).
  std::uint64_t bytesUploaded = 0, uploads = 0, hits = 0, misses = 0, evictions = 0;
  std::uint64_t residentSlots = 0, slotCount = 0;
  double cacheHitRate = 1;            ///< hits / (hits + misses) of the wanted bricks
  std::uint32_t loadErrors = 0;       ///< bricks that failed to read or decode this frame
  std::uint64_t totalLoadErrors = 0;  ///< of this store since it was added (not retried)
  std::uint32_t holes = 0;  ///< wanted nodes with no resident brick at any level (root unreadable)
  std::uint32_t requested = 0;  ///< bricks handed to the CPU cache's loaders (0 without one)
  double uploadMs = 0;          ///< of pageMs: time in texture uploads (PBO copies included)
  /// Deferred filtering (GpuCacheOptions::gpuVqDecode): bricks decoded on the
  /// GPU into their slots this frame, of those the ones decoded from the pool
  /// without a read, compressed bricks uploaded into the pool, vq bricks the
  /// GPU could not decode (uploaded decoded), bricks read from the store or a
  /// CPU cache, and the time of the decodes (of pageMs: CPU time issuing
  /// them, which on llvmpipe includes running them); the decodes are batched,
  /// gpuDecodeDispatches compute dispatches for them all (one per batch).
  std::uint32_t gpuDecodes = 0, poolHits = 0, poolUploads = 0, vqCpuFallbacks = 0;
  std::uint32_t gpuDecodeDispatches = 0;
  std::uint32_t bricksRead = 0;
  double gpuDecodeMs = 0;
  /// Of classifyMs: pre-integration tables built this frame, and their time.
  std::uint32_t preintegrationTablesBuilt = 0;
  double preintegrationMs = 0;
  /// Adaptive sampling: visible sub-blocks of the drawn bricks by stride
  /// exponent k (stride 2^k steps), and slots whose strides were computed this
  /// frame (as slotsClassified). All zero without adaptive sampling.
  std::array<std::uint32_t, kMaxStepLog2 + 1> subBlocksByStride{};
  std::uint32_t slotsStrided = 0;
  std::uint64_t rays = 0, samples = 0;  ///< rays that hit the volume, samples they took
  double samplesPerRay = 0;
  bool budgetLimited = false;  ///< the selection was capped by the GPU cache's capacity

  /// ", sub-block strides 1x 10, 2x 4, 4x 0, 8x 50 (strided 3)"; empty without
  /// adaptive sampling.
  std::string adaptiveSummary() const;

  /// The names of the stages of ms, in stages()' order, as `--stats` JSON and
  /// render_bench write them.
  static constexpr std::array<const char*, 5> kStageNames = {"select", "page", "classify", "cast",
                                                             "read_back"};
  /// The stage times of ms (selectMs ... readbackMs), in kStageNames' order.
  std::array<double, 5> stages() const {
    return {selectMs, pageMs, classifyMs, castMs, readbackMs};
  }

  /// One line: "frame 3: 12.3 ms (select 0.1, page 2.0, classify 0.3, cast 0.2,
  /// read-back 9.7), drawn L0 40 L1 2, uploaded 1.2 MiB, hit rate 0.95, ...".
  std::string toString() const;
};

/// A float frame (render()).
struct Frame {
  Image image;
  FrameStats stats;
};

/// An 8-bit frame (submit() / collect()): premultiplied RGBA8, row 0 at the
/// TOP, width * height * 4 bytes. Each channel is the GL's conversion of the
/// float framebuffer value to unsigned normalised 8 bits (clamped to [0, 1],
/// times 255, rounded to nearest: what Image::toRgba8 gives, within one level).
struct Frame8 {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgba;
  FrameStats stats;
};

struct FrameRendererOptions {
  RayCaster caster = RayCaster::kFragment;
  /// With a CPU cache (GpuCacheOptions::cpuCacheBytes > 0): true, a frame loads
  /// what it wants within uploadBytesPerFrame, waiting for reads; false, it
  /// uploads only bricks the loaders have already decoded and never waits for
  /// the disk (except for the root when nothing at all is resident): the
  /// nearest resident ancestor stands in and completeness reports the rest.
  /// Without a CPU cache frames always wait.
  bool waitForBricks = true;
};

/// One view of one store. GL thread only (the cache's); not thread-safe.
/// Destroy it before its cache.
class FrameRenderer {
 public:
  /// VS_CHECKs that `store` is registered with `cache`. Throws
  /// Error(kShaderCompile) when the caster's default variant does not compile.
  FrameRenderer(GpuBrickCache& cache, StoreId store, const FrameRendererOptions& options = {});
  ~FrameRenderer();
  FrameRenderer(const FrameRenderer&) = delete;
  FrameRenderer& operator=(const FrameRenderer&) = delete;

  /// Synchronous: draws one frame and reads the float image back (premultiplied
  /// RGBA, row 0 at the top). A frame in flight is discarded first. Throws
  /// Error(kBadCamera) for an invalid camera and Error(kInvalidArgument) for bad
  /// settings; a brick that fails to load is not an exception
  /// (FrameStats::loadErrors; its ancestor is drawn instead).
  Frame render(const Camera& camera, const TransferFunction& tf, const RenderSettings& settings);

  /// Asynchronous: runs select, page, classify and cast, and starts the
  /// read-back into this view's pixel-pack buffer (RGBA8) behind a fence;
  /// returns without waiting for the GPU. (On a software rasteriser, where a
  /// read waits for the rasteriser, the fence follows the draw and collect()
  /// issues the read once it has signalled.) At most one frame is in flight
  /// per FrameRenderer: submitting while one is in flight discards it (latest
  /// wins; its collect() never comes). Throws as render().
  void submit(const Camera& camera, const TransferFunction& tf, const RenderSettings& settings);
  /// A submitted frame has not been collected yet.
  bool inFlight() const;
  /// The submitted frame once the GPU has finished it: with wait = false,
  /// nullopt while its fence has not signalled; with wait = true, blocks until
  /// it has. nullopt when nothing is in flight. Stats include the read-back
  /// (readbackMs: waiting, mapping and copying, also counted in ms).
  std::optional<Frame8> collect(bool wait);

  /// True when the last frame left bricks pending (FrameStats::pendingBricks:
  /// wanted, not resident, not unreadable) and a frame now would draw more:
  /// with waitForBricks (or without a CPU cache) always then; otherwise once
  /// some of them has since been decoded by the loaders (or found unreadable,
  /// so that its ancestor is drawn instead). False after a complete frame, and
  /// for a frame incomplete only because of unreadable bricks.
  bool canRefine() const;
  /// Drops this view's pending loads from the CPU cache's queue (a stale
  /// camera's bricks); loads already in flight finish and stay cached. Counted
  /// as cancelledPrefetches of the store's CPU cache.
  void cancelLoads();

  StoreId storeId() const;
  const FrameRendererOptions& options() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::render
