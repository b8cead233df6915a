#include <volstream/render/renderer.h>

namespace volstream::render {

GpuCacheOptions RendererOptions::cacheOptions() const {
  GpuCacheOptions o;
  o.gpuBudgetBytes = gpuBudgetBytes;
  o.uploadBytesPerFrame = uploadBytesPerFrame;
  o.pboUploads = pboUploads;
  o.halfFloatAtlas = halfFloatAtlas;
  o.precomputedGradients = precomputedGradients;
  o.cpuCacheBytes = cpuCacheBytes;
  o.loaderThreads = loaderThreads;
  o.gpuVqDecode = gpuVqDecode;
  o.vqPoolFraction = vqPoolFraction;
  o.growAtlas = growAtlas;
  return o;
}

FrameRendererOptions RendererOptions::frameOptions() const {
  FrameRendererOptions o;
  o.caster = caster;
  o.waitForBricks = waitForBricks;
  return o;
}

Renderer::Renderer(GlContext& context, std::shared_ptr<const brickstore::Store> store,
                   const codec::CodecRegistry& codecs, const RendererOptions& options)
    : cache_(context, codecs, options.cacheOptions()) {
  store_ = cache_.addStore(std::move(store));
  view_ = std::make_unique<FrameRenderer>(cache_, store_, options.frameOptions());
}

Renderer::~Renderer() {
  view_.reset();  // before the cache it draws through
}

Frame Renderer::render(const Camera& camera, const TransferFunction& tf,
                       const RenderSettings& settings) {
  return view_->render(camera, tf, settings);
}

const PageTable& Renderer::pageTable() const {
  return cache_.pageTable(store_);
}

std::uint32_t Renderer::slotCount() const {
  return cache_.slotCount(store_);
}

std::uint64_t Renderer::atlasBytes() const {
  return cache_.atlasBytes();
}

}  // namespace volstream::render
