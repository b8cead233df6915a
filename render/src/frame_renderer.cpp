#include <volstream/render/frame_renderer.h>

#include "gpu_brick_cache_impl.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <optional>
#include <span>
#include <string>
#include <tuple>

#include <fmt/format.h>

#include <volstream/codec/check.h>
#include <volstream/render/errc.h>
#include <volstream/render/preintegration.h>

namespace volstream::render {

using brickstore::BrickKey;
using detail::Atlas;
using detail::StoreEntry;
using Clock = std::chrono::steady_clock;

std::string FrameStats::toString() const {
  std::string levels;
  for (std::size_t L = 0; L < bricksDrawnPerLevel.size(); ++L)
    if (bricksDrawnPerLevel[L] > 0) levels += fmt::format(" L{} {}", L, bricksDrawnPerLevel[L]);
  if (levels.empty()) levels = " none";
  return fmt::format(
      "frame {}: {:.1f} ms (select {:.2f}, page {:.2f}, classify {:.2f}, cast {:.2f}, read-back "
      "{:.2f}), drawn{} ({} empty skipped), uploaded {} bricks / {:.2f} MiB, hit rate {:.3f}, "
      "completeness {:.3f} ({}/{}, {} pending), samples/ray {:.1f}, resident {}/{}, evictions {}, "
      "classified {}, load errors {}{}{}{}{}{}{}",
      frame, ms, selectMs, pageMs, classifyMs, castMs, readbackMs, levels, emptyNodes, uploads,
      double(bytesUploaded) / (1024.0 * 1024.0), cacheHitRate, completeness, bricksResident,
      bricksWanted, pendingBricks, samplesPerRay, residentSlots, slotCount, evictions,
      slotsClassified, loadErrors,
      std::isnan(maxStoredError) ? "" : fmt::format(", max stored error {:.4g}", maxStoredError),
      requested > 0 ? fmt::format(", requested {}", requested) : "",
      budgetLimited ? ", capped by the GPU cache" : "",
      preintegrationTablesBuilt > 0 ? fmt::format(", pre-integration tables built {} ({:.1f} ms)",
                                                  preintegrationTablesBuilt, preintegrationMs)
                                    : "",
      adaptiveSummary(),
      gpuDecodes + vqCpuFallbacks > 0
          ? fmt::format(
                ", GPU-decoded {} ({} from the pool, {} dispatches, {:.2f} ms), CPU-decoded vq {}",
                gpuDecodes, poolHits, gpuDecodeDispatches, gpuDecodeMs, vqCpuFallbacks)
          : "");
}

std::string FrameStats::adaptiveSummary() const {
  std::uint32_t total = 0;
  for (std::uint32_t n : subBlocksByStride) total += n;
  if (total == 0 && slotsStrided == 0) return "";
  std::string strides;
  for (std::size_t k = 0; k < subBlocksByStride.size(); ++k)
    strides += fmt::format("{}{}x {}", k > 0 ? ", " : "", 1 << k, subBlocksByStride[k]);
  return fmt::format(", sub-block strides {} (strided {})", strides, slotsStrided);
}

namespace {

double msSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// MemAvailable of /proc/meminfo in bytes; nullopt where it cannot be read.
std::optional<std::uint64_t> availableHostMemory() {
  std::ifstream meminfo("/proc/meminfo");
  std::string key;
  std::uint64_t kib = 0;
  std::string unit;
  while (meminfo >> key >> kib >> unit)
    if (key == "MemAvailable:") return kib * 1024;
  return std::nullopt;
}

std::string mib(std::uint64_t bytes) {
  return fmt::format("{:.0f} MiB", double(bytes) / 1048576.0);
}

// GPU-side node record; the layout of `Node` in raycast.glsl (std430). The
// shader derives the node's box from its level and a lookup cell it covers,
// and the brick's atlas placement from the slot's grid coordinates.
constexpr std::uint32_t kEmptyLevel = 31;  // levels bits 5-9: nothing sampled
struct GpuNode {
  std::uint32_t levels = kEmptyLevel << 5;  // node level | sampled level << 5
  std::uint32_t slot = 0;                   // slot grid x | y << 10 | z << 20
  std::uint32_t maskLo = 0;                 // visible sub-blocks, bits 0-31
  std::uint32_t maskHi = 0;                 // bits 32-63
};
static_assert(sizeof(GpuNode) == 16);

// Per-level classification tables: entries per level.
constexpr int kTfTableSize = 4096;
// Pre-integration takes the fine 1D table near the 2D table's diagonal only
// below this step (in voxels of the sampled level): raycast.glsl, takeSample.
constexpr double kPreintDiagonalBelowStep = 0.5;

}  // namespace

struct FrameRenderer::Impl {
  GpuBrickCache::Impl& cache;
  const StoreId storeId;
  StoreEntry& entry;
  const FrameRendererOptions options;
  const std::uint64_t queue;  // this view's prefetch queue in the store's CPU cache
  std::uint64_t frame = 0;

  // Sub-block empty-space skipping under this view's culling function: per
  // slot of the atlas, the mask of visible sub-blocks and what it was computed
  // from (the slot's upload serial and this view's occupancy generation).
  std::uint64_t atlasEpoch = 0;
  std::vector<std::uint64_t> slotMasks, slotMaskUpload, slotMaskGeneration;
  std::uint64_t occupancyGeneration = 0;
  std::optional<std::uint64_t> occupancyTfRevision;
  // Adaptive sampling: per slot, the stride exponents of its sub-blocks (two
  // bits each, as the shader's step buffer) and what they were computed from,
  // like the masks; the generation changes with the tf, step or tolerance.
  std::vector<std::array<std::uint32_t, 4>> slotStrides;
  std::vector<std::uint64_t> slotStrideUpload, slotStrideGeneration;
  std::uint64_t strideGeneration = 0;
  std::optional<std::tuple<std::uint64_t, double, double>> strideKey;  // tf, step, tolerance
  // The per-level classification tables (as uploaded) and their variation
  // (built on first use after the tables change).
  std::vector<std::array<float, 4>> tfTable;
  std::vector<ClassificationVariation> levelVariation;
  std::vector<std::array<std::uint32_t, 4>> gpuStrides;  // parallel to gpuNodes
  GLuint strideBuffer = 0;
  std::uint64_t strideBufferBytes = 0;
  bool castStrided = false;  // this frame strides some sub-block: the adaptive variant

  // GL objects of this view.
  GLuint tfTexture = 0, tfTableBuffer = 0, nodeBuffer = 0, counterBuffer = 0, lookupBuffer = 0,
         fbo = 0, colour = 0, packBuffer = 0;
  GLsync readFence = nullptr;
  int fboWidth = 0, fboHeight = 0, tfResolution = 0;
  std::uint64_t tfRevision = 0, nodeBufferBytes = 0, packBufferBytes = 0;
  std::optional<std::pair<std::uint64_t, double>> tfTableKey;  // tf revision, step factor
  // Pre-integration: one layer per level of a 2D array texture, built for the
  // levels drawn, all rebuilt when the tf, step or size changes.
  GLuint preintTexture = 0;
  int preintSize = 0, preintLayers = 0;
  std::optional<std::pair<std::uint64_t, double>> preintKey;  // tf revision, step factor
  std::vector<bool> preintBuilt;                              // by level
  std::optional<SegmentIntegrator> integrator;
  std::array<std::uint32_t, 3> cellGrid{};
  std::vector<std::int32_t> cells;
  std::vector<GpuNode> gpuNodes;

  // The submitted frame, until collected.
  struct InFlight {
    FrameStats stats;
    int width = 0, height = 0;
    bool readIssued = false;  // the read into the pack buffer is behind the fence
  };
  std::optional<InFlight> inFlight;

  // What the last frame still waits for (refinement, canRefine).
  std::vector<BrickKey> lastPending;

  // One frame's inputs, validated.
  struct Setup {
    Clock::time_point start;
    RenderSettings settings;
    CameraFrame view;
    TransferFunction tf;  // bound to the store's value range
    // What empty-space culling classifies against: the tf, or in iso mode "at
    // or above the iso value".
    std::optional<TransferFunction> isoTf{};
    bool iso = false, slice = false;
    double isoValue = 0;
    bool skipSubBlocks = false;
    bool adaptive = false;  // DVR with adaptive sampling: strides per sub-block
    const TransferFunction& cullTf() const { return isoTf ? *isoTf : tf; }
  };

  // A wanted node and the brick drawn for it.
  struct Draw {
    std::size_t node;
    std::optional<BrickKey> source;  // the brick sampled (the node's own or an ancestor)
    std::uint32_t slot = 0;
  };

  Impl(GpuBrickCache::Impl& c, StoreId id, const FrameRendererOptions& o)
      : cache(c), storeId(id), entry(c.storeEntry(id)), options(o), queue(c.nextQueue++) {
    const auto& n0 = entry.store->layout().bricksPerAxis(0);
    cellGrid = {n0[0], n0[1], n0[2]};
    cells.resize(std::size_t(n0[0]) * n0[1] * n0[2]);
    glCreateBuffers(1, &lookupBuffer);
    glNamedBufferStorage(lookupBuffer, GLsizeiptr(cells.size() * sizeof(cells[0])), nullptr,
                         GL_DYNAMIC_STORAGE_BIT);
    glCreateBuffers(1, &counterBuffer);
    glNamedBufferStorage(counterBuffer, 2 * sizeof(GLuint), nullptr,
                         GL_DYNAMIC_STORAGE_BIT | GL_MAP_READ_BIT);
    glCreateBuffers(1, &nodeBuffer);
    glCreateTextures(GL_TEXTURE_1D, 1, &tfTexture);
    glCreateFramebuffers(1, &fbo);
  }

  ~Impl() {
    cache.viewTargetBytes -= ownTargetBytes();
    if (entry.cpuCache) entry.cpuCache->cancelPrefetch(queue);
    discardInFlight();
    if (preintTexture) glDeleteTextures(1, &preintTexture);
    if (strideBuffer) glDeleteBuffers(1, &strideBuffer);
    const GLuint textures[] = {tfTexture, colour};
    glDeleteTextures(2, textures);
    const GLuint buffers[] = {nodeBuffer, counterBuffer, tfTableBuffer, lookupBuffer, packBuffer};
    glDeleteBuffers(5, buffers);
    glDeleteFramebuffers(1, &fbo);
  }

  Atlas& atlas() const { return *cache.atlases[entry.atlas]; }

  void discardInFlight() {
    if (readFence) glDeleteSync(readFence);
    readFence = nullptr;
    inFlight.reset();
  }

  // ---- The stages of a frame -------------------------------------------------

  // Validates the inputs and binds the transfer function to the store.
  Setup prepare(const Camera& camera, const TransferFunction& tfIn, const RenderSettings& s) {
    const auto start = Clock::now();
    if (!(s.stepFactor > 0) || !std::isfinite(s.stepFactor) || !(s.lodTolerancePx >= 0) ||
        std::isnan(s.errorBudget) || !(s.ertThreshold > 0) ||
        s.preintegrationTableSize < PreintegrationTable::kMinSize ||
        s.preintegrationTableSize > PreintegrationTable::kMaxSize || !(s.adaptiveTolerance >= 0) ||
        !std::isfinite(s.adaptiveTolerance))
      throw Error(Errc::kInvalidArgument,
                  fmt::format("render settings out of range: step factor {} (> 0), LOD tolerance "
                              "{} (>= 0), ERT threshold {} (> 0), pre-integration table size {} "
                              "([{}, {}]), adaptive tolerance {} (>= 0, finite)",
                              s.stepFactor, s.lodTolerancePx, s.ertThreshold,
                              s.preintegrationTableSize, PreintegrationTable::kMinSize,
                              PreintegrationTable::kMaxSize, s.adaptiveTolerance));
    checkImageFits(s.width, s.height);
    Setup f{start, s, CameraFrame(camera, s.width, s.height),
            bindToStore(tfIn, entry.store->header())};
    f.iso = s.mode == RenderMode::kIso;
    f.slice = s.mode == RenderMode::kSlice;
    if (f.iso) {
      f.isoValue = resolveIsoValue(s.isoValue, f.tf);
      f.isoTf = isoCullingFunction(f.tf, f.isoValue);
    }
    // MIP samples everything; a slice shows the colour of transparent values too.
    f.skipSubBlocks = s.emptySpaceSkipping && s.mode != RenderMode::kMip && !f.slice;
    f.adaptive = s.adaptive && s.mode == RenderMode::kDvr;
    return f;
  }

  // An image the GL or memory cannot hold is refused before anything is
  // allocated: its edges against the GL's limits, the colour target (RGBA32F)
  // and pack buffer (RGBA8) against the GPU's memory less the brick atlases,
  // the float read-back (image and flipped rows) against the host's
  // available memory.
  void checkImageFits(int width, int height) const {
    const GlLimits& l = cache.context.limits();
    for (const bool isWidth : {true, false}) {
      const int edge = isWidth ? width : height;
      const int limit = isWidth ? l.maxImageWidth() : l.maxImageHeight();
      if (edge > limit)
        throw Error(Errc::kOverLimit,
                    fmt::format("image {}x{} is over this GL implementation's largest image {} "
                                "of {} pixels ({})",
                                width, height, isWidth ? "width" : "height", limit,
                                l.imageLimitName(isWidth)));
    }
    if (width <= 0 || height <= 0) return;  // CameraFrame says why
    const std::uint64_t pixels = std::uint64_t(width) * std::uint64_t(height);
    std::uint64_t used = cache.viewTargetBytes - ownTargetBytes();
    for (const auto& a : cache.atlases) used += a->bytes();
    const std::uint64_t gpuBytes = pixels * (16 + 4);
    if (l.gpuMemoryBytes > 0 && gpuBytes + used > l.gpuMemoryBytes)
      throw Error(Errc::kOverLimit,
                  fmt::format("image {}x{} needs {} of GPU memory beside the {} of brick "
                              "atlases and other views, over the GPU's {} ({})",
                              width, height, mib(gpuBytes), mib(used), mib(l.gpuMemoryBytes),
                              l.gpuMemorySource));
    const std::uint64_t hostBytes = pixels * 32;
    if (const auto available = availableHostMemory(); available && hostBytes > *available)
      throw Error(Errc::kOverLimit,
                  fmt::format("image {}x{} needs {} of host memory to read back, over the {} "
                              "available (MemAvailable in /proc/meminfo)",
                              width, height, mib(hostBytes), mib(*available)));
  }

  // This view's part of cache.viewTargetBytes.
  std::uint64_t ownTargetBytes() const {
    return std::uint64_t(fboWidth) * std::uint64_t(fboHeight) * 16 + packBufferBytes;
  }

  // Select: which nodes the view needs. One slot stays free of the wanted
  // set, so that pins (wanted + fallback ancestors <= wanted) never fill the
  // atlas and every frame can load at least one missing brick: a static view
  // converges. (Other views' pins were released when this frame began.)
  Selection select(const Setup& f, FrameStats& stats) {
    const auto start = Clock::now();
    SelectionSettings sel;
    sel.lodTolerancePx = f.settings.lodTolerancePx;
    sel.errorBudget = f.settings.errorBudget;
    sel.emptySpaceCulling = f.skipSubBlocks;
    sel.maxBricks = std::max<std::size_t>(1, atlas().capacitySlots() - 1);
    if (f.slice) sel.plane = SlicePlane{f.view.camera().target, f.view.forward()};
    Selection selection = entry.selector->select(f.view, f.cullTf(), sel);
    stats.budgetLimited = selection.budgetLimited;
    stats.selectMs = msSince(start);
    return selection;
  }

  // Page: pin what is resident, find a stand-in for what is not, load missing
  // bricks within the upload budget, request the rest from the loaders.
  std::vector<Draw> page(const Selection& selection, FrameStats& stats) {
    const auto start = Clock::now();
    const auto& layout = entry.store->layout();
    PageTable& pages = atlas().pageTable;
    auto pageKey = [&](const BrickKey& key) { return PageKey{storeId, key}; };
    std::vector<Draw> draws;
    std::vector<std::size_t> missing;  // indices into draws
    for (std::size_t n = 0; n < selection.nodes.size(); ++n) {
      const SelectedNode& node = selection.nodes[n];
      if (node.empty) continue;
      Draw d{n, std::nullopt, 0};
      if (const auto slot = pages.acquire(pageKey(node.key))) {
        d.source = node.key;
        d.slot = *slot;
        // Its compressed form stays as recently used as its decoded one.
        if (atlas().pool) atlas().pool->pages().touch(pageKey(node.key));
      } else {
        missing.push_back(draws.size());
      }
      draws.push_back(d);
    }
    const BrickKey root{std::uint32_t(layout.levelCount() - 1), 0, 0, 0};
    auto fallback = [&](Draw& d) {
      for (auto key = layout.parent(selection.nodes[d.node].key); key; key = layout.parent(*key))
        if (const auto slot = pages.touch(pageKey(*key))) {
          d.source = *key;
          d.slot = *slot;
          return true;
        }
      return false;
    };
    for (std::size_t m : missing)
      if (!fallback(draws[m]) && !pages.find(pageKey(root)) && !entry.failed.count(root)) {
        // Nothing resident above this node: the root is loaded now, whatever the
        // upload budget, because otherwise the frame would have a hole.
        cache.load(storeId, root, stats, /*wait=*/true);
        fallback(draws[m]);
      }

    // Missing bricks, largest screen error first, within the per-frame byte
    // budget (always at least one).
    std::sort(missing.begin(), missing.end(), [&](std::size_t a, std::size_t b) {
      const auto& na = selection.nodes[draws[a].node];
      const auto& nb = selection.nodes[draws[b].node];
      if (na.projectedVoxelPx != nb.projectedVoxelPx)
        return na.projectedVoxelPx > nb.projectedVoxelPx;
      return na.key < nb.key;
    });
    // With a CPU cache, what is not uploaded now is requested from its loader
    // threads (the same priorities; this view's newest list replaces its
    // older one, other views' lists stay), and without waitForBricks a frame
    // uploads only bricks already decoded.
    brickstore::BrickCache* cpu = entry.cpuCache.get();
    const bool wait = !cpu || options.waitForBricks;
    const std::size_t unit = atlas().uploadUnitBytes;
    bool uploadsDone = false;  // the upload budget is spent, or no slot is free of pins
    std::vector<brickstore::PrefetchRequest> requests;  // for the CPU cache's loaders
    lastPending.clear();
    for (std::size_t m : missing) {
      Draw& d = draws[m];
      const SelectedNode& node = selection.nodes[d.node];
      if (const auto slot = pages.touch(pageKey(node.key))) {  // the root, loaded above
        d.source = node.key;
        d.slot = *slot;
        continue;
      }
      if (entry.failed.count(node.key)) continue;
      if (!uploadsDone && stats.bytesUploaded > 0 &&
          stats.bytesUploaded + unit > cache.options.uploadBytesPerFrame)
        uploadsDone = true;
      if (!uploadsDone) {
        if (const auto slot = cache.load(storeId, node.key, stats, wait)) {
          d.source = node.key;
          d.slot = *slot;
          continue;
        }
        if (entry.failed.count(node.key)) continue;
        // Waiting, nullopt means every slot is pinned (cannot happen while
        // wanted < slots; defensive); else the brick is not decoded yet.
        if (wait) uploadsDone = true;
      }
      lastPending.push_back(node.key);
      if (cpu) requests.push_back({node.key, float(node.projectedVoxelPx)});
    }
    stats.pendingBricks = std::uint32_t(lastPending.size());
    if (cpu) {
      stats.requested = std::uint32_t(requests.size());
      cpu->prefetch(queue, std::move(requests));
    }
    cache.finishUploads(stats);

    // A wanted brick that cannot be read is replaced by its nearest readable
    // ancestor, loaded now if need be, rather than by whatever coarser brick
    // happens to be resident.
    for (std::size_t m : missing) {
      Draw& d = draws[m];
      const BrickKey& key = selection.nodes[d.node].key;
      if (!entry.failed.count(key)) continue;
      for (auto a = layout.parent(key); a; a = layout.parent(*a)) {
        if (d.source && (*d.source == *a)) break;  // already the nearest
        if (const auto slot = pages.touch(pageKey(*a))) {
          d.source = *a;
          d.slot = *slot;
          break;
        }
        if (entry.failed.count(*a)) continue;
        if (const auto slot = cache.load(storeId, *a, stats, /*wait=*/true)) {
          d.source = *a;
          d.slot = *slot;
          break;
        }
        if (!entry.failed.count(*a)) break;  // no slot free of pins
      }
    }
    // (Loads of ancestors above may have used the PBO ring again.)
    cache.finishUploads(stats);
    stats.pageMs = msSince(start);
    return draws;
  }

  // The visible sub-blocks of `slot` under `tf` (bit s set: something
  // visible), classified again only when the slot was uploaded anew or this
  // view's culling function changed.
  std::uint64_t visibleSubBlocks(const Atlas& a, std::uint32_t slot, const TransferFunction& tf,
                                 FrameStats& stats) {
    if (slotMaskUpload[slot] == a.slotUpload[slot] &&
        slotMaskGeneration[slot] == occupancyGeneration)
      return slotMasks[slot];
    slotMaskUpload[slot] = a.slotUpload[slot];
    slotMaskGeneration[slot] = occupancyGeneration;
    ++stats.slotsClassified;
    std::uint64_t mask = 0;
    const auto* range = a.slotRanges.data() + std::size_t(slot) * a.subBlocks.count();
    for (std::uint32_t s = 0; s < a.subBlocks.count(); ++s, ++range)
      if (range->first <= range->second && tf.anyVisible(range->first, range->second))
        mask |= std::uint64_t{1} << s;
    slotMasks[slot] = mask;
    return mask;
  }

  // Rebuilds this view's TF texture when the transfer function changed.
  void uploadTransferFunction(const TransferFunction& tf) {
    if (tf.revision() == tfRevision && tfResolution == tf.resolution()) return;
    if (tf.resolution() != tfResolution) {
      glDeleteTextures(1, &tfTexture);
      glCreateTextures(GL_TEXTURE_1D, 1, &tfTexture);
      glTextureStorage1D(tfTexture, 1, GL_RGBA32F, tf.resolution());
      glTextureParameteri(tfTexture, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTextureParameteri(tfTexture, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      glTextureParameteri(tfTexture, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
      tfResolution = tf.resolution();
    }
    glTextureSubImage1D(tfTexture, 0, 0, tf.resolution(), GL_RGBA, GL_FLOAT, tf.table().data());
    tfRevision = tf.revision();
  }

  // Rebuilds the per-level tables when the transfer function or step changed:
  // entry i of level L is the tf at i / (size - 1), colour premultiplied by the
  // opacity corrected to a step of stepFactor * 2^L reference steps (ch. 20).
  void uploadClassificationTables(const TransferFunction& tf, double stepFactor) {
    const std::pair<std::uint64_t, double> key{tf.revision(), stepFactor};
    if (tfTableKey == key) return;
    tfTableKey = key;
    const int levels = entry.store->layout().levelCount();
    tfTable.assign(std::size_t(levels) * kTfTableSize, {});
    levelVariation.clear();
    for (int i = 0; i < kTfTableSize; ++i) {
      const auto c = tf.sample(double(i) / double(kTfTableSize - 1));
      for (int L = 0; L < levels; ++L) {
        const double alpha = 1.0 - std::pow(1.0 - c[3], stepFactor * std::ldexp(1.0, L));
        tfTable[std::size_t(L) * kTfTableSize + std::size_t(i)] = {
            float(c[0] * alpha), float(c[1] * alpha), float(c[2] * alpha), float(alpha)};
      }
    }
    glDeleteBuffers(1, &tfTableBuffer);
    glCreateBuffers(1, &tfTableBuffer);
    glNamedBufferStorage(tfTableBuffer, GLsizeiptr(tfTable.size() * sizeof(tfTable[0])),
                         tfTable.data(), 0);
  }

  // The stride exponents of `slot`'s sub-blocks (a brick of `level`) under this
  // view's transfer function, step and tolerance (adaptive_sampling.h),
  // computed again only when the slot was uploaded anew or one of those
  // changed. Sub-block s's change per step: the slope of level's table over
  // its value range (per normalised tf unit) times its data variation (store
  // units per voxel) times the step (voxels), over the tf domain's width; or
  // the table's total variation over the range, when that is smaller.
  const std::array<std::uint32_t, 4>& subBlockStrides(const Atlas& a, std::uint32_t slot, int level,
                                                      const Setup& f, FrameStats& stats) {
    if (slotStrideUpload[slot] == a.slotUpload[slot] &&
        slotStrideGeneration[slot] == strideGeneration)
      return slotStrides[slot];
    slotStrideUpload[slot] = a.slotUpload[slot];
    slotStrideGeneration[slot] = strideGeneration;
    ++stats.slotsStrided;
    if (levelVariation.empty()) {
      const std::size_t levels = tfTable.size() / kTfTableSize;
      for (std::size_t L = 0; L < levels; ++L)
        levelVariation.emplace_back(
            std::span(tfTable).subspan(L * kTfTableSize, std::size_t(kTfTableSize)));
    }
    const ClassificationVariation& variation = levelVariation[std::size_t(level)];
    const auto [lo, hi] = f.tf.resolvedDomain();
    const double perTf = 1.0 / (hi - lo);
    std::array<std::uint32_t, 4> words{};
    const std::size_t first = std::size_t(slot) * a.subBlocks.count();
    for (std::uint32_t s = 0; s < a.subBlocks.count(); ++s) {
      const auto [vmin, vmax] = a.slotRanges[first + s];
      if (!(vmin <= vmax)) continue;  // nothing finite: invisible
      const double w = a.slotVariation[first + s];
      if (!std::isfinite(w)) continue;  // a non-finite voxel: the fixed step
      const double x0 = (vmin - lo) * perTf, x1 = (vmax - lo) * perTf;
      const double change = std::min(variation.maxSlope(x0, x1) * f.settings.stepFactor * w * perTf,
                                     variation.totalVariation(x0, x1));
      const auto k = std::uint32_t(adaptiveStepLog2(change, f.settings.adaptiveTolerance));
      words[s / 16] |= k << (2 * (s % 16));
    }
    slotStrides[slot] = words;
    return slotStrides[slot];
  }

  // Pre-integration tables for the levels drawn this frame (ch. 22): level L's
  // segments are stepFactor * 2^L reference steps long.
  void uploadPreintegrationTables(const TransferFunction& tf, const RenderSettings& s,
                                  FrameStats& stats) {
    const int levels = entry.store->layout().levelCount();
    const std::pair<std::uint64_t, double> key{tf.revision(), s.stepFactor};
    if (!preintTexture || preintSize != s.preintegrationTableSize || preintLayers != levels) {
      if (preintTexture) glDeleteTextures(1, &preintTexture);
      glCreateTextures(GL_TEXTURE_2D_ARRAY, 1, &preintTexture);
      glTextureStorage3D(preintTexture, 1, GL_RGBA32F, s.preintegrationTableSize,
                         s.preintegrationTableSize, levels);
      glTextureParameteri(preintTexture, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTextureParameteri(preintTexture, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      glTextureParameteri(preintTexture, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
      glTextureParameteri(preintTexture, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
      preintSize = s.preintegrationTableSize;
      preintLayers = levels;
      preintKey.reset();
    }
    if (preintKey != key) {
      preintKey = key;
      preintBuilt.assign(std::size_t(levels), false);
      integrator.emplace(tf);
    }
    const auto start = Clock::now();
    for (int L = 0; L < levels; ++L) {
      if (preintBuilt[std::size_t(L)] || stats.bricksDrawnPerLevel[std::size_t(L)] == 0) continue;
      const PreintegrationTable table =
          PreintegrationTable::build(*integrator, s.stepFactor * std::ldexp(1.0, L), preintSize);
      glTextureSubImage3D(preintTexture, 0, 0, 0, L, preintSize, preintSize, 1, GL_RGBA, GL_FLOAT,
                          table.entries().data());
      preintBuilt[std::size_t(L)] = true;
      ++stats.preintegrationTablesBuilt;
    }
    if (stats.preintegrationTablesBuilt > 0) stats.preintegrationMs = msSince(start);
  }

  // Classify: this view's transfer-function texture and tables, the visible
  // sub-blocks of every drawn slot, and the per-frame lookup grid (level-0
  // brick cells -> node) and node records.
  void classify(const Setup& f, const Selection& selection, const std::vector<Draw>& draws,
                FrameStats& stats) {
    const auto start = Clock::now();
    const Atlas& a = atlas();
    if (atlasEpoch != a.epoch) {  // a new or re-created atlas: nothing classified yet
      atlasEpoch = a.epoch;
      const std::size_t slots = a.pageTable.slotCount();
      slotMasks.assign(slots, 0);
      slotMaskUpload.assign(slots, 0);
      slotMaskGeneration.assign(slots, 0);
      slotStrides.assign(slots, {});
      slotStrideUpload.assign(slots, 0);
      slotStrideGeneration.assign(slots, 0);
    }
    uploadTransferFunction(f.tf);
    uploadClassificationTables(f.tf, f.settings.stepFactor);
    const TransferFunction& cullTf = f.cullTf();
    if (occupancyTfRevision != cullTf.revision()) {
      occupancyTfRevision = cullTf.revision();
      ++occupancyGeneration;
    }
    if (f.adaptive) {
      const std::tuple<std::uint64_t, double, double> key{f.tf.revision(), f.settings.stepFactor,
                                                          f.settings.adaptiveTolerance};
      if (strideKey != key) {
        strideKey = key;
        ++strideGeneration;
      }
    }

    const auto& layout = entry.store->layout();
    std::fill(cells.begin(), cells.end(), -1);
    gpuNodes.clear();
    gpuStrides.clear();
    for (const std::uint32_t n : a.slotGrid) VS_CHECK_LE(n, detail::kMaxSlotsPerAxis);
    const std::uint32_t B = layout.brickSize();
    float maxError = -INFINITY;
    auto addNode = [&](const SelectedNode& node, const Draw* d) {
      const std::int32_t index = std::int32_t(gpuNodes.size());
      const auto fp = layout.footprint(node.key);
      GpuNode g{};
      g.levels = std::uint32_t(node.key.level) | kEmptyLevel << 5;
      std::array<std::uint32_t, 4> strides{};
      if (d && d->source) {
        const BrickKey& s = *d->source;
        const auto at = a.slotCoordinates(d->slot);
        g.slot = at[0] | at[1] << 10 | at[2] << 20;
        g.levels = std::uint32_t(node.key.level) | std::uint32_t(s.level) << 5;
        const std::uint64_t mask =
            f.skipSubBlocks ? visibleSubBlocks(a, d->slot, cullTf, stats) : a.subBlocks.all();
        g.maskLo = std::uint32_t(mask);
        g.maskHi = std::uint32_t(mask >> 32);
        if (f.adaptive) {
          strides = subBlockStrides(a, d->slot, int(s.level), f, stats);
          for (std::uint32_t b = 0; b < a.subBlocks.count(); ++b)
            if ((mask >> b) & 1) ++stats.subBlocksByStride[(strides[b / 16] >> (2 * (b % 16))) & 3];
        }
        ++stats.bricksDrawnPerLevel[s.level];
        ++stats.bricksDrawn;
        const int level = int(s.level);
        if (stats.finestLevelDrawn < 0 || level < stats.finestLevelDrawn)
          stats.finestLevelDrawn = level;
        stats.coarsestLevelDrawn = std::max(stats.coarsestLevelDrawn, level);
        const float error = entry.store->find(s)->maxError;
        if (!std::isnan(error)) maxError = std::max(maxError, error);
      }
      gpuNodes.push_back(g);
      if (f.adaptive) gpuStrides.push_back(strides);
      for (std::uint64_t k = fp.lo[2] / B; k < (fp.hi[2] + B - 1) / B; ++k)
        for (std::uint64_t j = fp.lo[1] / B; j < (fp.hi[1] + B - 1) / B; ++j)
          for (std::uint64_t i = fp.lo[0] / B; i < (fp.hi[0] + B - 1) / B; ++i)
            cells[std::size_t((k * cellGrid[1] + j) * cellGrid[0] + i)] = index;
    };
    for (const SelectedNode& node : selection.nodes)
      if (node.empty) {
        addNode(node, nullptr);
        ++stats.emptyNodes;
      }
    for (const Draw& d : draws) {
      addNode(selection.nodes[d.node], &d);
      ++stats.bricksWanted;
      if (d.source == selection.nodes[d.node].key) ++stats.bricksResident;
      if (!d.source) ++stats.holes;
    }
    stats.maxStoredError = maxError == -INFINITY ? NAN : maxError;
    if (f.settings.preintegration && f.settings.mode == RenderMode::kDvr)
      uploadPreintegrationTables(f.tf, f.settings, stats);
    if (gpuNodes.empty()) gpuNodes.push_back(GpuNode{});  // a zero-sized SSBO cannot be bound
    glNamedBufferSubData(lookupBuffer, 0, GLsizeiptr(cells.size() * sizeof(cells[0])),
                         cells.data());
    const std::uint64_t nodeBytes = gpuNodes.size() * sizeof(GpuNode);
    if (nodeBytes > nodeBufferBytes) {
      glDeleteBuffers(1, &nodeBuffer);
      glCreateBuffers(1, &nodeBuffer);
      nodeBufferBytes = std::max<std::uint64_t>(nodeBytes, 2 * nodeBufferBytes);
      glNamedBufferStorage(nodeBuffer, GLsizeiptr(nodeBufferBytes), nullptr,
                           GL_DYNAMIC_STORAGE_BIT);
    }
    glNamedBufferSubData(nodeBuffer, 0, GLsizeiptr(nodeBytes), gpuNodes.data());
    // A frame in which every visible sub-block keeps the base step is cast by
    // the fixed-step variant: the same samples, without the strided loop's
    // per-sample cost (measured 11% on ch2better at tolerance 0.01, where
    // nothing is strided).
    castStrided = false;
    for (std::size_t k = 1; k < stats.subBlocksByStride.size(); ++k)
      castStrided = castStrided || stats.subBlocksByStride[k] > 0;
    if (castStrided) {
      gpuStrides.resize(gpuNodes.size());  // (the placeholder node above)
      const std::uint64_t strideBytes = gpuStrides.size() * sizeof(gpuStrides[0]);
      if (strideBytes > strideBufferBytes) {
        if (strideBuffer) glDeleteBuffers(1, &strideBuffer);
        glCreateBuffers(1, &strideBuffer);
        strideBufferBytes = std::max<std::uint64_t>(strideBytes, 2 * strideBufferBytes);
        glNamedBufferStorage(strideBuffer, GLsizeiptr(strideBufferBytes), nullptr,
                             GL_DYNAMIC_STORAGE_BIT);
      }
      glNamedBufferSubData(strideBuffer, 0, GLsizeiptr(strideBytes), gpuStrides.data());
    }
    stats.classifyMs = msSince(start);
  }

  void ensureFramebuffer(int width, int height) {
    if (width == fboWidth && height == fboHeight) return;
    cache.viewTargetBytes -= std::uint64_t(fboWidth) * std::uint64_t(fboHeight) * 16;
    fboWidth = fboHeight = 0;
    if (colour) glDeleteTextures(1, &colour);
    glCreateTextures(GL_TEXTURE_2D, 1, &colour);
    glTextureStorage2D(colour, 1, GL_RGBA32F, width, height);
    glNamedFramebufferTexture(fbo, GL_COLOR_ATTACHMENT0, colour, 0);
    if (glCheckNamedFramebufferStatus(fbo, GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
      throw Error(Errc::kGlError,
                  fmt::format("{}x{} RGBA32F framebuffer incomplete", width, height));
    fboWidth = width;
    fboHeight = height;
    cache.viewTargetBytes += std::uint64_t(width) * std::uint64_t(height) * 16;
  }

  // Cast: the ray caster variant's uniforms and one draw (or dispatch).
  void cast(const Setup& f, FrameStats& stats) {
    const auto start = Clock::now();
    const RenderSettings& s = f.settings;
    const auto& header = entry.store->header();
    const std::uint32_t B = entry.store->layout().brickSize();
    const Atlas& a = atlas();
    const std::array<double, 3> atlasSize = a.texels();
    const double minSpacing = referenceStep(header);
    const CameraFrame& view = f.view;
    const bool preintegrated = s.preintegration && s.mode == RenderMode::kDvr;
    const GLuint program = cache.variant({.mode = s.mode,
                                          .shading = s.shading || f.iso,
                                          .preintegration = preintegrated,
                                          .adaptive = castStrided,
                                          .jitter = s.jitter},
                                         a, options.caster);
    auto uniform = [&](const char* name) { return glGetUniformLocation(program, name); };
    const GLuint zeros[2] = {0, 0};
    glNamedBufferSubData(counterBuffer, 0, sizeof(zeros), zeros);
    ensureFramebuffer(s.width, s.height);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo);
    glViewport(0, 0, s.width, s.height);
    glDisable(GL_DEPTH_TEST);
    glDisable(GL_BLEND);
    glUseProgram(program);
    const Box3 volume = worldBox(header);
    auto vec3 = [&](const char* name, const Vec3& v) {
      glProgramUniform3f(program, uniform(name), float(v.x), float(v.y), float(v.z));
    };
    glProgramUniform2f(program, uniform("uViewport"), float(s.width), float(s.height));
    vec3("uEye", view.eye());
    vec3("uForward", view.forward());
    vec3("uRight", view.rightScaled());
    vec3("uUp", view.upScaled());
    glProgramUniform1i(program, uniform("uOrtho"), view.orthographic() ? 1 : 0);
    vec3("uBoxLo", volume.lo);
    vec3("uBoxHi", volume.hi);
    vec3("uCellSize", Vec3{header.spacing[0] * B, header.spacing[1] * B, header.spacing[2] * B});
    vec3("uInvCellSize", Vec3{1.0 / (header.spacing[0] * B), 1.0 / (header.spacing[1] * B),
                              1.0 / (header.spacing[2] * B)});
    glProgramUniform3i(program, uniform("uCellCount"), GLint(cellGrid[0]), GLint(cellGrid[1]),
                       GLint(cellGrid[2]));
    // A nudge well above float rounding of t at this scene's distances, far
    // below a voxel.
    const double sceneScale = length(view.eye() - volume.centre()) + length(volume.extent());
    glProgramUniform1f(program, uniform("uEpsilon"),
                       float(std::max(sceneScale * 4e-6, minSpacing * 1e-5)));
    glProgramUniform1f(program, uniform("uErt"), float(std::min(s.ertThreshold, 1.0)));
    const auto [lo, hi] = f.tf.resolvedDomain();
    glProgramUniform2f(program, uniform("uTfMap"), float(a.texel.valueScale / (hi - lo)),
                       float(-lo / (hi - lo)));
    glProgramUniform1f(program, uniform("uTfResolution"), float(f.tf.resolution()));
    glProgramUniform3f(program, uniform("uAtlasSize"), float(atlasSize[0]), float(atlasSize[1]),
                       float(atlasSize[2]));
    glProgramUniform1f(program, uniform("uSubBlockEdge"), float(a.subBlocks.edge));
    glProgramUniform1i(program, uniform("uSubBlockCount"), GLint(a.subBlocks.perAxis));
    glProgramUniform2ui(program, uniform("uAllSubBlocks"), GLuint(a.subBlocks.all()),
                        GLuint(a.subBlocks.all() >> 32));
    glProgramUniform1i(program, uniform("uBrickEdge"), GLint(B));
    glProgramUniform1i(program, uniform("uSlotEdge"), GLint(a.shape.edge));
    glProgramUniform1i(program, uniform("uApron"), GLint(entry.store->layout().apron()));
    glProgramUniform1i(program, uniform("uSkipSubBlocks"), f.skipSubBlocks ? 1 : 0);
    glProgramUniform1i(program, uniform("uTfTableSize"), kTfTableSize);
    vec3("uLevel0Scale",
         Vec3{1.0 / (header.spacing[0] * atlasSize[0]), 1.0 / (header.spacing[1] * atlasSize[1]),
              1.0 / (header.spacing[2] * atlasSize[2])});
    glProgramUniform1f(program, uniform("uLevel0Step"), float(s.stepFactor * minSpacing));
    if (f.iso) {
      const double x = f.tf.normalise(f.isoValue);
      const auto c = f.tf.sample(x);
      glProgramUniform1f(program, uniform("uIso"), float(x));
      glProgramUniform4f(program, uniform("uIsoColour"), float(c[0]), float(c[1]), float(c[2]),
                         1.0f);
    }
    if (f.slice) vec3("uPlanePoint", view.camera().target);
    glProgramUniform1ui(program, uniform("uJitterFrame"), s.jitterFrame);
    if (preintegrated) {
      glProgramUniform1f(program, uniform("uPreintSize"), float(preintSize));
      glProgramUniform1i(program, uniform("uPreintDiagonal"),
                         s.stepFactor < kPreintDiagonalBelowStep ? 1 : 0);
      glBindTextureUnit(5, preintTexture);
    }
    const Lighting& light = s.lighting;
    glProgramUniform4f(program, uniform("uLighting"), float(light.ambient), float(light.diffuse),
                       float(light.specular), float(light.power));
    glBindTextureUnit(0, a.texture);
    glBindTextureUnit(2, tfTexture);
    if (a.gradients) glBindTextureUnit(4, a.gradients);
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, nodeBuffer);
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, counterBuffer);
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 2, tfTableBuffer);
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 3, lookupBuffer);
    if (castStrided) glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 4, strideBuffer);
    if (options.caster == RayCaster::kCompute) {
      glBindImageTexture(0, colour, 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_RGBA32F);
      glDispatchCompute(GLuint((s.width + 7) / 8), GLuint((s.height + 7) / 8), 1);
    } else {
      glBindVertexArray(cache.vao);
      glDrawArrays(GL_TRIANGLES, 0, 3);
    }
    // (No memory barrier here: the read-back issues the ones it needs. On
    // llvmpipe a barrier waits for the draw, which would make submit() block.)
    stats.castMs = msSince(start);
  }

  // Select, page, classify and cast one frame; the cache counters of the frame.
  FrameStats draw(const Setup& f) {
    ++frame;
    // Frames are serial on the render thread: this one's pins replace every
    // earlier frame's (any view's) in this atlas. An earlier draw still on the
    // GPU is not disturbed by a slot overwritten now: GL orders the upload
    // after it.
    Atlas& a = atlas();
    a.pageTable.beginFrame();
    if (a.pool) a.pool->pages().beginFrame();
    const PageTableCounters before = a.pageTable.counters();
    FrameStats stats;
    stats.frame = frame;
    stats.bricksDrawnPerLevel.assign(std::size_t(entry.store->layout().levelCount()), 0);
    const Selection selection = select(f, stats);
    const std::vector<Draw> draws = page(selection, stats);
    classify(f, selection, draws, stats);
    cast(f, stats);

    const PageTableCounters after = a.pageTable.counters();
    stats.hits = after.hits - before.hits;
    stats.misses = after.misses - before.misses;
    stats.uploads = after.uploads - before.uploads;
    stats.evictions = after.evictions - before.evictions;
    stats.residentSlots = after.resident;
    stats.slotCount = a.capacitySlots();
    stats.cacheHitRate = stats.hits + stats.misses > 0
                             ? double(stats.hits) / double(stats.hits + stats.misses)
                             : 1.0;
    stats.completeness =
        stats.bricksWanted > 0 ? double(stats.bricksResident) / double(stats.bricksWanted) : 1.0;
    stats.totalLoadErrors = entry.totalLoadErrors;
    return stats;
  }

  // The ray and sample counters of the frame just drawn (the read-back has
  // waited for it), and the total time.
  void finishStats(FrameStats& stats, Clock::time_point start) {
    glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);  // the shader's atomic counts
    GLuint counters[2] = {0, 0};
    glGetNamedBufferSubData(counterBuffer, 0, sizeof(counters), counters);
    stats.samples = counters[0];
    stats.rays = counters[1];
    stats.samplesPerRay = stats.rays > 0 ? double(stats.samples) / double(stats.rays) : 0.0;
    stats.ms += msSince(start);
  }

  // Read back (synchronous): the float image, rows flipped to top-first.
  Frame render(const Camera& camera, const TransferFunction& tf, const RenderSettings& settings) {
    discardInFlight();
    const Setup f = prepare(camera, tf, settings);
    Frame out;
    out.stats = draw(f);
    const auto readStart = Clock::now();
    out.image = Image(settings.width, settings.height);
    std::vector<float> rows(out.image.rgba.size());
    glMemoryBarrier(GL_FRAMEBUFFER_BARRIER_BIT | GL_TEXTURE_UPDATE_BARRIER_BIT);
    glPixelStorei(GL_PACK_ALIGNMENT, 4);
    glReadPixels(0, 0, settings.width, settings.height, GL_RGBA, GL_FLOAT, rows.data());
    const std::size_t rowFloats = std::size_t(settings.width) * 4;
    for (int y = 0; y < settings.height; ++y)  // GL rows start at the bottom
      std::memcpy(out.image.rgba.data() + std::size_t(y) * rowFloats,
                  rows.data() + std::size_t(settings.height - 1 - y) * rowFloats,
                  rowFloats * sizeof(float));
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    out.stats.readbackMs = msSince(readStart);
    finishStats(out.stats, f.start);
    return out;
  }

  // Read back (asynchronous): the RGBA8 read into the pack buffer behind a
  // fence; collect() maps it once the fence has signalled. On a software
  // rasteriser a read waits for the rasteriser to finish the draw, so there
  // the fence follows the draw and collect() issues the read once it has
  // signalled (then the read is a copy): submit() returns at once either way.
  void submit(const Camera& camera, const TransferFunction& tf, const RenderSettings& settings) {
    discardInFlight();
    const Setup f = prepare(camera, tf, settings);
    InFlight next{draw(f), settings.width, settings.height, false};
    const std::uint64_t bytes = std::uint64_t(settings.width) * std::uint64_t(settings.height) * 4;
    if (bytes > packBufferBytes) {
      glDeleteBuffers(1, &packBuffer);
      glCreateBuffers(1, &packBuffer);
      glNamedBufferStorage(packBuffer, GLsizeiptr(bytes), nullptr, GL_MAP_READ_BIT);
      cache.viewTargetBytes += bytes - packBufferBytes;
      packBufferBytes = bytes;
    }
    if (!cache.softwareGl) {
      startRead(next.width, next.height);
      next.readIssued = true;
    }
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    readFence = glFenceSync(GL_SYNC_GPU_COMMANDS_COMPLETE, 0);
    glFlush();  // so that the fence signals without a later call flushing it
    next.stats.ms = msSince(f.start);
    inFlight = std::move(next);
  }

  // glReadPixels of the framebuffer, RGBA8, into the pack buffer.
  void startRead(int width, int height) {
    // The compute caster's image stores must be visible to the read.
    if (options.caster == RayCaster::kCompute) glMemoryBarrier(GL_FRAMEBUFFER_BARRIER_BIT);
    glBindFramebuffer(GL_READ_FRAMEBUFFER, fbo);
    glPixelStorei(GL_PACK_ALIGNMENT, 4);
    glBindBuffer(GL_PIXEL_PACK_BUFFER, packBuffer);
    glReadPixels(0, 0, width, height, GL_RGBA, GL_UNSIGNED_BYTE, nullptr);
    glBindBuffer(GL_PIXEL_PACK_BUFFER, 0);
    glBindFramebuffer(GL_READ_FRAMEBUFFER, 0);
  }

  std::optional<Frame8> collect(bool wait) {
    if (!inFlight) return std::nullopt;
    const auto start = Clock::now();
    for (;;) {
      const GLenum r = glClientWaitSync(readFence, GL_SYNC_FLUSH_COMMANDS_BIT,
                                        wait ? GLuint64{1'000'000'000} : GLuint64{0});
      if (r == GL_ALREADY_SIGNALED || r == GL_CONDITION_SATISFIED) break;
      if (r == GL_WAIT_FAILED)
        throw Error(Errc::kGlError, "waiting for a frame's read-back failed");
      if (!wait) return std::nullopt;
    }
    glDeleteSync(readFence);
    readFence = nullptr;
    InFlight done = std::move(*inFlight);
    inFlight.reset();
    if (!done.readIssued) startRead(done.width, done.height);  // the draw is done: a copy
    Frame8 out;
    out.width = done.width;
    out.height = done.height;
    const std::size_t rowBytes = std::size_t(done.width) * 4;
    const std::size_t bytes = rowBytes * std::size_t(done.height);
    out.rgba.resize(bytes);
    const auto* mapped = static_cast<const std::uint8_t*>(
        glMapNamedBufferRange(packBuffer, 0, GLsizeiptr(bytes), GL_MAP_READ_BIT));
    if (!mapped) throw Error(Errc::kGlError, "cannot map a frame's pixel-pack buffer");
    for (int y = 0; y < done.height; ++y)  // GL rows start at the bottom
      std::memcpy(out.rgba.data() + std::size_t(y) * rowBytes,
                  mapped + std::size_t(done.height - 1 - y) * rowBytes, rowBytes);
    glUnmapNamedBuffer(packBuffer);
    out.stats = std::move(done.stats);
    out.stats.readbackMs = msSince(start);
    finishStats(out.stats, start);
    return out;
  }

  bool canRefine() const {
    if (lastPending.empty()) return false;
    const brickstore::BrickCache* cpu = entry.cpuCache.get();
    if (!cpu || options.waitForBricks) return true;
    for (const BrickKey& key : lastPending)
      if (cpu->contains(key) || cpu->lastFailure(key)) return true;
    return false;
  }
};

FrameRenderer::FrameRenderer(GpuBrickCache& cache, StoreId store,
                             const FrameRendererOptions& options) {
  VS_CHECK_LT(store, cache.storeCount());
  cache.impl_->context.makeCurrent();
  impl_ = std::make_unique<Impl>(*cache.impl_, store, options);
  // Fail at construction, not at the first frame.
  cache.impl_->variant({}, impl_->atlas(), options.caster);
}

FrameRenderer::~FrameRenderer() = default;

Frame FrameRenderer::render(const Camera& camera, const TransferFunction& tf,
                            const RenderSettings& settings) {
  return impl_->render(camera, tf, settings);
}

void FrameRenderer::submit(const Camera& camera, const TransferFunction& tf,
                           const RenderSettings& settings) {
  impl_->submit(camera, tf, settings);
}

bool FrameRenderer::inFlight() const {
  return impl_->inFlight.has_value();
}

std::optional<Frame8> FrameRenderer::collect(bool wait) {
  return impl_->collect(wait);
}

bool FrameRenderer::canRefine() const {
  return impl_->canRefine();
}

void FrameRenderer::cancelLoads() {
  if (impl_->entry.cpuCache) impl_->entry.cpuCache->cancelPrefetch(impl_->queue);
}

StoreId FrameRenderer::storeId() const {
  return impl_->storeId;
}

const FrameRendererOptions& FrameRenderer::options() const {
  return impl_->options;
}

}  // namespace volstream::render
