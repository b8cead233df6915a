// A viewer session over one connection (PROTOCOL.md "Session"): hello, list,
// open, view messages with increasing ids, and frames, each acknowledged as
// soon as it arrives (flow control). Every wait has the session's timeout.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <volstream/protocol/messages.h>

#include "server_url.h"
#include "ws_connection.h"

namespace volstream::client {

class ViewerSession {
 public:
  /// Connects (within `timeout`); no message is sent yet.
  ViewerSession(const ServerAddress& address, std::chrono::milliseconds timeout);

  /// hello -> welcome. Throws ServerError (unauthorized, unsupported_version).
  protocol::Welcome hello(const std::string& token);
  /// list -> datasets.
  std::vector<protocol::DatasetInfo> list();
  /// open -> opened; frames of the default view follow (request_id = the
  /// returned opened's message id, see lastId()).
  protocol::Opened open(const std::string& dataset);

  /// Sends a message with the next id and returns the id; the send time is
  /// kept (sentAt) for latencies.
  std::uint32_t send(protocol::ClientBody body);
  std::uint32_t lastId() const { return nextId_ - 1; }
  Clock::time_point sentAt(std::uint32_t id) const;

  /// The next frame (already acknowledged), or nullopt at `deadline`. Other
  /// server messages are skipped; `error` throws ServerError, `bye` throws.
  std::optional<ReceivedFrame> nextFrame(Clock::time_point deadline);
  /// Frames until the final frame answering `id` (request_id == id, kind
  /// final), which it returns; `onFrame` sees every frame on the way. Throws
  /// ClientError after the session timeout.
  ReceivedFrame waitFinal(std::uint32_t id,
                          const std::function<void(const ReceivedFrame&)>& onFrame = {});

  std::chrono::milliseconds timeout() const { return timeout_; }
  std::uint64_t framesReceived() const { return framesReceived_; }
  /// Closes normally (best effort).
  void close();

 private:
  protocol::ServerMessage waitReply(std::uint32_t id, std::size_t bodyIndex, const char* what);
  void handleServerMessage(const protocol::ServerMessage& message);

  std::chrono::milliseconds timeout_;
  std::unique_ptr<WsConnection> connection_;
  std::uint32_t nextId_ = 1;
  std::map<std::uint32_t, Clock::time_point> sentAt_;
  std::uint64_t framesReceived_ = 0;
};

/// Milliseconds between two time points.
inline double millisecondsBetween(Clock::time_point from, Clock::time_point to) {
  return std::chrono::duration<double, std::milli>(to - from).count();
}

}  // namespace volstream::client
