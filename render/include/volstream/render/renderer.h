// The out-of-core GPU renderer: per frame, multi-resolution selection with
// culling (lod_selection.h), paging of the wanted bricks into a fixed 3D
// texture atlas under a byte budget (page_table.h), and the GLSL ray caster.
// A frame never has holes: a brick not resident yet is drawn from its nearest
// resident ancestor, and the frame reports how complete it is.
#pragma once

#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/image.h>
#include <volstream/render/page_table.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

/// Which GLSL entry point casts the rays (the same code, raycast.glsl).
enum class RayCaster {
  kFragment,  ///< one fragment per pixel of a viewport-filling triangle
  kCompute,   ///< one compute invocation per pixel, 8x8 work groups
};

struct RendererOptions {
  /// Bytes of brick slots in the GPU atlas (stored bricks are (B+2A)^3 voxels
  /// of the store's type). The atlas never exceeds it; at least one slot must fit.
  std::uint64_t gpuBudgetBytes = std::uint64_t{256} << 20;
  /// Bricks read and uploaded per frame stop after this many bytes (at least one
  /// brick per frame is always loaded, so every view converges); the rest waits
  /// for the next frame and the nearest resident ancestor stands in meanwhile.
  std::uint64_t uploadBytesPerFrame = std::uint64_t{64} << 20;
  RayCaster caster = RayCaster::kFragment;
  /// Uploads go through a persistently mapped pixel-unpack buffer ring (of
  /// min(uploadBytesPerFrame, 64 MiB)) instead of straight from client memory.
  /// nullopt: on, except on software rasterisers (llvmpipe, softpipe), where
  /// the ring is one more memory copy (render_bench "uploads": 970-1260 vs
  /// 2230-2640 MiB/s on llvmpipe).
  std::optional<bool> pboUploads;
  /// f32 stores: atlas texels as R16F (half the GPU memory per brick, 11-bit
  /// mantissa, finite up to 65504) instead of R32F.
  bool halfFloatAtlas = false;
  /// Shading reads gradients from a second, RGBA8_SNORM atlas computed once
  /// per uploaded brick (central differences, unit directions) instead of six
  /// extra samples per shaded sample: 4 more GPU bytes per voxel (counted in
  /// the budget), and 8-bit directions.
  bool precomputedGradients = false;
  /// A CPU cache of decoded bricks (brickstore::BrickCache) between the store
  /// and the GPU, of this many bytes; 0: none (bricks are read and decoded on
  /// the render thread when a frame wants them). With a cache, the bricks a
  /// frame wants but does not upload are requested from `loaderThreads`
  /// loader threads by priority, so that later frames find them decoded.
  std::uint64_t cpuCacheBytes = 0;
  int loaderThreads = 2;
  /// With a CPU cache: true, a frame loads what it wants within
  /// uploadBytesPerFrame, waiting for reads; false, it uploads only bricks the
  /// loaders have already decoded and never waits for the disk (except for the
  /// root when nothing at all is resident): the nearest resident ancestor
  /// stands in and completeness reports the rest.
  bool waitForBricks = true;
};

struct RenderSettings {
  int width = 256, height = 256;
  RenderMode mode = RenderMode::kDvr;
  double lodTolerancePx = 1.0;  ///< see SelectionSettings
  double errorBudget = 0.0;     ///< see SelectionSettings (negative: ignore stored errors)
  /// Ray step as a fraction of the sampled brick's voxel size (level L: 2^L
  /// level-0 voxels of the smallest spacing); ch. 20 asks for at most 0.5.
  double stepFactor = 0.5;
  /// Early ray termination once accumulated opacity reaches this (>= 1: off).
  /// The default leaves at most 0.2% of a pixel's colour out: below one step
  /// of 8-bit output.
  double ertThreshold = 0.998;
  /// Empty-space culling and skipping: whole nodes and sub-blocks of bricks
  /// whose value range is invisible (DVR; iso: below the iso value; MIP always
  /// samples everything).
  bool emptySpaceSkipping = true;
  /// DVR: Blinn-Phong shading with on-the-fly gradients. Iso always shades.
  bool shading = false;
  Lighting lighting{};
  /// Iso mode: the iso value in store units; NaN: resolveIsoValue's default.
  double isoValue = std::numeric_limits<double>::quiet_NaN();
};

/// What one frame did; every field is for this frame alone unless it says so.
struct FrameStats {
  std::uint64_t frame = 0;
  double ms = 0;                                   ///< wall time of render(), read-back included
  std::vector<std::uint32_t> bricksDrawnPerLevel;  ///< by the level actually sampled
  std::uint32_t bricksDrawn = 0;
  std::uint32_t bricksWanted = 0;    ///< non-empty nodes the selection chose
  std::uint32_t bricksResident = 0;  ///< of those, resident when drawn
  std::uint32_t emptyNodes = 0;      ///< nodes skipped whole as empty
  double completeness = 1;           ///< bricksResident / bricksWanted (1 when none wanted)
  std::uint64_t bytesUploaded = 0, uploads = 0, hits = 0, misses = 0, evictions = 0;
  std::uint64_t residentSlots = 0, slotCount = 0;
  double cacheHitRate = 1;            ///< hits / (hits + misses) of the wanted bricks
  std::uint32_t loadErrors = 0;       ///< bricks that failed to read or decode this frame
  std::uint64_t totalLoadErrors = 0;  ///< since construction (failed bricks are not retried)
  std::uint32_t holes = 0;  ///< wanted nodes with no resident brick at any level (root unreadable)
  std::uint32_t requested = 0;  ///< bricks handed to the CPU cache's loaders (0 without one)
  double uploadMs = 0;          ///< of ms: time in texture uploads (PBO copies included)
  std::uint64_t rays = 0, samples = 0;  ///< rays that hit the volume, samples they took
  double samplesPerRay = 0;
  bool budgetLimited = false;  ///< the selection was capped by the GPU cache's capacity

  /// One line: "frame 3: 12.3 ms, drawn L0 40 L1 2, uploaded 1.2 MiB, hit rate 0.95, ...".
  std::string toString() const;
};

struct Frame {
  Image image;
  FrameStats stats;
};

/// Renders one store with one GL context. Construct and use on the context's
/// thread; not thread-safe. The store and codecs must outlive the renderer.
class Renderer {
 public:
  /// Allocates the atlas and compiles the shaders. Throws Error(kInvalidArgument)
  /// for a budget below one brick, Error(kShaderCompile) with the shader's name
  /// and the driver log.
  Renderer(GlContext& context, std::shared_ptr<const brickstore::Store> store,
           const codec::CodecRegistry& codecs, const RendererOptions& options = {});
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  /// Renders one frame. Throws Error(kBadCamera) for an invalid camera and
  /// Error(kInvalidArgument) for bad settings; a brick that fails to load is not
  /// an exception (FrameStats::loadErrors; its ancestor is drawn instead).
  Frame render(const Camera& camera, const TransferFunction& tf, const RenderSettings& settings);

  const PageTable& pageTable() const;
  std::uint32_t slotCount() const;
  /// Bytes of the brick atlas texture (<= RendererOptions::gpuBudgetBytes).
  std::uint64_t atlasBytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::render
