// The render thread (DESIGN.md "Serving model"): it owns the EGL context, the
// GPU brick cache every session shares and one FrameRenderer per session view,
// and decides which frame to draw next — round robin between sessions with
// work and credit, latest state wins, interaction -> refinement -> final
// (PROTOCOL.md "Which frames the server sends"). Frames go to a small encoder
// pool and from there to the session.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>

#include <volstream/codec/codec.h>
#include <volstream/render/transfer_function.h>
#include <volstream/server/server.h>

#include "dataset_catalog.h"
#include "session_channel.h"

namespace volstream::server {

/// Counters the `stats` reply reports; a consistent snapshot.
struct RenderCounters {
  std::uint64_t framesRendered = 0, sessions = 0, renderQueue = 0;
  std::uint64_t slots = 0, resident = 0, hits = 0, misses = 0, uploads = 0, evictions = 0,
                atlasBytes = 0, cpuHits = 0, cpuMisses = 0, cpuResidentBytes = 0;
};

class RenderService {
 public:
  /// Starts the render thread, which creates the GL context and registers
  /// every store; throws (on this thread) what that start-up threw.
  RenderService(const ServerConfig& config, const DatasetCatalog& catalog,
                const codec::CodecRegistry& codecs);
  /// stop() and join.
  ~RenderService();
  RenderService(const RenderService&) = delete;
  RenderService& operator=(const RenderService&) = delete;

  /// A new session's channel (its deliver callbacks set). Thread-safe.
  void attach(std::shared_ptr<SessionChannel> channel);
  /// Something a session wants changed (state, ack, close). Thread-safe.
  void wake();
  /// Stops rendering and joins the render thread and the encoders; frames
  /// not yet delivered are dropped. Thread-safe, idempotent.
  void stop();

  RenderCounters counters() const;
  /// "llvmpipe (LLVM 15.0.6, 256 bits)".
  std::string glRenderer() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::server
