// The out-of-core GPU renderer of one store and one view: a thin owner of one
// GpuBrickCache (gpu_brick_cache.h: atlas, page table, uploads, loaders) and
// one FrameRenderer (frame_renderer.h: select, page, classify, cast, read
// back), for the command line and tests. A server shares one cache between the
// frame renderers of many views instead.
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
#include <volstream/render/frame_renderer.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/gpu_brick_cache.h>
#include <volstream/render/image.h>
#include <volstream/render/page_table.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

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
  /// Deferred filtering of VQ bricks: GpuCacheOptions::gpuVqDecode (nullopt:
  /// on for u8/u16/i16 vq stores) and the compressed pool's budget share.
  std::optional<bool> gpuVqDecode;
  double vqPoolFraction = GpuCacheOptions{}.vqPoolFraction;
  /// GpuCacheOptions::growAtlas.
  bool growAtlas = GpuCacheOptions{}.growAtlas;

  /// The two halves these options configure.
  GpuCacheOptions cacheOptions() const;
  FrameRendererOptions frameOptions() const;
};

/// Renders one store with one GL context: one GpuBrickCache holding only this
/// store and one FrameRenderer. Construct and use on the context's thread; not
/// thread-safe. The store and codecs must outlive the renderer.
class Renderer {
 public:
  /// Allocates the atlas and compiles the shaders. Throws Error(kInvalidArgument)
  /// for a budget below one brick, Error(kOverLimit) for a GPU or upload budget
  /// over the GPU's memory (GlLimits::gpuMemoryBytes), Error(kShaderCompile)
  /// with the shader's name and the driver log. An atlas the GL cannot hold in
  /// one texture is halved until it can (a warning is logged).
  Renderer(GlContext& context, std::shared_ptr<const brickstore::Store> store,
           const codec::CodecRegistry& codecs, const RendererOptions& options = {});
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  /// Renders one frame. Throws Error(kBadCamera) for an invalid camera,
  /// Error(kInvalidArgument) for bad settings and Error(kOverLimit) for an image
  /// over the GL's limits or the memory left (before allocating anything); a brick that fails to
  /// load is not an exception (FrameStats::loadErrors; its ancestor is drawn instead).
  Frame render(const Camera& camera, const TransferFunction& tf, const RenderSettings& settings);

  const PageTable& pageTable() const;
  std::uint32_t slotCount() const;
  /// Bytes of the brick atlas texture (<= RendererOptions::gpuBudgetBytes).
  std::uint64_t atlasBytes() const;
  GpuBrickCache& cache() { return cache_; }
  FrameRenderer& frameRenderer() { return *view_; }

 private:
  GpuBrickCache cache_;
  StoreId store_ = 0;
  std::unique_ptr<FrameRenderer> view_;
};

}  // namespace volstream::render
