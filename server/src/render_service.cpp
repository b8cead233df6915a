#include "render_service.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <future>
#include <optional>
#include <thread>

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <boost/asio/post.hpp>
#include <boost/asio/thread_pool.hpp>

#include <volstream/render/errc.h>
#include <volstream/render/frame_renderer.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/gpu_brick_cache.h>

#include "frame_encoder.h"

namespace volstream::server {

using protocol::FrameKind;
using protocol::ViewKind;

namespace {

// Frames submitted to the GPU before the oldest is collected: while the GPU
// draws one, the render thread selects and pages the next (another view).
constexpr std::size_t kPipelineDepth = 2;

// The orthographic camera of a slice view: looking at the plane through the
// volume at `position` (0..1 along the view's axis), the plane filling the view.
render::Camera sliceCamera(const render::Box3& box, ViewKind view, double position) {
  const render::Vec3 c = box.centre(), e = box.extent();
  const double p = std::clamp(position, 0.0, 1.0);
  const double distance = render::length(e) + 1.0;
  render::Camera cam;
  cam.projection = render::Projection::kOrthographic;
  switch (view) {
    case ViewKind::kAxial:  // the plane z = const, seen from +z, y up
      cam.target = {c.x, c.y, box.lo.z + p * e.z};
      cam.eye = cam.target + render::Vec3{0, 0, distance};
      cam.up = {0, 1, 0};
      cam.orthoHeight = std::max(e.x, e.y);
      break;
    case ViewKind::kCoronal:  // y = const, seen from -y, z up
      cam.target = {c.x, box.lo.y + p * e.y, c.z};
      cam.eye = cam.target - render::Vec3{0, distance, 0};
      cam.up = {0, 0, 1};
      cam.orthoHeight = std::max(e.x, e.z);
      break;
    case ViewKind::kSagittal:  // x = const, seen from +x, z up
    default:
      cam.target = {box.lo.x + p * e.x, c.y, c.z};
      cam.eye = cam.target + render::Vec3{distance, 0, 0};
      cam.up = {0, 0, 1};
      cam.orthoHeight = std::max(e.y, e.z);
      break;
  }
  return cam;
}

}  // namespace

struct RenderService::Impl {
  const ServerConfig& config;
  const DatasetCatalog& catalog;
  const codec::CodecRegistry& codecs;
  boost::asio::thread_pool encoders;

  std::mutex mutex;  // guards the members up to `incoming`
  std::condition_variable wakeUp;
  bool stopping = false;
  bool woken = false;
  std::vector<std::shared_ptr<SessionChannel>> incoming;

  mutable std::mutex countersMutex;
  RenderCounters snapshot;
  std::string rendererName;
  std::thread thread;

  // ---- render thread only ----
  std::unique_ptr<render::GlContext> context;
  std::unique_ptr<render::GpuBrickCache> cache;
  std::vector<render::StoreId> storeIds;  // by catalog index
  std::uint64_t framesRendered = 0;

  enum class Phase {
    kIdle,        // the last frame of this state was final
    kRefine,      // incomplete: refine as bricks arrive
    kAwaitFinal,  // complete; the final frame waits for still_ms
    kAccumulate,  // complete and still: quality.accumulate frames in all are averaged, the
                  // converged one and jittered ones (jitterFrame 1, 2, ...)
  };
  struct ViewSlot {
    std::unique_ptr<render::FrameRenderer> renderer;
    std::uint64_t generation = 0;       // the channel's datasetGeneration it renders
    std::uint64_t renderedVersion = 0;  // version of the newest frame submitted
    Phase phase = Phase::kIdle;
    bool lastWasInteraction = false;
    double lastFullMs = -1;  // render time of its last full-quality frame; < 0: none yet
    bool busy = false;       // a frame of it is in the pipeline
    // The last complete full-quality frame: the final frame re-encodes it.
    std::shared_ptr<const std::vector<std::uint8_t>> lastComplete;
    int lastWidth = 0, lastHeight = 0;
    render::FrameStats lastStats;
    std::uint32_t lastRequestId = 0;
    Clock::time_point lastChangedAt{};
    // The mean of this state's complete frames (the converged one, then the
    // jittered ones), RGBA8.
    render::FrameAccumulator accumulated;
  };
  struct SessionSlot {
    std::shared_ptr<SessionChannel> channel;
    std::array<ViewSlot, protocol::kViewCount> views;
    // Render order of each view's frames, kept across dataset changes (the
    // session drops a frame older than one it already has).
    std::array<std::uint64_t, protocol::kViewCount> sequences{};
    int nextView = 0;
  };
  // unique_ptr: jobs in the pipeline point at their slot across adoptions.
  std::vector<std::unique_ptr<SessionSlot>> sessions;
  std::size_t nextSession = 0;

  struct Job {
    SessionSlot* session = nullptr;
    int view = 0;
    FrameKind kind = FrameKind::kRefinement;
    bool stateChanged = false;
    bool accumulate = false;  // a jittered frame of a complete, still state
    render::Camera camera;
    render::RenderSettings settings;
    std::shared_ptr<const render::TransferFunction> tf;
    Quality quality;
    std::uint64_t version = 0;
    std::uint32_t requestId = 0;
    Clock::time_point changedAt{};
    int dataset = -1;
  };
  std::deque<Job> pipeline;

  Impl(const ServerConfig& c, const DatasetCatalog& cat, const codec::CodecRegistry& co)
      : config(c), catalog(cat), codecs(co), encoders(std::size_t(std::max(1, c.encoderThreads))) {}

  void wake() {
    {
      std::lock_guard lock(mutex);
      woken = true;
    }
    wakeUp.notify_one();
  }

  // ---- start-up and teardown (render thread) ----

  void startUp() {
    const auto platform = render::parseEglPlatform(config.eglPlatform);
    if (!platform)
      throw std::runtime_error(fmt::format(
          "--egl-platform '{}': expected auto, surfaceless or device", config.eglPlatform));
    context = std::make_unique<render::GlContext>(render::GlContextOptions{*platform, -1, false});
    render::GpuCacheOptions options;
    options.gpuBudgetBytes = config.gpuBudgetBytes;
    options.cpuCacheBytes = config.cpuCacheBytes;
    options.uploadBytesPerFrame = config.uploadBytesPerFrame;
    options.loaderThreads = config.loaderThreads;
    cache = std::make_unique<render::GpuBrickCache>(*context, codecs, options);
    // Set before any store: a loader that finished a brick wakes this thread.
    cache->setBrickArrivedCallback([this] { wake(); });
    for (const Dataset& d : catalog.datasets()) storeIds.push_back(cache->addStore(d.store));
    std::lock_guard lock(countersMutex);
    rendererName = context->renderer();
  }

  void teardown() {
    pipeline.clear();
    sessions.clear();  // FrameRenderers go before their cache, on the GL thread
    cache.reset();
    context.reset();
  }

  // ---- choosing the next frame ----

  void adoptNewSessions() {
    std::lock_guard lock(mutex);
    for (auto& channel : incoming)
      sessions.push_back(std::make_unique<SessionSlot>(SessionSlot{std::move(channel), {}, {}, 0}));
    incoming.clear();
  }

  void dropClosedSessions() {
    for (std::size_t s = 0; s < sessions.size();) {
      bool closed;
      {
        std::lock_guard lock(sessions[s]->channel->mutex);
        closed = sessions[s]->channel->closed;
      }
      bool busy = false;
      for (const ViewSlot& v : sessions[s]->views) busy = busy || v.busy;
      if (closed && !busy) {
        for (ViewSlot& v : sessions[s]->views)
          if (v.renderer) v.renderer->cancelLoads();
        sessions.erase(sessions.begin() + std::ptrdiff_t(s));
        if (nextSession > s) --nextSession;
      } else {
        ++s;
      }
    }
  }

  // The next view of `slot` that needs a frame, as a job (its credit taken),
  // or nullopt; `deadline` learns when a final frame becomes due.
  std::optional<Job> pickView(SessionSlot& slot, Clock::time_point now,
                              Clock::time_point& deadline) {
    SessionChannel& ch = *slot.channel;
    std::lock_guard lock(ch.mutex);
    if (ch.closed) return std::nullopt;
    if (ch.dataset < 0) {
      // The dataset was closed: its views' pending loads go, and their
      // renderers with them.
      for (ViewSlot& vs : slot.views)
        if (vs.renderer && !vs.busy) {
          vs.renderer->cancelLoads();
          vs = ViewSlot{};
        }
      return std::nullopt;
    }
    if (ch.framesInFlight >= config.maxFramesInFlight) return std::nullopt;
    for (int n = 0; n < protocol::kViewCount; ++n) {
      const int v = (slot.nextView + n) % protocol::kViewCount;
      const ViewRequest& req = ch.views[std::size_t(v)];
      ViewSlot& vs = slot.views[std::size_t(v)];
      if (!req.enabled || vs.busy) continue;
      if (vs.generation != ch.datasetGeneration) {
        if (vs.renderer) vs.renderer->cancelLoads();
        vs = ViewSlot{};
        vs.generation = ch.datasetGeneration;
      }
      Job job;
      const bool changed = req.version != vs.renderedVersion;
      if (changed) {
        // A reduced frame first only while the view is in motion (this change
        // came within still_ms of the one before, as while dragging) and a
        // full frame would be slow (its last one took longer than the budget):
        // a single change, a GPU or a small image get full frames at once. A
        // view's very first frame is reduced: something to show while it opens.
        const bool reduced = ch.quality.interactionScale < 1.0 || ch.quality.interactionLod > 1.0;
        const bool firstFrame = vs.lastFullMs < 0;
        const bool slow = vs.lastFullMs > ch.quality.interactionBudgetMs;
        const bool moving =
            req.changedAt - req.previousChangeAt < std::chrono::milliseconds(ch.quality.stillMs);
        job.kind = reduced && (firstFrame || (slow && moving)) ? FrameKind::kInteraction
                                                               : FrameKind::kRefinement;
      } else if (vs.phase == Phase::kRefine &&
                 (vs.lastWasInteraction || (vs.renderer && vs.renderer->canRefine()))) {
        job.kind = FrameKind::kRefinement;
      } else if (vs.phase == Phase::kAwaitFinal) {
        const auto due = req.changedAt + std::chrono::milliseconds(ch.quality.stillMs);
        if (now < due) {
          deadline = std::min(deadline, due);
          continue;
        }
        // (Jitter changes nothing in a slice view: one sample per pixel.)
        if (ViewKind(v) == ViewKind::k3d && ch.mode != render::RenderMode::kSlice &&
            vs.accumulated.count() < ch.quality.accumulate) {
          vs.phase = Phase::kAccumulate;
          job.kind = FrameKind::kRefinement;
          job.accumulate = true;
        } else {
          job.kind = FrameKind::kFinal;
        }
      } else if (vs.phase == Phase::kAccumulate) {
        job.kind = FrameKind::kRefinement;
        job.accumulate = true;
      } else {
        continue;
      }
      job.session = &slot;
      job.view = v;
      job.stateChanged = changed;
      job.dataset = ch.dataset;
      job.tf = ch.tf;
      job.quality = ch.quality;
      job.version = req.version;
      job.requestId = req.requestId;
      job.changedAt = req.changedAt;
      const ViewKind kind = ViewKind(v);
      const Dataset& dataset = catalog.datasets()[std::size_t(ch.dataset)];
      job.camera = kind == ViewKind::k3d ? req.camera
                                         : sliceCamera(render::worldBox(dataset.store->header()),
                                                       kind, req.slicePosition);
      render::RenderSettings& s = job.settings;
      s.width = req.width;
      s.height = req.height;
      s.mode = kind == ViewKind::k3d ? ch.mode : render::RenderMode::kSlice;
      s.lodTolerancePx = ch.quality.lodTolerance;
      s.stepFactor = ch.quality.step;
      s.ertThreshold = ch.quality.ert;
      s.shading = ch.shading;
      s.preintegration = ch.quality.preintegration;
      s.isoValue = ch.iso;
      if (job.accumulate) {
        s.jitter = true;
        s.jitterFrame = std::uint32_t(vs.accumulated.count());
      }
      if (job.kind == FrameKind::kInteraction) {
        const double scale = ch.quality.interactionScale;
        s.width = std::max(16, int(std::lround(req.width * scale)));
        s.height = std::max(16, int(std::lround(req.height * scale)));
        // Voxels project to `scale` times fewer pixels at the reduced size, so
        // the tolerance scales too, then by the interaction factor.
        s.lodTolerancePx =
            std::max(ch.quality.lodTolerance, 0.25) * scale * ch.quality.interactionLod;
      }
      ++ch.framesInFlight;  // the credit this frame takes; returned if it sends nothing
      slot.nextView = (v + 1) % protocol::kViewCount;
      return job;
    }
    return std::nullopt;
  }

  std::optional<Job> pickJob(Clock::time_point& deadline) {
    const auto now = Clock::now();
    for (std::size_t n = 0; n < sessions.size(); ++n) {
      const std::size_t s = (nextSession + n) % sessions.size();
      if (auto job = pickView(*sessions[s], now, deadline)) {
        nextSession = (s + 1) % sessions.size();
        return job;
      }
    }
    return std::nullopt;
  }

  // ---- running a frame ----

  void releaseCredit(SessionChannel& channel) {
    std::lock_guard lock(channel.mutex);
    --channel.framesInFlight;
  }

  // Starts a render job on the GPU (kept in `pipeline`); a final job needs no
  // GPU and is encoded at once.
  void start(Job job) {
    ViewSlot& vs = job.session->views[std::size_t(job.view)];
    SessionChannel& channel = *job.session->channel;
    if (job.kind == FrameKind::kFinal) {
      vs.phase = Phase::kIdle;
      encode(job, vs.lastComplete, vs.lastWidth, vs.lastHeight, vs.lastStats);
      return;
    }
    try {
      if (!vs.renderer) {
        render::FrameRendererOptions options;
        options.waitForBricks = config.cpuCacheBytes == 0;
        vs.renderer = std::make_unique<render::FrameRenderer>(
            *cache, storeIds[std::size_t(job.dataset)], options);
      }
      // Loads only the replaced state wanted leave the queue (this frame's
      // own requests replace them).
      if (job.stateChanged) vs.renderer->cancelLoads();
      vs.renderedVersion = job.version;
      vs.renderer->submit(job.camera, *job.tf, job.settings);
    } catch (const std::exception& e) {
      // A state the renderer rejects (e.g. iso mode with a transparent TF): the
      // session is told, and this state is not retried.
      vs.renderedVersion = job.version;
      vs.phase = Phase::kIdle;
      releaseCredit(channel);
      channel.deliverError(protocol::Errc::kInternal,
                           fmt::format("cannot render {} view: {}",
                                       protocol::toString(ViewKind(job.view)), e.what()));
      return;
    }
    vs.busy = true;
    pipeline.push_back(std::move(job));
  }

  // Collects the oldest frame in the pipeline and hands it to the encoders.
  void finishOldest() {
    Job job = std::move(pipeline.front());
    pipeline.pop_front();
    ViewSlot& vs = job.session->views[std::size_t(job.view)];
    vs.busy = false;
    std::optional<render::Frame8> frame;
    try {
      frame = vs.renderer->collect(/*wait=*/true);
    } catch (const std::exception& e) {
      spdlog::warn("session {}: read-back failed: {}", job.session->channel->id, e.what());
    }
    if (!frame) {
      releaseCredit(*job.session->channel);
      return;
    }
    ++framesRendered;
    const render::FrameStats& stats = frame->stats;
    // Nothing more will come when every wanted brick is drawn, or when the
    // missing ones are not on their way (unreadable, or over the GPU budget).
    const bool converged = stats.completeness >= 1.0 || stats.pendingBricks == 0;
    if (job.kind != FrameKind::kInteraction) {
      // Complete frames of this state are averaged: the converged one starts
      // the mean, jittered ones of a still view add to it.
      const bool complete = stats.completeness >= 1.0;
      if (!job.accumulate) vs.accumulated.reset();
      if (complete && (job.accumulate || converged)) {
        vs.accumulated.add(frame->rgba, frame->width, frame->height);
        if (vs.accumulated.count() > 1) frame->rgba = vs.accumulated.mean8();
      }
      if (job.accumulate && !complete) {
        // (Cannot happen for a complete state; defensive: start again.)
        vs.accumulated.reset();
      }
    }
    auto pixels = std::make_shared<const std::vector<std::uint8_t>>(std::move(frame->rgba));
    if (job.kind == FrameKind::kInteraction) {
      vs.phase = Phase::kRefine;
      vs.lastWasInteraction = true;
    } else if (job.accumulate) {
      vs.lastWasInteraction = false;
      vs.lastComplete = pixels;
      vs.lastStats = stats;
      if (vs.accumulated.count() >= job.quality.accumulate || vs.accumulated.count() == 0) {
        // The mean is done (or the state could not accumulate): it is the
        // final frame, the view being still.
        job.kind = FrameKind::kFinal;
        vs.phase = Phase::kIdle;
      } else {
        vs.phase = Phase::kAccumulate;
      }
    } else {
      vs.lastWasInteraction = false;
      vs.lastFullMs = stats.ms;
      if (converged) {
        vs.lastComplete = pixels;
        vs.lastWidth = frame->width;
        vs.lastHeight = frame->height;
        vs.lastStats = stats;
        vs.lastRequestId = job.requestId;
        vs.lastChangedAt = job.changedAt;
        const auto due = job.changedAt + std::chrono::milliseconds(job.quality.stillMs);
        const bool accumulates = ViewKind(job.view) == ViewKind::k3d &&
                                 job.settings.mode != render::RenderMode::kSlice &&
                                 vs.accumulated.count() < job.quality.accumulate;
        if (Clock::now() >= due && !accumulates) {
          // Still already: the final frame is this one, losslessly.
          job.kind = FrameKind::kFinal;
          vs.phase = Phase::kIdle;
        } else {
          // Still already (due has passed): pickView starts accumulating.
          vs.phase = Phase::kAwaitFinal;
        }
      } else {
        vs.phase = Phase::kRefine;
      }
    }
    encode(job, pixels, frame->width, frame->height, stats);
    updateCounters();
  }

  void encode(const Job& job, std::shared_ptr<const std::vector<std::uint8_t>> pixels, int width,
              int height, const render::FrameStats& stats) {
    protocol::FrameHeader h;
    h.requestId = job.requestId;
    h.width = std::uint16_t(width);
    h.height = std::uint16_t(height);
    h.kind = job.kind;
    h.view = ViewKind(job.view);
    const bool lossless = job.kind == FrameKind::kFinal && job.quality.lossless;
    h.encoding = lossless ? protocol::Encoding::kPng : protocol::Encoding::kJpeg;
    h.lossless = lossless;
    h.complete = stats.completeness >= 1.0;
    h.completeness = float(stats.completeness);
    h.maxError = stats.maxStoredError;
    h.renderMs = float(stats.ms);
    h.cacheHitRate = float(stats.cacheHitRate);
    h.finestLevel = stats.finestLevelDrawn < 0 ? 0xFFFF : std::uint16_t(stats.finestLevelDrawn);
    h.coarsestLevel =
        stats.coarsestLevelDrawn < 0 ? 0xFFFF : std::uint16_t(stats.coarsestLevelDrawn);
    h.bricksDrawn = stats.bricksDrawn;
    const int quality = job.kind == FrameKind::kInteraction ? job.quality.interactionQuality
                                                            : job.quality.jpegQuality;
    const std::uint64_t sequence = ++job.session->sequences[std::size_t(job.view)];
    auto channel = job.session->channel;
    const Clock::time_point changedAt = job.changedAt;
    boost::asio::post(encoders, [this, channel, pixels, width, height, h, quality, lossless,
                                 sequence, changedAt]() mutable {
      thread_local FrameEncoder encoder;
      try {
        const auto start = Clock::now();
        const std::vector<std::uint8_t> payload =
            lossless ? encoder.png(*pixels, width, height)
                     : encoder.jpeg(*pixels, width, height, quality);
        const auto end = Clock::now();
        h.encodeMs = float(std::chrono::duration<double, std::milli>(end - start).count());
        h.serverMs = float(std::chrono::duration<double, std::milli>(end - changedAt).count());
        channel->deliverFrame(OutgoingFrame{protocol::encodeFrame(h, payload), h.view, sequence});
      } catch (const std::exception& e) {
        releaseCredit(*channel);
        channel->deliverError(protocol::Errc::kInternal,
                              fmt::format("cannot encode a frame: {}", e.what()));
        wake();
      }
    });
  }

  void updateCounters() {
    const render::GpuCacheCounters c = cache->counters();
    std::lock_guard lock(countersMutex);
    snapshot.framesRendered = framesRendered;
    snapshot.sessions = sessions.size();
    snapshot.renderQueue = pipeline.size();
    snapshot.slots = c.slotCount;
    snapshot.resident = c.residentSlots;
    snapshot.hits = c.hits;
    snapshot.misses = c.misses;
    snapshot.uploads = c.uploads;
    snapshot.evictions = c.evictions;
    snapshot.atlasBytes = c.atlasBytes;
    snapshot.cpuHits = c.cpu.hits;
    snapshot.cpuMisses = c.cpu.misses;
    snapshot.cpuResidentBytes = c.cpu.bytesResident;
  }

  void loop() {
    while (true) {
      try {
        if (!step()) break;
      } catch (const std::exception& e) {
        // Nothing a session asks for may stop the render thread: the frames in
        // the pipeline are dropped (their credits returned) and serving goes on.
        spdlog::error("render thread: {}", e.what());
        for (Job& job : pipeline) {
          job.session->views[std::size_t(job.view)].busy = false;
          releaseCredit(*job.session->channel);
        }
        pipeline.clear();
      }
    }
    teardown();
  }

  // One round: adopt and drop sessions, fill the pipeline, finish one frame or
  // wait for work. False when stopping.
  bool step() {
    {
      std::lock_guard lock(mutex);
      if (stopping) return false;
      woken = false;  // a wake from here on skips the wait below
    }
    adoptNewSessions();
    dropClosedSessions();
    Clock::time_point deadline = Clock::time_point::max();
    while (pipeline.size() < kPipelineDepth) {
      std::optional<Job> job = pickJob(deadline);
      if (!job) break;
      start(std::move(*job));
    }
    if (!pipeline.empty()) {
      finishOldest();
      return true;
    }
    std::unique_lock lock(mutex);
    const auto ready = [this] { return stopping || woken; };
    if (deadline == Clock::time_point::max())
      wakeUp.wait(lock, ready);
    else
      wakeUp.wait_until(lock, deadline, ready);
    return !stopping;
  }
};

RenderService::RenderService(const ServerConfig& config, const DatasetCatalog& catalog,
                             const codec::CodecRegistry& codecs)
    : impl_(std::make_unique<Impl>(config, catalog, codecs)) {
  std::promise<void> started;
  auto ready = started.get_future();
  impl_->thread = std::thread([this, &started] {
    try {
      impl_->startUp();
    } catch (...) {
      impl_->teardown();
      started.set_exception(std::current_exception());
      return;
    }
    started.set_value();
    impl_->loop();
  });
  try {
    ready.get();
  } catch (...) {
    impl_->thread.join();
    throw;
  }
}

RenderService::~RenderService() {
  stop();
}

void RenderService::attach(std::shared_ptr<SessionChannel> channel) {
  {
    std::lock_guard lock(impl_->mutex);
    impl_->incoming.push_back(std::move(channel));
  }
  wake();
}

void RenderService::wake() {
  impl_->wake();
}

void RenderService::stop() {
  {
    std::lock_guard lock(impl_->mutex);
    impl_->stopping = true;
  }
  impl_->wakeUp.notify_one();
  if (impl_->thread.joinable()) impl_->thread.join();
  impl_->encoders.join();
}

RenderCounters RenderService::counters() const {
  std::lock_guard lock(impl_->countersMutex);
  return impl_->snapshot;
}

std::string RenderService::glRenderer() const {
  std::lock_guard lock(impl_->countersMutex);
  return impl_->rendererName;
}

}  // namespace volstream::server
