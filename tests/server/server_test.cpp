// The streaming server over a real loopback socket: a Server in this process
// (port 0), WsTestClient connections, frames checked against the renderer.
#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csetjmp>
#include <cstring>
#include <fstream>
#include <random>
#include <thread>

#include <sys/socket.h>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <png.h>
#include <boost/asio/connect.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/byte_source.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/protocol/messages.h>
#include <volstream/render/renderer.h>
#include <volstream/server/server.h>

#include "bench_support.h"
#include "fault_injection.h"
#include "server_testing.h"
#include "soak.h"
#include "test_dir.h"
#include "ws_test_client.h"

namespace volstream::server {
namespace {

using namespace std::chrono_literals;
using protocol::Errc;
using protocol::FrameKind;
using testing::buildPhantom;
using testing::codecs;
using testing::TestDir;
using testing::TestServer;
using testing::Viewer;
using testing::WsTestClient;

protocol::CameraMsg orbit(const protocol::Opened& o, int i, int n) {
  const render::Box3 box{{0, 0, 0},
                         {double(o.dataset.dims[0]) * o.dataset.spacing[0],
                          double(o.dataset.dims[1]) * o.dataset.spacing[1],
                          double(o.dataset.dims[2]) * o.dataset.spacing[2]}};
  const render::Camera c = render::orbitCamera(box, i, n);
  protocol::CameraMsg m;
  m.eye = {c.eye.x, c.eye.y, c.eye.z};
  m.target = {c.target.x, c.target.y, c.target.z};
  m.up = {c.up.x, c.up.y, c.up.z};
  m.fovYDeg = c.fovYDegrees;
  return m;
}

render::Camera toCamera(const protocol::CameraMsg& m) {
  render::Camera c;
  c.eye = {m.eye[0], m.eye[1], m.eye[2]};
  c.target = {m.target[0], m.target[1], m.target[2]};
  c.up = {m.up[0], m.up[1], m.up[2]};
  c.fovYDegrees = m.fovYDeg;
  return c;
}

// Decodes an 8-bit RGB PNG from memory.
std::vector<std::uint8_t> decodePng(const std::vector<std::uint8_t>& bytes, int& width,
                                    int& height) {
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_memory(&image, bytes.data(), bytes.size()))
    throw std::runtime_error(image.message);
  image.format = PNG_FORMAT_RGB;
  std::vector<std::uint8_t> rgb(PNG_IMAGE_SIZE(image));
  if (!png_image_finish_read(&image, nullptr, rgb.data(), 0, nullptr))
    throw std::runtime_error(image.message);
  width = int(image.width);
  height = int(image.height);
  return rgb;
}

ServerConfig phantomConfig(const TestDir& dir,
                           const std::string& spec = "phantom:shepp-logan:48x48x48:u8") {
  ServerConfig config;
  config.datasets.push_back({"phantom", buildPhantom(dir, "phantom", spec), {}});
  return config;
}

std::string errorCode(const protocol::ServerMessage& m) {
  if (const auto* e = std::get_if<protocol::ErrorMsg>(&m.body))
    return std::string(protocol::toString(e->code));
  return "(not an error)";
}

TEST(Server, ServesTheWebViewerAndHealthOverHttp) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  namespace http = boost::beast::http;
  auto get = [&](const std::string& target) {
    boost::asio::io_context io;
    boost::beast::tcp_stream stream(io);
    boost::asio::ip::tcp::resolver resolver(io);
    stream.connect(resolver.resolve("127.0.0.1", std::to_string(server.port())));
    http::request<http::empty_body> req{http::verb::get, target, 11};
    req.set(http::field::host, "127.0.0.1");
    http::write(stream, req);
    boost::beast::flat_buffer buffer;
    http::response<http::string_body> res;
    http::read(stream, buffer, res);
    return res;
  };
  EXPECT_EQ(get("/").result_int(), 200);
  EXPECT_NE(get("/").body().find("<html"), std::string::npos);
  const auto health = get("/api/health");
  EXPECT_EQ(health.result_int(), 200);
  EXPECT_NE(health.body().find("\"ok\""), std::string::npos);
  EXPECT_EQ(get("/../server/PROTOCOL.md").result_int(), 404);
  EXPECT_EQ(get("/%2e%2e/etc/passwd").result_int(), 404);
  EXPECT_EQ(get("/no-such-file.js").result_int(), 404);

  // A head over 8 KiB or any body: 413, then the connection is closed.
  auto raw = [&](const std::string& request) {
    boost::asio::io_context io;
    boost::beast::tcp_stream stream(io);
    boost::asio::ip::tcp::resolver resolver(io);
    stream.connect(resolver.resolve("127.0.0.1", std::to_string(server.port())));
    stream.expires_after(10s);
    boost::asio::write(stream, boost::asio::buffer(request));
    boost::beast::flat_buffer buffer;
    http::response<http::string_body> res;
    http::read(stream, buffer, res);
    boost::system::error_code ec;
    http::read(stream, buffer, res, ec);  // then the server closes
    EXPECT_TRUE(ec == http::error::end_of_stream || ec == boost::asio::error::connection_reset)
        << ec.message();
    return res.result_int();
  };
  EXPECT_EQ(raw("GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + std::string(9000, 'a') + "\r\n\r\n"), 413);
  EXPECT_EQ(raw("POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello"), 413);
}

// Final (lossless) frames of an orbit equal what the renderer draws for the
// same cameras and settings, within the 8-bit read-back rounding.
TEST(Server, OrbitFinalFramesAreTheMeanOfTheRenderersJitteredFrames) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  const std::string storePath = config.datasets[0].path;
  TestServer server(std::move(config));
  Viewer viewer(server.port());
  const protocol::Opened opened = viewer.openFirst();
  viewer.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 96, 96}, 9);

  render::GlContext context;
  auto store = brickstore::Store::open(storePath);
  render::Renderer renderer(context, store, codecs());
  const render::TransferFunction tf = *render::TransferFunctionPresets::builtin().find(opened.tf);
  render::RenderSettings settings;
  settings.width = settings.height = 96;
  settings.preintegration = true;           // PROTOCOL.md quality.preintegration's default
  constexpr std::uint32_t kAccumulate = 8;  // PROTOCOL.md quality.accumulate's default

  constexpr int kViews = 4;
  for (int i = 0; i < kViews; ++i) {
    const std::uint32_t id = 100 + std::uint32_t(i);
    const protocol::CameraMsg camera = orbit(opened, i, kViews);
    // The last view asks for no accumulation and post-classification: its
    // final frame is the converged one of that method.
    const bool last = i == kViews - 1;
    const std::uint32_t frames = last ? 1 : kAccumulate;
    if (last) {
      protocol::QualityMsg quality;
      quality.accumulate = 1;
      quality.preintegration = false;
      viewer.send(quality, id - 1);
      settings.preintegration = false;
    }
    viewer.send(camera, id);
    const auto frame = viewer.waitFinal(id);
    ASSERT_TRUE(frame) << "no final frame for view " << i;
    EXPECT_EQ(frame->header.encoding, protocol::Encoding::kPng);
    EXPECT_TRUE(frame->header.complete);
    EXPECT_TRUE(frame->header.lossless);
    int w = 0, h = 0;
    const auto rgb = decodePng(frame->payload, w, h);
    ASSERT_EQ(w, 96);
    ASSERT_EQ(h, 96);

    // The final frame is the mean of the converged render and frames - 1
    // jittered ones (PROTOCOL.md "Which frames the server sends").
    render::FrameAccumulator mean;
    for (std::uint32_t jitterFrame = 0; jitterFrame < frames; ++jitterFrame) {
      render::RenderSettings s = settings;
      s.jitter = jitterFrame > 0;
      s.jitterFrame = jitterFrame;
      render::Frame expected;
      for (int pass = 0; pass < 32; ++pass) {
        expected = renderer.render(toCamera(camera), tf, s);
        if (expected.stats.completeness >= 1.0) break;
      }
      ASSERT_GE(expected.stats.completeness, 1.0);
      mean.add(expected.image.toRgba8(), 96, 96);
    }
    const auto rgba = mean.mean8();
    int maxDiff = 0;
    double sq = 0;
    for (std::size_t p = 0; p < std::size_t(w) * h; ++p)
      for (int c = 0; c < 3; ++c) {
        const int d =
            std::abs(int(rgb[p * 3 + std::size_t(c)]) - int(rgba[p * 4 + std::size_t(c)]));
        maxDiff = std::max(maxDiff, d);
        sq += double(d) * d;
      }
    const double rmse = std::sqrt(sq / (double(w) * h * 3)) / 255.0;
    EXPECT_LE(maxDiff, 1) << "view " << i;
    EXPECT_TRUE(rmse == 0 || 20 * std::log10(1.0 / rmse) >= 50) << "view " << i << " rmse " << rmse;
  }
}

TEST(Server, MalformedMessagesGetTheirErrorAndTheSessionStillRenders) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  Viewer viewer(server.port());
  // Before hello.
  viewer.ws().sendText(R"({"type":"list"})");
  EXPECT_EQ(errorCode(*viewer.nextText()), "not_ready");
  const protocol::Opened opened = viewer.openFirst();
  const std::vector<std::pair<std::string, std::string>> cases = {
      {R"({"type":42})", "unknown_type"},
      {R"({"type":"warp"})", "unknown_type"},
      {R"({"type":"camera","target":[1,2,3]})", "missing_field"},
      {R"({"type":"camera","eye":"far","target":[1,2,3]})", "bad_field"},
      {R"({"type":"camera","eye":[1,1e999,1],"target":[0,0,0]})", "bad_field"},
      {R"({"type":"camera","eye":[1,1,1],"target":[1,1,1]})", "bad_camera"},
      {R"({"type":"open","dataset":"../phantom"})", "bad_name"},
      {R"({"type":"open","dataset":"/etc/passwd"})", "bad_name"},
      {R"({"type":"open","dataset":"elsewhere"})", "unknown_dataset"},
      {R"({"type":"tf","points":[]})", "bad_tf"},
      {R"({"type":"tf","preset":"no-such-preset"})", "unknown_preset"},
      {R"({"type":"resize","width":100000,"height":64})", "bad_field"},
      {R"({"type":"hello","protocol":[1]})", "bad_state"},
      {"not json", "bad_json"},
      {std::string(70 * 1024, ' ') + "{}", "too_large"},
  };
  for (const auto& [text, code] : cases) {
    viewer.ws().sendText(text);
    const auto reply = viewer.nextText();
    ASSERT_TRUE(reply) << text.substr(0, 60);
    EXPECT_EQ(errorCode(*reply), code) << text.substr(0, 60);
  }
  viewer.ws().sendBinary("\x01\x02\x03");
  EXPECT_EQ(errorCode(*viewer.nextText()), "not_text");
  // Still usable: a camera renders to a final frame.
  viewer.send(orbit(opened, 1, 8), 77);
  EXPECT_TRUE(viewer.waitFinal(77));
}

// RFC 6455 section 8.1: a text message that is not UTF-8 fails the connection
// (close code 1007); the server goes on serving everyone else. (The parser's
// own bad_utf8 check is tested in protocol_tests.)
TEST(Server, InvalidUtf8ClosesOnlyThatConnection) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  Viewer bad(server.port()), good(server.port());
  bad.openFirst();
  const protocol::Opened opened = good.openFirst();
  bad.ws().sendText("{\"type\":\"list\",\"x\":\"\xff\xfe\"}");
  for (int i = 0; i < 200 && !bad.ws().closed(); ++i) bad.ws().next(20ms);
  EXPECT_TRUE(bad.ws().closed());
  EXPECT_EQ(bad.ws().closeCode(), 1007);
  good.send(orbit(opened, 2, 8), 50);
  EXPECT_TRUE(good.waitFinal(50));
}

TEST(Server, ABurstOfCamerasCoalescesAndTheLastOneIsAnswered) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  Viewer viewer(server.port());
  const protocol::Opened opened = viewer.openFirst();
  viewer.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 64, 64}, 4);
  const int before = viewer.frames;
  for (int i = 0; i < 100; ++i) viewer.send(orbit(opened, i, 100), 1000 + std::uint32_t(i));
  const auto last = viewer.waitFinal(1099);
  ASSERT_TRUE(last);
  const int frames = viewer.frames - before;
  EXPECT_LT(frames, 30) << "100 cameras should coalesce";
  EXPECT_EQ(last->header.requestId, 1099u);
}

// Progressive refinement: a slow view in motion answers a change with a
// reduced interaction frame first (then the final one); a single change, or a
// view that renders within interaction_budget_ms, gets a full frame at once.
TEST(Server, InteractionFramesComeFirstOnlyWhileMovingAndSlow) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  Viewer viewer(server.port());
  const protocol::Opened opened = viewer.openFirst();
  viewer.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 128, 128}, 4);
  ASSERT_TRUE(viewer.waitFinal(4));
  // Two cameras 20 ms apart (a drag), or one alone.
  auto firstFrameAfter = [&](std::uint32_t id,
                             bool moving = true) -> std::optional<protocol::FrameHeader> {
    if (moving) {
      viewer.send(orbit(opened, int(id) + 1, 64));
      std::this_thread::sleep_for(20ms);
    }
    viewer.send(orbit(opened, int(id), 64), id);
    const auto deadline = std::chrono::steady_clock::now() + 20s;
    while (std::chrono::steady_clock::now() < deadline)
      if (auto m = viewer.ws().next(100ms); m && m->binary) {
        const auto f = viewer.onFrame(*m);
        if (f.header.requestId == id) return f.header;
      }
    return std::nullopt;
  };
  protocol::QualityMsg slow;
  slow.interactionBudgetMs = 0;  // every full frame counts as slow
  viewer.send(slow, 5);
  ASSERT_TRUE(viewer.waitFinal(5));
  const auto reduced = firstFrameAfter(6);
  ASSERT_TRUE(reduced);
  EXPECT_EQ(reduced->kind, FrameKind::kInteraction);
  EXPECT_EQ(reduced->width, 64);  // interaction_scale 0.5
  EXPECT_EQ(reduced->encoding, protocol::Encoding::kJpeg);
  EXPECT_TRUE(viewer.waitFinal(6));
  std::this_thread::sleep_for(300ms);  // still for longer than still_ms
  const auto single = firstFrameAfter(9, /*moving=*/false);
  ASSERT_TRUE(single);
  EXPECT_NE(single->kind, FrameKind::kInteraction);
  EXPECT_EQ(single->width, 128);
  EXPECT_TRUE(viewer.waitFinal(9));

  protocol::QualityMsg fast;
  fast.interactionBudgetMs = 10000;
  viewer.send(fast, 7);
  ASSERT_TRUE(viewer.waitFinal(7));
  const auto full = firstFrameAfter(8);
  ASSERT_TRUE(full);
  EXPECT_NE(full->kind, FrameKind::kInteraction);
  EXPECT_EQ(full->width, 128);
}

TEST(Server, FramesInFlightAreBoundedUntilAcknowledged) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.maxFramesInFlight = 2;
  TestServer server(std::move(config));
  Viewer viewer(server.port());
  const protocol::Opened opened = viewer.openFirst();
  // Never acknowledge: at most two frames arrive however many cameras follow.
  int frames = 0;
  std::uint32_t lastFrame = 0;
  for (int i = 0; i < 10; ++i) viewer.send(orbit(opened, i, 10), 200 + std::uint32_t(i));
  const auto deadline = std::chrono::steady_clock::now() + 4s;
  while (std::chrono::steady_clock::now() < deadline)
    if (auto m = viewer.ws().next(100ms); m && m->binary) {
      ++frames;
      lastFrame = protocol::decodeFrame(m->bytes).frameId;
    }
  EXPECT_EQ(frames, 2);
  viewer.send(protocol::Ack{lastFrame});
  EXPECT_TRUE(viewer.waitFinal(209));
}

TEST(Server, ASlowOrVanishedClientDoesNotStallTheOthers) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  Viewer slow(server.port()), gone(server.port()), good(server.port());
  const protocol::Opened opened = slow.openFirst();
  gone.openFirst();
  good.openFirst();
  slow.ws().stopReading();
  for (int i = 0; i < 20; ++i) slow.send(orbit(opened, i, 20), 300 + std::uint32_t(i));
  gone.send(orbit(opened, 3, 8), 400);
  gone.ws().vanish();  // mid-frame: the server is rendering or writing for it
  for (int i = 0; i < 5; ++i) {
    const std::uint32_t id = 500 + std::uint32_t(i);
    good.send(orbit(opened, i, 5), id);
    EXPECT_TRUE(good.waitFinal(id, 20s)) << "view " << i;
  }
}

TEST(Server, CloseAndReopenADataset) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  Viewer viewer(server.port());
  const protocol::Opened opened = viewer.openFirst();
  viewer.send(protocol::CloseDataset{}, 20);
  auto closed = viewer.nextText();
  ASSERT_TRUE(closed);
  EXPECT_TRUE(std::holds_alternative<protocol::Closed>(closed->body));
  EXPECT_EQ(closed->id, 20u);
  viewer.send(orbit(opened, 1, 4), 21);
  EXPECT_EQ(errorCode(*viewer.nextText()), "not_ready");
  viewer.send(protocol::Open{"phantom"}, 22);
  auto reopened = viewer.nextText();
  ASSERT_TRUE(reopened && std::holds_alternative<protocol::Opened>(reopened->body));
  viewer.send(orbit(opened, 2, 4), 23);
  EXPECT_TRUE(viewer.waitFinal(23));
}

TEST(Server, SwitchingDatasetsKeepsFramesComing) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.datasets.push_back(
      {"second", buildPhantom(dir, "second", "phantom:marschner-lobb:40x40x40:u8"), {}});
  TestServer server(std::move(config));
  Viewer viewer(server.port());
  const protocol::Opened first = viewer.openFirst();
  for (int round = 0; round < 3; ++round) {
    const std::string name = round % 2 == 0 ? "second" : "phantom";
    const std::uint32_t id = 30 + std::uint32_t(round) * 2;
    viewer.send(protocol::Open{name}, id);
    auto opened = viewer.nextText();
    ASSERT_TRUE(opened && std::holds_alternative<protocol::Opened>(opened->body));
    EXPECT_EQ(std::get<protocol::Opened>(opened->body).dataset.name, name);
    viewer.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 160, 160}, id + 1);
    EXPECT_TRUE(viewer.waitFinal(id + 1)) << "no frame after opening " << name;
  }
  (void)first;
}

TEST(Server, TokenIsRequiredWhenConfigured) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.token = "s3cret";
  TestServer server(std::move(config));
  for (const std::string token : {"", "wrong"}) {
    Viewer viewer(server.port());
    protocol::Hello hello;
    hello.token = token;
    viewer.send(hello, 1);
    const auto reply = viewer.nextText();
    ASSERT_TRUE(reply);
    EXPECT_EQ(errorCode(*reply), "unauthorized");
    const auto bye = viewer.nextText();
    ASSERT_TRUE(bye && std::holds_alternative<protocol::Bye>(bye->body));
    EXPECT_EQ(std::get<protocol::Bye>(bye->body).reason, "unauthorized");
    for (int i = 0; i < 100 && !viewer.ws().closed(); ++i) std::this_thread::sleep_for(20ms);
    EXPECT_TRUE(viewer.ws().closed());
  }
  Viewer viewer(server.port());
  const protocol::Opened opened = viewer.openFirst("s3cret");
  EXPECT_EQ(opened.dataset.name, "phantom");
}

// The session and connection caps come from the config: the session over
// max-sessions is told why and closed; a TCP connection over max-connections
// is closed before a byte is read; upgraded sessions do not count as
// connections, and both caps free up when clients leave.
TEST(Server, SessionAndConnectionCapsComeFromTheConfig) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.maxSessions = 2;
  config.maxHttpConnections = 3;
  TestServer server(std::move(config));
  auto first = std::make_unique<Viewer>(server.port());
  first->openFirst();
  Viewer second(server.port());
  second.openFirst();
  {
    Viewer third(server.port());
    const auto refused = third.nextText(5s);
    ASSERT_TRUE(refused);
    EXPECT_EQ(errorCode(*refused), "not_ready");
    const auto bye = third.nextText(5s);
    ASSERT_TRUE(bye && std::holds_alternative<protocol::Bye>(bye->body));
    EXPECT_EQ(std::get<protocol::Bye>(bye->body).reason, "too_many_sessions");
  }

  // Three idle TCP connections fill the HTTP cap (the two sessions are not
  // counted); the fourth is closed at once.
  boost::asio::io_context io;
  const auto endpoint =
      boost::asio::ip::tcp::endpoint(boost::asio::ip::address_v4::loopback(), server.port());
  std::vector<std::unique_ptr<boost::asio::ip::tcp::socket>> idle;
  for (int i = 0; i < 3; ++i) {
    idle.push_back(std::make_unique<boost::asio::ip::tcp::socket>(io));
    idle.back()->connect(endpoint);
  }
  // The server counts a connection once it accepted it: give it that moment.
  std::this_thread::sleep_for(200ms);
  boost::asio::ip::tcp::socket over(io);
  over.connect(endpoint);
  std::array<char, 16> byte{};
  boost::system::error_code ec;
  over.read_some(boost::asio::buffer(byte), ec);  // returns at once with EOF or reset
  EXPECT_TRUE(ec == boost::asio::error::eof || ec == boost::asio::error::connection_reset)
      << ec.message();

  // The sessions still render; when one idle connection and one session go,
  // both kinds of newcomer are admitted again.
  second.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 32, 32}, 10);
  EXPECT_TRUE(second.waitFinal(10));
  idle.pop_back();
  first.reset();
  std::this_thread::sleep_for(200ms);
  Viewer again(server.port());
  EXPECT_EQ(again.openFirst().dataset.name, "phantom");
}

// A client that sends requests and never reads the replies: once its queued
// replies pass max-queued-kb the server stops reading it, so what it can push
// is bounded by the sockets' kernel buffers (here at most 4 MiB + 32 MiB,
// tcp_wmem/tcp_rmem) and the server's heap does not grow with it; without
// the cap the server would read all 128 MiB and queue ten times that in
// replies. Another session is served meanwhile.
TEST(Server, AClientThatNeverReadsIsStoppedAtTheQueuedBytesCap) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.maxQueuedTextBytes = 4096;
  TestServer server(std::move(config));
  Viewer warm(server.port());  // the render thread and first allocations settle
  warm.openFirst();
  warm.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 32, 32}, 4);
  ASSERT_TRUE(warm.waitFinal(4));
  const double heapBefore = testing::liveHeapBytes();

  boost::asio::io_context io;
  boost::asio::ip::tcp::socket socket(io);
  socket.open(boost::asio::ip::tcp::v4());
  socket.set_option(boost::asio::socket_base::receive_buffer_size(4096));
  socket.connect({boost::asio::ip::address_v4::loopback(), server.port()});
  {
    boost::beast::websocket::stream<boost::asio::ip::tcp::socket&> ws(socket);
    ws.handshake("127.0.0.1", "/ws");
  }
  // Masked client text frames (RFC 6455 5.2), written raw and non-blocking.
  auto frame = [](const std::string& text) {
    std::string f{char(0x81), char(0x80 | text.size())};
    const char mask[4] = {0x11, 0x22, 0x33, 0x44};
    f.append(mask, 4);
    for (std::size_t i = 0; i < text.size(); ++i) f += char(text[i] ^ mask[i % 4]);
    return f;
  };
  const std::string hello = frame(protocol::encode(protocol::ClientMessage{1, protocol::Hello{}}));
  const std::string list =
      frame(protocol::encode(protocol::ClientMessage{2, protocol::ListDatasets{}}));
  ASSERT_LT(list.size(), 126u + 6);
  std::string burst;
  while (burst.size() < (1u << 16)) burst += list;
  constexpr std::uint64_t kPush = std::uint64_t(128) << 20;
  std::uint64_t sent = 0;
  std::string pending = hello;
  std::size_t offset = 0;
  auto lastProgress = std::chrono::steady_clock::now();
  while (sent < kPush && std::chrono::steady_clock::now() - lastProgress < 2s) {
    if (offset == pending.size()) {
      pending = burst;
      offset = 0;
    }
    const ssize_t n = ::send(socket.native_handle(), pending.data() + offset,
                             pending.size() - offset, MSG_DONTWAIT | MSG_NOSIGNAL);
    if (n > 0) {
      offset += std::size_t(n);
      sent += std::uint64_t(n);
      lastProgress = std::chrono::steady_clock::now();
    } else {
      ASSERT_TRUE(errno == EAGAIN || errno == EWOULDBLOCK) << std::strerror(errno);
      std::this_thread::sleep_for(5ms);
    }
  }
  const double heapGrowth = testing::liveHeapBytes() - heapBefore;
  std::printf(
      "  a client that never reads pushed %.1f MiB before the server stopped reading; "
      "server heap %+.1f MiB\n",
      double(sent) / 1048576.0, heapGrowth / 1048576.0);
  EXPECT_LT(sent, std::uint64_t(64) << 20) << "the server kept reading a client that never reads";
  EXPECT_LT(heapGrowth, 8.0 * 1048576.0);  // measured +0.2 MiB (4.1 MiB pushed)

  // Meanwhile another session opens and renders.
  Viewer other(server.port());
  other.openFirst();
  other.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 32, 32}, 10);
  EXPECT_TRUE(other.waitFinal(10));
}

// A store whose reads fail (EIO through the file-access seam) is reported and
// drawn from what could be read, and the server keeps serving it and the other
// dataset; once the reads work again the view heals.
TEST(Server, AFailingStoreIsReportedAndTheServerKeepsServingItAndOthers) {
  TestDir dir;
  ServerConfig config;
  config.datasets.push_back(
      {"healthy", buildPhantom(dir, "healthy", "phantom:shepp-logan:48x48x48:u8"), {}});
  const std::string faultyPath = buildPhantom(dir, "faulty", "phantom:shepp-logan:48x48x48:u8");
  auto faulty = std::make_shared<testing::FaultySource>(brickstore::openFileSource(faultyPath));
  config.datasets.push_back({"faulty", faultyPath, faulty});
  TestServer server(std::move(config));
  // From now on every read of the faulty store fails: every brick payload.
  faulty->failReads(0, faulty->size(), EIO);

  auto openNamed = [](Viewer& v, const std::string& name) {
    v.send(protocol::Hello{}, 1);
    EXPECT_TRUE(v.nextText());
    v.send(protocol::Open{name}, 2);
    auto o = v.nextText();
    EXPECT_TRUE(o && std::holds_alternative<protocol::Opened>(o->body)) << name;
    v.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 48, 48}, 3);
  };
  Viewer broken(server.port());
  openNamed(broken, "faulty");
  const auto degraded = broken.waitFinal(3);
  ASSERT_TRUE(degraded) << "no final frame for the failing store";
  EXPECT_FALSE(degraded->header.complete);
  EXPECT_GT(faulty->injected(), 0u);

  Viewer fine(server.port());
  openNamed(fine, "healthy");
  const auto good = fine.waitFinal(3);
  ASSERT_TRUE(good);
  EXPECT_TRUE(good->header.complete);

  // The failing session still answers a new view, degraded.
  broken.send(protocol::ResizeMsg{protocol::ViewKind::k3d, 56, 56}, 4);
  const auto again = broken.waitFinal(4);
  ASSERT_TRUE(again);
  EXPECT_FALSE(again->header.complete);

  // Healthy again: once the retry back-off (1 s, doubling per failed retry)
  // has passed, a new view is complete. Bounded: 20 views, one a second.
  faulty->clear();
  bool healed = false;
  for (std::uint32_t id = 5; id < 25 && !healed; ++id) {
    std::this_thread::sleep_for(1s);
    broken.send(protocol::ResizeMsg{protocol::ViewKind::k3d, int(40 + id % 2 * 8), 48}, id);
    const auto f = broken.waitFinal(id);
    ASSERT_TRUE(f);
    healed = f->header.complete;
  }
  EXPECT_TRUE(healed) << "the view did not heal after the store's reads recovered";
}

TEST(Server, RefusesANonLoopbackAddressWithoutAToken) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.bind = "0.0.0.0";
  config.webRoot = VS_WEB_ROOT;
  try {
    Server server(config);
    FAIL() << "a public bind without a token was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("token"), std::string::npos) << e.what();
  }
}

TEST(Server, HandshakeAndIdleTimeoutsCloseTheSession) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir);
  config.handshakeTimeout = 300ms;
  config.idleTimeout = 1500ms;
  TestServer server(std::move(config));
  Viewer silent(server.port());
  auto bye = silent.nextText(3s);
  ASSERT_TRUE(bye && std::holds_alternative<protocol::Bye>(bye->body));
  EXPECT_EQ(std::get<protocol::Bye>(bye->body).reason, "handshake_timeout");

  Viewer idle(server.port());
  idle.openFirst();
  std::optional<protocol::ServerMessage> m;
  while ((m = idle.nextText(5s)) && !std::holds_alternative<protocol::Bye>(m->body)) {
  }
  ASSERT_TRUE(m);
  EXPECT_EQ(std::get<protocol::Bye>(m->body).reason, "idle");
}

TEST(Server, ShutdownTellsConnectedClientsAndReturns) {
  TestDir dir;
  TestServer server(phantomConfig(dir));
  std::vector<std::unique_ptr<Viewer>> viewers;
  for (int i = 0; i < 3; ++i) {
    viewers.push_back(std::make_unique<Viewer>(server.port()));
    viewers.back()->openFirst();
  }
  // An idle keep-alive HTTP connection (a page polling /api/health) must not
  // hold the shutdown up.
  namespace http = boost::beast::http;
  boost::asio::io_context io;
  boost::beast::tcp_stream keepAlive(io);
  boost::asio::ip::tcp::resolver resolver(io);
  keepAlive.connect(resolver.resolve("127.0.0.1", std::to_string(server.port())));
  http::request<http::empty_body> req{http::verb::get, "/api/health", 11};
  req.set(http::field::host, "127.0.0.1");
  http::write(keepAlive, req);
  boost::beast::flat_buffer buffer;
  http::response<http::string_body> res;
  http::read(keepAlive, buffer, res);
  ASSERT_TRUE(res.keep_alive());
  const auto start = std::chrono::steady_clock::now();
  EXPECT_TRUE(server.stopAndJoin(10s));
  EXPECT_LT(std::chrono::steady_clock::now() - start, 5s);
  for (auto& v : viewers) {
    std::optional<protocol::ServerMessage> m;
    while ((m = v->nextText(3s)) && !std::holds_alternative<protocol::Bye>(m->body)) {
    }
    ASSERT_TRUE(m) << "no bye";
    EXPECT_EQ(std::get<protocol::Bye>(m->body).reason, "shutdown");
    for (int i = 0; i < 100 && !v->ws().closed(); ++i) std::this_thread::sleep_for(20ms);
    EXPECT_TRUE(v->ws().closed());
    EXPECT_EQ(v->ws().closeCode(), 1001);
  }
}

// 16 viewers change camera and transfer function at random for a while: no
// crash, no deadlock, every viewer keeps getting frames, memory stays bounded.
// The suite's soak (tests/bench/soak_bench is the 10-minute, 64-client one):
// 16 clients rotate and switch presets at random for VS_SERVER_SOAK_SECONDS
// (default 60) against a store 8x the GPU budget; one camera change in four is
// followed by holding still until that view's final frame. After a warm-up quarter the
// live heap and the GPU cache stay flat, no client sees an error, every client
// gets frames, and no client gets more than 3x another's.
TEST(Server, SoakSixteenClientsAgainstAStoreEightTimesTheGpuBudget) {
  TestDir dir;
  ServerConfig config = phantomConfig(dir, "phantom:shepp-logan:128x128x128:u8");
  const auto store = brickstore::Store::open(config.datasets.front().path);
  std::uint64_t decodedBytes = 0;
  for (std::uint32_t l = 0; l < store->header().levelCount; ++l)
    decodedBytes += store->level(int(l)).storedBricks * store->brickShape().byteSize();
  const std::uint64_t gpuBudget = decodedBytes / 8;
  TestServer server(std::move(config), gpuBudget);

  const char* env = std::getenv("VS_SERVER_SOAK_SECONDS");
  const double seconds = env ? std::atof(env) : 60.0;
  testing::SoakOptions options;
  options.port = server.port();
  options.clients = 16;
  options.duration = std::chrono::milliseconds(std::int64_t(seconds * 1000));
  const testing::SoakResult r = testing::runSoak(options);

  for (std::size_t c = 0; c < r.failures.size(); ++c)
    EXPECT_EQ(r.failures[c], "") << "client " << c;
  EXPECT_EQ(r.errors, 0u);
  const auto [lo, hi] = std::minmax_element(r.framesPerClient.begin(), r.framesPerClient.end());
  EXPECT_GT(*lo, 0) << "a client got no frame";
  EXPECT_LE(*hi, 3 * std::max(*lo, 1)) << "unfair: frames per client " << *lo << ".." << *hi;
  ASSERT_GE(r.samples.size(), std::size_t(seconds * 0.5)) << "the sampler fell behind";

  const double warmup = seconds / 4;
  const double heapGrowth = r.growthAfter(warmup, [](const auto& s) { return s.heapBytes; });
  const double rssGrowth = r.growthAfter(warmup, [](const auto& s) { return s.residentBytes; });
  const double cpuGrowth =
      r.growthAfter(warmup, [](const auto& s) { return double(s.stats.cpuResidentBytes); });
  // The GPU cache: a fixed set of slots, in use after warm-up, never more than exist.
  for (const auto& s : r.samples) {
    EXPECT_LE(s.stats.resident, s.stats.slots);
    EXPECT_LE(s.stats.atlasBytes, gpuBudget);
    if (s.seconds >= warmup) {
      EXPECT_EQ(s.stats.slots, r.samples.back().stats.slots);
    }
  }
  // Clients that hold still get refined views, whose fine bricks cannot all
  // stay resident: without holds, interaction frames alone may fit the budget.
  EXPECT_GT(r.finalFrames, 0u) << "no view held still reached its final frame";
  EXPECT_GT(r.samples.back().stats.evictions, 0u) << "the store should not fit the GPU budget";
  // Flat: 16 sessions' framebuffers, queues and caches are allocated in the
  // warm-up; what follows may wobble by a few MB, never grow with time.
  EXPECT_LT(heapGrowth, 24e6) << "live heap grew after warm-up";
  EXPECT_LE(r.samples.back().stats.cpuResidentBytes, std::uint64_t{64} << 20);  // TestServer's
  std::printf(
      "soak: 16 clients, %.0f s, store %.1f MB decoded vs GPU budget %.1f MB: frames per client "
      "%d..%d, first frame p50 %.0f ms p99 %.0f ms (%llu cameras, %llu held still, %llu reached "
      "their final frame), errors %llu; after %.0f s warm-up: live heap +%.1f MB, RSS +%.1f MB, "
      "CPU cache +%.1f MB, GPU resident %llu/%llu slots, %llu evictions\n",
      seconds, double(decodedBytes) / 1e6, double(gpuBudget) / 1e6, *lo, *hi,
      r.latencyPercentile(50), r.latencyPercentile(99), (unsigned long long)r.cameras,
      (unsigned long long)r.holds, (unsigned long long)r.finalFrames, (unsigned long long)r.errors,
      warmup, heapGrowth / 1e6, rssGrowth / 1e6, cpuGrowth / 1e6,
      (unsigned long long)r.samples.back().stats.resident,
      (unsigned long long)r.samples.back().stats.slots,
      (unsigned long long)r.samples.back().stats.evictions);
}

}  // namespace
}  // namespace volstream::server

namespace volstream::server {
namespace {

// `serve NAME=PATH` or `serve PATH` (the name is the file's stem); an '='
// inside a URL (a presigned URL's query) is part of the URL.
TEST(ServeArguments, DatasetSpecsSplitNameFromPathButNotInsideAUrl) {
  EXPECT_EQ(parseDatasetSpec("brain=/data/ch2.vbs").name, "brain");
  EXPECT_EQ(parseDatasetSpec("brain=/data/ch2.vbs").path, "/data/ch2.vbs");
  EXPECT_EQ(parseDatasetSpec("/data/ch2.vbs").name, "ch2");
  const std::string url = "https://bucket.example/stores/head.vbs?X-Amz-Signature=ab%3D&x=1#f";
  EXPECT_EQ(parseDatasetSpec(url).path, url);
  EXPECT_EQ(parseDatasetSpec(url).name, "head");
  EXPECT_EQ(parseDatasetSpec("head=" + url).name, "head");
  EXPECT_EQ(parseDatasetSpec("head=" + url).path, url);
  EXPECT_THROW(parseDatasetSpec("bad name=/data/x.vbs"), std::invalid_argument);
}

}  // namespace
}  // namespace volstream::server
