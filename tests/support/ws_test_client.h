// A small WebSocket client for the server tests: Beast on its own I/O thread,
// messages queued for the test thread to take with a timeout, writes queued
// (one in flight), and the misbehaviours tests need (stop reading, vanish).
#pragma once

#include <chrono>
#include <condition_variable>
#include <deque>
#include <future>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio/connect.hpp>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>

namespace volstream::testing {

class WsTestClient {
 public:
  struct Message {
    bool binary = false;
    std::string text;
    std::vector<std::uint8_t> bytes;
  };

  WsTestClient() : work_(io_.get_executor()), ws_(io_) {
    thread_ = std::thread([this] { io_.run(); });
  }
  ~WsTestClient() {
    vanish();
    work_.reset();
    io_.stop();
    thread_.join();
  }
  WsTestClient(const WsTestClient&) = delete;
  WsTestClient& operator=(const WsTestClient&) = delete;

  /// Connects and upgrades to ws://127.0.0.1:port/path; false on failure.
  bool connect(std::uint16_t port, const std::string& path = "/ws") {
    std::promise<bool> done;
    auto result = done.get_future();
    boost::asio::post(io_, [&] {
      try {
        boost::asio::ip::tcp::resolver resolver(io_);
        auto endpoints = resolver.resolve("127.0.0.1", std::to_string(port));
        boost::beast::get_lowest_layer(ws_).connect(endpoints);
        ws_.handshake("127.0.0.1:" + std::to_string(port), path);
        done.set_value(true);
      } catch (const std::exception&) {
        done.set_value(false);
      }
    });
    const bool ok = result.get();
    if (ok) boost::asio::post(io_, [this] { readLoop(); });
    return ok;
  }

  void sendText(std::string text) { send(std::move(text), false); }
  void sendBinary(std::string bytes) { send(std::move(bytes), true); }

  /// The next message, or nullopt after `timeout` (or when the connection has closed
  /// and nothing is queued).
  std::optional<Message> next(std::chrono::milliseconds timeout) {
    std::unique_lock lock(mutex_);
    cv_.wait_for(lock, timeout, [this] { return !inbox_.empty() || closed_; });
    if (inbox_.empty()) return std::nullopt;
    Message m = std::move(inbox_.front());
    inbox_.pop_front();
    return m;
  }

  bool closed() const {
    std::lock_guard lock(mutex_);
    return closed_;
  }
  /// The close code the server sent (0 if none yet).
  int closeCode() const {
    std::lock_guard lock(mutex_);
    return closeCode_;
  }

  /// Stops taking messages off the socket (the server's writes back up).
  void stopReading() {
    std::lock_guard lock(mutex_);
    paused_ = true;
  }
  void resumeReading() {
    {
      std::lock_guard lock(mutex_);
      if (!paused_) return;
      paused_ = false;
    }
    boost::asio::post(io_, [this] { readLoop(); });
  }
  /// Drops the TCP connection without a WebSocket close.
  void vanish() {
    std::promise<void> done;
    auto f = done.get_future();
    boost::asio::post(io_, [&] {
      boost::system::error_code ec;
      boost::beast::get_lowest_layer(ws_).socket().close(ec);
      done.set_value();
    });
    f.wait();
  }

 private:
  void send(std::string payload, bool binary) {
    boost::asio::post(io_, [this, payload = std::move(payload), binary]() mutable {
      outbox_.push_back({std::move(payload), binary});
      if (outbox_.size() == 1) writeNext();
    });
  }
  void writeNext() {
    if (outbox_.empty()) return;
    ws_.binary(outbox_.front().second);
    ws_.async_write(boost::asio::buffer(outbox_.front().first),
                    [this](boost::beast::error_code ec, std::size_t) {
                      outbox_.pop_front();
                      if (ec) {
                        outbox_.clear();
                        return;
                      }
                      writeNext();
                    });
  }
  void readLoop() {
    {
      std::lock_guard lock(mutex_);
      if (paused_ || closed_) return;
    }
    ws_.async_read(buffer_, [this](boost::beast::error_code ec, std::size_t) {
      std::lock_guard lock(mutex_);
      if (ec) {
        closed_ = true;
        closeCode_ = int(ws_.reason().code);
        cv_.notify_all();
        return;
      }
      Message m;
      m.binary = ws_.got_binary();
      const std::string data = boost::beast::buffers_to_string(buffer_.data());
      buffer_.consume(buffer_.size());
      if (m.binary)
        m.bytes.assign(data.begin(), data.end());
      else
        m.text = data;
      inbox_.push_back(std::move(m));
      cv_.notify_all();
      if (!paused_) boost::asio::post(io_, [this] { readLoop(); });
    });
  }

  boost::asio::io_context io_;
  boost::asio::executor_work_guard<boost::asio::io_context::executor_type> work_;
  boost::beast::websocket::stream<boost::beast::tcp_stream> ws_;
  boost::beast::flat_buffer buffer_;
  std::deque<std::pair<std::string, bool>> outbox_;  // I/O thread only
  std::thread thread_;

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<Message> inbox_;
  bool closed_ = false, paused_ = false;
  int closeCode_ = 0;
};

}  // namespace volstream::testing
