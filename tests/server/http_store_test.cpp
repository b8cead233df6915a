// The streaming server reading its stores over HTTP from a real nginx on
// loopback (issue 13 item 2; tests/support/nginx_server.h): the same final
// frame as the local file; a brick corrupted on the HTTP server is reported
// and drawn degraded while another dataset is served complete; nginx stopped
// mid-render leaves the other dataset streaming. The server here is
// server::Server in this process, as in server_test.cpp (server_testing.h).
#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <spdlog/sinks/base_sink.h>
#include <spdlog/spdlog.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/http_source.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/protocol/messages.h>
#include <volstream/server/server.h>

#include "nginx_server.h"
#include "server_testing.h"
#include "test_dir.h"
#include "ws_test_client.h"

namespace volstream::server {
namespace {

using namespace std::chrono_literals;
using protocol::FrameKind;
using testing::buildPhantom;
using testing::NginxServer;
using testing::TestDir;
using testing::TestServer;
using testing::Viewer;

// Every warning and error the process logs through spdlog's default logger
// while it lives (the server and renderer report unreadable bricks there).
// Create it before the server and destroy it after: the logger's sink list is
// not guarded against concurrent logging.
class LogCapture {
 public:
  LogCapture() : sink_(std::make_shared<Sink>()) {
    spdlog::default_logger()->sinks().push_back(sink_);
  }
  ~LogCapture() {
    auto& sinks = spdlog::default_logger()->sinks();
    sinks.erase(std::remove(sinks.begin(), sinks.end(), sink_), sinks.end());
  }
  LogCapture(const LogCapture&) = delete;
  LogCapture& operator=(const LogCapture&) = delete;
  /// The captured messages containing every one of `parts`.
  std::vector<std::string> matching(std::initializer_list<std::string> parts) const {
    std::vector<std::string> found;
    for (const std::string& line : sink_->lines())
      if (std::all_of(parts.begin(), parts.end(),
                      [&](const std::string& p) { return line.find(p) != std::string::npos; }))
        found.push_back(line);
    return found;
  }

 private:
  class Sink : public spdlog::sinks::base_sink<std::mutex> {
   public:
    std::vector<std::string> lines() {
      std::lock_guard lock(mutex_);
      return lines_;
    }

   protected:
    void sink_it_(const spdlog::details::log_msg& msg) override {
      if (msg.level >= spdlog::level::warn)
        lines_.emplace_back(msg.payload.data(), msg.payload.size());
    }
    void flush_() override {}

   private:
    std::vector<std::string> lines_;  // guarded by base_sink's mutex_
  };
  std::shared_ptr<Sink> sink_;
};

// Quality: the final frame is the converged render (no jittered frames
// averaged), so it is the same however the frames were timed.
protocol::QualityMsg convergedFinal() {
  protocol::QualityMsg quality;
  quality.accumulate = 1;
  return quality;
}

// A viewer of `dataset` whose final frames are the converged render.
std::unique_ptr<Viewer> openViewer(std::uint16_t port, const std::string& dataset,
                                   const std::string& path = "/ws") {
  auto viewer = std::make_unique<Viewer>(port, path);
  viewer->openDataset(dataset);
  viewer->send(convergedFinal(), 3);
  return viewer;
}

// Flips one payload byte of every stored brick below the root level of the
// store at `path` (so whatever finer level a view wants fails its checksum,
// and the root is the ancestor drawn). Returns how many bricks it corrupted.
int corruptBricksBelowTheRoot(const std::string& path) {
  std::vector<std::uint64_t> offsets;
  {
    const auto store = brickstore::Store::open(path);
    const auto& layout = store->layout();
    for (int level = 0; level + 1 < layout.levelCount(); ++level) {
      const auto& n = layout.bricksPerAxis(level);
      for (std::uint32_t k = 0; k < n[2]; ++k)
        for (std::uint32_t j = 0; j < n[1]; ++j)
          for (std::uint32_t i = 0; i < n[0]; ++i) {
            const brickstore::BrickInfo* info = store->find({std::uint32_t(level), i, j, k});
            if (info && !info->empty())
              offsets.push_back(info->payloadOffset + info->payloadSize / 2);
          }
    }
  }
  std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
  for (const std::uint64_t at : offsets) {
    f.seekg(std::streamoff(at));
    const char c = char(f.get());
    f.seekp(std::streamoff(at));
    f.put(char(c ^ 0x5a));
  }
  return f ? int(offsets.size()) : -1;
}

// The same store read from its file and from nginx: the final frames of the
// same views are the same bytes (PNG of the same pixels), and the HTTP one
// really was read with Range requests.
TEST(HttpStoreServer, AStoreServedByNginxGivesTheSameFinalFramesAsTheLocalFile) {
  TestDir dir;
  const auto www = dir.path() / "www";
  // 350 KB: larger than the 256 KiB tail that opening fetches, so bricks
  // are read with their own Range requests too.
  const std::string local = buildPhantom(www, "head", "phantom:marschner-lobb:48x48x48:u16");
  NginxServer nginx(dir.path() / "nginx", www);
  nginx.start();  // throws (the test fails) when nginx is missing
  ServerConfig config;
  config.datasets.push_back({"local", local, nullptr});
  config.datasets.push_back({"remote", nginx.url("head.vbs"), nullptr});
  TestServer server(std::move(config));

  const auto a = openViewer(server.port(), "local");
  // The server ignores query parameters of /ws it does not know (the
  // dataset routing hint of config/nginx/volstream.conf, PROTOCOL.md).
  const auto b = openViewer(server.port(), "remote", "/ws?dataset=remote&unknown=1");
  nginx.clearAccessLog();
  for (std::uint32_t id = 10; id < 13; ++id) {
    const int w = 64 + int(id - 10) * 40, h = 72;
    const auto fa = a->view(id, w, h);
    const auto fb = b->view(id, w, h);
    ASSERT_TRUE(fa && fb) << "no final frame for view " << id;
    EXPECT_TRUE(fa->header.complete);
    EXPECT_TRUE(fb->header.complete);
    EXPECT_EQ(fb->header.encoding, protocol::Encoding::kPng);
    EXPECT_EQ(fb->header.width, w);
    EXPECT_EQ(fb->payload, fa->payload) << "view " << id << " differs over HTTP";
  }
  const auto log = nginx.accessLog();
  EXPECT_TRUE(std::any_of(log.begin(), log.end(), [](const std::string& l) {
    return l.find(" 206 \"bytes=") != std::string::npos;
  })) << "no brick was read over HTTP";
}

// Bricks corrupted on the HTTP server fail their checksum: the server logs
// each with the store's URL, the view gets a degraded (not complete) final
// frame drawn from the intact root, and another dataset (the same store,
// intact, on the same nginx) is served complete meanwhile.
TEST(HttpStoreServer, ABrickCorruptedOnTheHttpServerIsReportedAndTheViewDegrades) {
  TestDir dir;
  const auto www = dir.path() / "www";
  const std::string good = buildPhantom(www, "good", "phantom:shepp-logan:48x48x48:u8");
  std::filesystem::copy_file(good, www / "bad.vbs");
  ASSERT_GT(corruptBricksBelowTheRoot((www / "bad.vbs").string()), 0);
  NginxServer nginx(dir.path() / "nginx", www);
  nginx.start();
  LogCapture logs;
  ServerConfig config;
  config.datasets.push_back({"good", nginx.url("good.vbs"), nullptr});
  config.datasets.push_back({"bad", nginx.url("bad.vbs"), nullptr});
  {
    TestServer server(std::move(config));
    const auto broken = openViewer(server.port(), "bad");
    const auto fine = openViewer(server.port(), "good");
    const auto degraded = broken->view(10, 96, 96);
    ASSERT_TRUE(degraded) << "no final frame for the corrupted store";
    EXPECT_FALSE(degraded->header.complete);
    EXPECT_GT(degraded->header.bricksDrawn, 0u) << "nothing drawn: the root should stand in";
    const auto complete = fine->view(10, 96, 96);
    ASSERT_TRUE(complete);
    EXPECT_TRUE(complete->header.complete);
    // Still answering views: degraded again, the other one complete again.
    const auto again = broken->view(11, 80, 80);
    ASSERT_TRUE(again);
    EXPECT_FALSE(again->header.complete);
    const auto fineAgain = fine->view(11, 80, 80);
    ASSERT_TRUE(fineAgain);
    EXPECT_TRUE(fineAgain->header.complete);
  }
  const auto reported = logs.matching({nginx.url("bad.vbs"), "unreadable", "checksum"});
  EXPECT_FALSE(reported.empty()) << "the corrupted bricks were not reported";
  EXPECT_TRUE(logs.matching({nginx.url("good.vbs"), "unreadable"}).empty());
}

// nginx stops while the server serves two stores from it: a view of the
// store it had read is still drawn complete (from the caches), a view of the
// one it had not read fails its reads (connection refused, after the HTTP
// source's retries) and gets a degraded final frame, and a viewer of a local
// dataset keeps getting complete frames throughout. Once nginx is back the
// degraded view heals.
TEST(HttpStoreServer, NginxStoppedWhileServingLeavesTheOtherDatasetsStreaming) {
  TestDir dir;
  const auto www = dir.path() / "www";
  buildPhantom(www, "seen", "phantom:shepp-logan:32x32x32:u8");
  buildPhantom(www, "unseen", "phantom:marschner-lobb:32x32x32:u8");
  const std::string local = buildPhantom(dir.path(), "local", "phantom:marschner-lobb:48x48x48:u8");
  NginxServer nginx(dir.path() / "nginx", www);
  nginx.start();
  LogCapture logs;
  ServerConfig config;
  // The stores are small: with the default 256 KiB tail, opening would fetch
  // all of each. Keep 4 KiB (the index), so bricks are Range requests.
  brickstore::HttpOptions options;
  options.tailBytes = 4096;
  for (const std::string name : {"seen", "unseen"}) {
    const std::string url = nginx.url(name + ".vbs");
    config.datasets.push_back({name, url, brickstore::openHttpSource(url, options)});
  }
  config.datasets.push_back({"local", local, nullptr});
  {
    TestServer server(std::move(config));
    const auto remote = openViewer(server.port(), "seen");
    const auto fine = openViewer(server.port(), "local");
    const auto before = remote->view(10, 64, 64);
    ASSERT_TRUE(before);
    ASSERT_TRUE(before->header.complete);
    nginx.stop();

    // The store not read yet: every brick fails.
    remote->send(protocol::Open{"unseen"}, 11);
    remote->send(convergedFinal(), 12);
    remote->send(protocol::ResizeMsg{protocol::ViewKind::k3d, 64, 64}, 13);
    for (std::uint32_t id = 20; id < 24; ++id) {
      const auto f = fine->view(id, 48 + int(id % 2) * 16, 64, 15s);
      ASSERT_TRUE(f) << "the local dataset stalled while nginx was down (view " << id << ")";
      EXPECT_TRUE(f->header.complete);
    }
    const auto degraded = remote->waitFinal(13);
    ASSERT_TRUE(degraded) << "no final frame for the unread store with nginx down";
    EXPECT_FALSE(degraded->header.complete);

    // The store already read is drawn from what the server holds.
    remote->send(protocol::Open{"seen"}, 14);
    remote->send(convergedFinal(), 15);
    const auto cached = remote->view(16, 64, 64);
    ASSERT_TRUE(cached);
    EXPECT_TRUE(cached->header.complete);

    // Back up: after the renderer's retry back-off a new view is complete.
    nginx.start();
    remote->send(protocol::Open{"unseen"}, 17);
    remote->send(convergedFinal(), 18);
    bool healed = false;
    for (std::uint32_t id = 30; id < 45 && !healed; ++id) {
      std::this_thread::sleep_for(500ms);
      const auto f = remote->view(id, 56 + int(id % 2) * 8, 64);
      ASSERT_TRUE(f);
      healed = f->header.complete;
    }
    EXPECT_TRUE(healed) << "the view did not heal after nginx came back";
  }
  EXPECT_FALSE(logs.matching({nginx.url("unseen.vbs"), "unreadable"}).empty());
  EXPECT_TRUE(logs.matching({nginx.url("seen.vbs"), "unreadable"}).empty());
}

}  // namespace
}  // namespace volstream::server
