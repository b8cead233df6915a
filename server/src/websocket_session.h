// One viewer's WebSocket (PROTOCOL.md "Session"): validates every message,
// applies it to the session's channel for the render thread, and writes
// replies and frames — one write in flight, frames numbered as they are sent,
// flow control by acknowledgement. Runs on its own strand; no handler lets an
// exception escape, and nothing it does touches GL.
#pragma once

#include <array>
#include <deque>
#include <memory>
#include <string>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include "server_context.h"
#include "session_channel.h"

namespace volstream::server {

class WebSocketSession : public std::enable_shared_from_this<WebSocketSession> {
 public:
  WebSocketSession(boost::asio::ip::tcp::socket&& socket, std::shared_ptr<ServerContext> context);
  ~WebSocketSession();

  /// Accepts the upgrade request and starts reading.
  void run(boost::beast::http::request<boost::beast::http::empty_body> request);
  /// From any thread: "bye shutdown" and a going-away close.
  void shutdown();

 private:
  enum class State { kConnected, kReady, kViewing };
  struct Outgoing {
    std::string text;                 // a text message, or
    std::vector<std::uint8_t> frame;  // a binary frame (frame_id patched when sent)
    bool binary = false;
    protocol::ViewKind view = protocol::ViewKind::k3d;
  };

  void onAccept(boost::beast::error_code ec);
  void read();
  void onRead(boost::beast::error_code ec);
  void handle(std::string_view text);
  void dispatch(const protocol::ClientMessage& message);

  void reply(const protocol::ClientMessage& request, protocol::ServerBody body);
  void sendError(protocol::Errc code, const std::string& message,
                 std::optional<std::uint32_t> id = {});
  void sendText(std::string text);
  /// bye, then a close with `code` once the queue has drained.
  void closeWith(std::string reason, boost::beast::websocket::close_code code);
  void queueFrame(OutgoingFrame frame);
  void write();
  void onWrite(boost::beast::error_code ec);
  void end();
  void armIdleTimer();

  void releaseCredits(int frames);
  std::shared_ptr<const render::TransferFunction> resolveTf(const protocol::TfMsg& tf) const;

  boost::beast::websocket::stream<boost::beast::tcp_stream> ws_;
  boost::beast::flat_buffer buffer_;
  std::shared_ptr<ServerContext> context_;
  std::shared_ptr<SessionChannel> channel_;
  boost::asio::steady_timer handshakeTimer_, idleTimer_;
  State state_ = State::kConnected;

  std::deque<Outgoing> queue_;
  bool writing_ = false;
  bool reading_ = false;
  bool ended_ = false;
  std::optional<boost::beast::websocket::close_code> closeAfterWrites_;
  std::size_t queuedTextBytes_ = 0;

  std::uint32_t lastSentFrame_ = 0, lastAckedFrame_ = 0;
  std::array<std::uint64_t, protocol::kViewCount> lastSequence_{};
  std::uint64_t framesSent_ = 0, bytesSent_ = 0, framesDropped_ = 0;
  bool registered_ = false;
};

}  // namespace volstream::server
