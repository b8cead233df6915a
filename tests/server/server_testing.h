// Shared pieces of the server tests: a Server on a free loopback port run on
// its own thread, phantom stores, and a protocol-speaking client (Viewer) over
// WsTestClient that acknowledges every frame.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/codec/codec.h>
#include <volstream/protocol/messages.h>
#include <volstream/server/server.h>

#include "test_dir.h"
#include "ws_test_client.h"

namespace volstream::testing {

using namespace std::chrono_literals;

inline const codec::CodecRegistry& codecs() {
  static const codec::CodecRegistry registry = codec::CodecRegistry::withBuiltins();
  return registry;
}

// Builds `spec` (bricks of 16, apron 2) into dir/NAME.vbs (dir is created).
inline std::string buildPhantom(const std::filesystem::path& dir, const std::string& name,
                                const std::string& spec) {
  auto source = brickstore::makePhantomSource(*brickstore::parsePhantomSpec(spec));
  brickstore::BuildOptions options;
  options.brickSize = 16;
  options.apron = 2;
  options.threads = 2;
  std::filesystem::create_directories(dir);
  const std::string path = (dir / (name + ".vbs")).string();
  brickstore::buildStore(*source, path, options, codecs());
  return path;
}
inline std::string buildPhantom(const TestDir& dir, const std::string& name,
                                const std::string& spec) {
  return buildPhantom(dir.path(), name, spec);
}

// A server on a free loopback port, run on its own thread.
class TestServer {
 public:
  explicit TestServer(server::ServerConfig config,
                      std::uint64_t gpuBudgetBytes = std::uint64_t{64} << 20) {
    if (config.webRoot.empty()) config.webRoot = VS_WEB_ROOT;
    config.port = 0;
    config.cpuCacheBytes = std::uint64_t{64} << 20;
    config.gpuBudgetBytes = gpuBudgetBytes;
    server_ = std::make_unique<server::Server>(std::move(config));
    thread_ = std::thread([this] {
      server_->run();
      returned_ = true;
    });
  }
  ~TestServer() { stopAndJoin(); }
  std::uint16_t port() const { return server_->port(); }
  bool stopAndJoin(std::chrono::seconds limit = 10s) {
    if (!thread_.joinable()) return true;
    server_->stop();
    const auto deadline = std::chrono::steady_clock::now() + limit;
    while (!returned_ && std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(10ms);
    if (!returned_) return false;
    thread_.join();
    return true;
  }

 private:
  std::unique_ptr<server::Server> server_;
  std::thread thread_;
  std::atomic<bool> returned_{false};
};

// A protocol-speaking client over WsTestClient.
class Viewer {
 public:
  explicit Viewer(std::uint16_t port, const std::string& path = "/ws") {
    if (!ws_.connect(port, path)) throw std::runtime_error("cannot connect");
  }
  WsTestClient& ws() { return ws_; }

  void send(protocol::ClientBody body, std::optional<std::uint32_t> id = {}) {
    ws_.sendText(protocol::encode(protocol::ClientMessage{id, std::move(body)}));
  }
  // The next text message (frames in between are acknowledged and counted).
  std::optional<protocol::ServerMessage> nextText(std::chrono::milliseconds timeout = 10s) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (true) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      if (left <= 0ms) return std::nullopt;
      auto m = ws_.next(left);
      if (!m) return std::nullopt;
      if (m->binary) {
        onFrame(*m);
        continue;
      }
      return protocol::parseServerMessage(m->text);
    }
  }
  // Handshake and open: returns the opened message.
  protocol::Opened openFirst(const std::string& token = "") {
    protocol::Hello hello;
    hello.token = token;
    send(hello, 1);
    auto w = nextText();
    if (!w || !std::holds_alternative<protocol::Welcome>(w->body))
      throw std::runtime_error("no welcome");
    send(protocol::ListDatasets{}, 2);
    auto d = nextText();
    const auto& list = std::get<protocol::Datasets>(d->body);
    send(protocol::Open{list.datasets.at(0).name}, 3);
    auto o = nextText();
    return std::get<protocol::Opened>(o->body);
  }
  // Handshake and open `dataset` (throws when either fails).
  protocol::Opened openDataset(const std::string& dataset) {
    send(protocol::Hello{}, 1);
    if (!nextText()) throw std::runtime_error("no welcome");
    send(protocol::Open{dataset}, 2);
    const auto opened = nextText();
    if (!opened || !std::holds_alternative<protocol::Opened>(opened->body))
      throw std::runtime_error("cannot open " + dataset);
    return std::get<protocol::Opened>(opened->body);
  }
  struct ReceivedFrame {
    protocol::FrameHeader header;
    std::vector<std::uint8_t> payload;
  };
  // Frames until the final frame answering `requestId` (each acknowledged).
  std::optional<ReceivedFrame> waitFinal(std::uint32_t requestId,
                                         std::chrono::milliseconds timeout = 30s) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      auto m = ws_.next(100ms);
      if (!m) {
        if (ws_.closed()) return std::nullopt;
        continue;
      }
      if (!m->binary) {
        texts.push_back(m->text);
        continue;
      }
      ReceivedFrame f = onFrame(*m);
      if (f.header.kind == protocol::FrameKind::kFinal && f.header.requestId == requestId) return f;
    }
    return std::nullopt;
  }
  // Sends a resize (a new view) with id `id` and waits for its final frame.
  std::optional<ReceivedFrame> view(std::uint32_t id, int width, int height,
                                    std::chrono::milliseconds timeout = 30s) {
    send(protocol::ResizeMsg{protocol::ViewKind::k3d, width, height}, id);
    return waitFinal(id, timeout);
  }
  ReceivedFrame onFrame(const WsTestClient::Message& m, bool ack = true) {
    std::size_t offset = 0;
    ReceivedFrame f;
    f.header = protocol::decodeFrame(m.bytes, &offset);
    f.payload.assign(m.bytes.begin() + std::ptrdiff_t(offset), m.bytes.end());
    ++frames;
    if (ack) send(protocol::Ack{f.header.frameId});
    return f;
  }

  std::vector<std::string> texts;
  int frames = 0;

 private:
  WsTestClient ws_;
};

}  // namespace volstream::testing
