// What a WebSocket session and the render thread share: each view's wanted
// state (latest wins: a newer message overwrites it and bumps its version),
// the session's transfer function, mode and quality, and the flow-control
// count of frames in flight. One mutex guards it; neither side holds it while
// rendering, encoding or writing.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <volstream/protocol/messages.h>
#include <volstream/render/camera.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/transfer_function.h>

namespace volstream::server {

using Clock = std::chrono::steady_clock;

/// PROTOCOL.md `quality`, with its defaults.
struct Quality {
  double lodTolerance = 1.0;
  double step = 0.5;
  double ert = 0.998;
  int jpegQuality = 85;
  int interactionQuality = 60;
  double interactionScale = 0.5;
  double interactionLod = 4.0;
  int stillMs = 170;
  bool lossless = true;
  int interactionBudgetMs = 40;
  int accumulate = 8;
  bool preintegration = true;
};

/// One view's wanted state.
struct ViewRequest {
  bool enabled = false;
  render::Camera camera;  ///< the 3D view's; slice views derive theirs
  int width = 512, height = 512;
  double slicePosition = 0.5;
  std::uint64_t version = 0;    ///< bumped by every change that affects this view
  std::uint32_t requestId = 0;  ///< id of the newest message that changed it
  Clock::time_point changedAt{};
  Clock::time_point previousChangeAt{};  ///< of the change before: "in motion" when close

  /// A change by message `id` arriving at `now`.
  void touch(std::uint32_t id, Clock::time_point now) {
    ++version;
    requestId = id;
    previousChangeAt = changedAt;
    changedAt = now;
  }
};

/// A frame ready to send: header + payload, frame_id still 0 (the session
/// numbers frames in the order it sends them).
struct OutgoingFrame {
  std::vector<std::uint8_t> bytes;
  protocol::ViewKind view = protocol::ViewKind::k3d;
  std::uint64_t sequence = 0;  ///< render order within the view (older ones are dropped)
};

struct SessionChannel {
  explicit SessionChannel(std::uint32_t sessionId) : id(sessionId) {}

  const std::uint32_t id;
  /// Set once by the session before the channel is attached; thread-safe
  /// (they post to the session's strand).
  std::function<void(OutgoingFrame)> deliverFrame;
  std::function<void(protocol::Errc, std::string)> deliverError;

  std::mutex mutex;
  // ---- guarded by mutex ----
  int dataset = -1;                     ///< index into the catalog; -1: none open
  std::uint64_t datasetGeneration = 0;  ///< bumped by every open
  std::array<ViewRequest, protocol::kViewCount> views;
  std::shared_ptr<const render::TransferFunction> tf;
  render::RenderMode mode = render::RenderMode::kDvr;
  double iso = std::numeric_limits<double>::quiet_NaN();
  bool shading = false;
  Quality quality;
  int framesInFlight = 0;  ///< handed to encoding, queued or sent, and not acknowledged
  bool closed = false;     ///< the session ended; the render thread drops it

  /// Marks every view changed by message `requestId` (mutex held).
  void touchAllLocked(std::uint32_t requestId, Clock::time_point now) {
    for (ViewRequest& v : views) v.touch(requestId, now);
  }
};

}  // namespace volstream::server
