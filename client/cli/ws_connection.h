// One WebSocket connection to a volstream server, driven from one thread:
// writes are queued (one in flight at a time), reads wait with a deadline.
// Beast stays inside ws_connection.cpp (pimpl), so nothing else compiles it.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include <volstream/protocol/messages.h>

#include "server_url.h"

namespace volstream::client {

using Clock = std::chrono::steady_clock;

/// A binary frame as received: its validated header and the encoded image.
struct ReceivedFrame {
  protocol::FrameHeader header;
  std::vector<std::uint8_t> payload;
  Clock::time_point receivedAt;
};

using Incoming = std::variant<protocol::ServerMessage, ReceivedFrame>;

class WsConnection {
 public:
  /// Resolves, connects and performs the WebSocket handshake, all before
  /// `deadline`. Throws ClientError.
  WsConnection(const ServerAddress& address, Clock::time_point deadline);
  ~WsConnection();
  WsConnection(const WsConnection&) = delete;
  WsConnection& operator=(const WsConnection&) = delete;

  /// Queues one text message; it is written while later calls run.
  void send(std::string text);
  /// The next message or frame, or nullopt when `deadline` passes first (the
  /// read stays pending for the next call). Throws ClientError when the
  /// connection fails or closes, or the server sends something malformed.
  std::optional<Incoming> receive(Clock::time_point deadline);
  /// Writes what is queued and closes with 1000 (normal), until `deadline`;
  /// errors are ignored (the session is over anyway).
  void close(Clock::time_point deadline) noexcept;

  /// Bytes of binary messages received so far.
  std::uint64_t binaryBytesReceived() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::client
