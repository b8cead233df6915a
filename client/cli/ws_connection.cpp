#include "ws_connection.h"

#include <deque>
#include <span>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>

#include "client_error.h"

namespace volstream::client {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

namespace {
// Frames are at most 4096 x 4096 RGB: a PNG of that can exceed 48 MiB.
constexpr std::size_t kMaxIncomingBytes = 128 * 1024 * 1024;
}  // namespace

struct WsConnection::Impl {
  asio::io_context ioc;
  websocket::stream<beast::tcp_stream> ws{ioc};
  beast::flat_buffer buffer;
  std::deque<std::string> writes;
  bool writing = false;
  bool reading = false;
  std::optional<Incoming> arrived;
  beast::error_code failure;  ///< first read or write error
  std::string failureWhat;
  std::uint64_t binaryBytes = 0;
  std::string malformed;  ///< set when the server sent something invalid

  // Runs handlers until `done()` or the deadline; false on timeout.
  template <class Done>
  bool runUntil(Done done, Clock::time_point deadline) {
    while (!done()) {
      if (ioc.stopped()) ioc.restart();
      if (Clock::now() >= deadline) {
        ioc.poll();  // what is ready still runs: a late caller never starves the writes
        return done();
      }
      ioc.run_one_until(deadline);
    }
    return true;
  }

  void fail(beast::error_code ec, const char* what) {
    if (!failure) {
      failure = ec;
      failureWhat = what;
    }
  }

  void pumpWrites() {
    if (writing || writes.empty() || failure) return;
    writing = true;
    ws.text(true);
    ws.async_write(asio::buffer(writes.front()), [this](beast::error_code ec, std::size_t) {
      writing = false;
      writes.pop_front();
      if (ec) return fail(ec, "write");
      pumpWrites();
    });
  }

  void startRead() {
    if (reading || arrived || failure || !malformed.empty()) return;
    reading = true;
    ws.async_read(buffer, [this](beast::error_code ec, std::size_t) {
      reading = false;
      if (ec) return fail(ec, "read");
      const auto data = buffer.cdata();
      const auto* bytes = static_cast<const std::uint8_t*>(data.data());
      try {
        if (ws.got_text()) {
          const std::string_view text(reinterpret_cast<const char*>(bytes), data.size());
          arrived = protocol::parseServerMessage(text);
        } else {
          binaryBytes += data.size();
          ReceivedFrame f;
          std::size_t offset = 0;
          f.header = protocol::decodeFrame(std::span(bytes, data.size()), &offset);
          f.payload.assign(bytes + offset, bytes + data.size());
          f.receivedAt = Clock::now();
          arrived = std::move(f);
        }
      } catch (const protocol::ProtocolError& e) {
        // Reported by receive(): no exception leaves a handler.
        malformed = std::string("malformed message from the server: ") + e.what();
      }
      buffer.consume(buffer.size());
    });
  }

  [[noreturn]] void throwFailure() {
    if (failure == websocket::error::closed) {
      const auto& reason = ws.reason();
      throw ConnectionLost(
          "the server closed the connection (code " + std::to_string(int(reason.code)) +
          (reason.reason.empty() ? std::string()
                                 : ", " + std::string(reason.reason.data(), reason.reason.size())) +
          ")");
    }
    throw ConnectionLost("connection " + failureWhat + " failed: " + failure.message());
  }
};

WsConnection::WsConnection(const ServerAddress& address, Clock::time_point deadline)
    : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  const std::string where = address.host + ":" + address.port;
  tcp::resolver resolver(m.ioc);
  bool done = false;
  beast::error_code ec;
  tcp::resolver::results_type endpoints;
  resolver.async_resolve(address.host, address.port,
                         [&](beast::error_code e, tcp::resolver::results_type r) {
                           ec = e, endpoints = std::move(r), done = true;
                         });
  if (!m.runUntil([&] { return done; }, deadline)) {
    throw ClientError("timed out resolving " + address.host);
  }
  if (ec) throw ClientError("cannot resolve " + address.host + ": " + ec.message());

  done = false;
  beast::get_lowest_layer(m.ws).expires_at(deadline);
  beast::get_lowest_layer(m.ws).async_connect(
      endpoints, [&](beast::error_code e, const tcp::endpoint&) { ec = e, done = true; });
  if (!m.runUntil([&] { return done; }, deadline))
    throw ClientError("timed out connecting to " + where);
  if (ec) throw ConnectionLost("cannot connect to " + where + ": " + ec.message());

  done = false;
  m.ws.set_option(websocket::stream_base::decorator([](websocket::request_type& req) {
    req.set(beast::http::field::user_agent, "volstream-client/0.1.0");
  }));
  m.ws.read_message_max(kMaxIncomingBytes);
  std::string hostHeader = address.host.find(':') != std::string::npos
                               ? "[" + address.host + "]:" + address.port
                               : where;
  websocket::response_type response;
  m.ws.async_handshake(response, hostHeader, address.target,
                       [&](beast::error_code e) { ec = e, done = true; });
  if (!m.runUntil([&] { return done; }, deadline)) {
    throw ClientError("timed out in the WebSocket handshake with " + where);
  }
  if (ec) {
    std::string detail = ec.message();
    if (response.result_int() != 0 && response.result_int() != 101) {
      detail =
          "HTTP " + std::to_string(response.result_int()) + " " + std::string(response.reason());
    }
    throw ClientError("WebSocket handshake with " + address.toString() + " failed: " + detail);
  }
  // From here on Beast's own keep-alive handles pings; our deadlines are
  // per call, so the TCP-level timer is off.
  beast::get_lowest_layer(m.ws).expires_never();
  websocket::stream_base::timeout opt{};
  opt.handshake_timeout = std::chrono::seconds(30);
  opt.idle_timeout = websocket::stream_base::none();
  opt.keep_alive_pings = false;
  m.ws.set_option(opt);
}

WsConnection::~WsConnection() = default;

void WsConnection::send(std::string text) {
  impl_->writes.push_back(std::move(text));
  impl_->pumpWrites();
}

std::optional<Incoming> WsConnection::receive(Clock::time_point deadline) {
  Impl& m = *impl_;
  m.pumpWrites();
  m.startRead();
  m.runUntil([&] { return m.arrived || m.failure || !m.malformed.empty(); }, deadline);
  if (!m.malformed.empty()) throw ClientError(m.malformed);
  if (m.arrived) {
    std::optional<Incoming> out = std::move(m.arrived);
    m.arrived.reset();
    m.startRead();  // keep a read pending so that pings are answered
    return out;
  }
  if (m.failure) m.throwFailure();
  return std::nullopt;
}

void WsConnection::close(Clock::time_point deadline) noexcept {
  Impl& m = *impl_;
  try {
    m.pumpWrites();
    m.runUntil([&] { return (m.writes.empty() && !m.writing) || bool(m.failure); }, deadline);
    if (m.failure) return;
    bool done = false;
    m.ws.async_close(websocket::close_code::normal, [&](beast::error_code) { done = true; });
    m.runUntil([&] { return done; }, deadline);
  } catch (...) {
    // Closing is best effort.
  }
}

std::uint64_t WsConnection::binaryBytesReceived() const {
  return impl_->binaryBytes;
}

}  // namespace volstream::client
