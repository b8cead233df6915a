// stream_bench: the streaming server end to end. For each dataset an
// in-process volstream::server::Server on a loopback port (port 0, the
// defaults of `volstream serve`), and N concurrent viewers, each a thread with
// a WebSocket (WsTestClient) speaking the protocol (server/PROTOCOL.md) with
// volstream::protocol's encode/parse/decodeFrame and acknowledging every frame
// as it arrives. Not a test; scripts/stream-bench drives it beside ParaView.
//
//   stream_bench [--datasets ch2better,phantom] [--sizes 512,1024] [--clients 1,4,16]
//                [--seconds S] [--changes M] [--work-dir DIR] [--json PATH] [--quick]
//                [--encode-runs N] [--shading] [--no-encode]
//                [--interaction-scale X] [--interaction-lod Y]
//
// Datasets: `ch2better` (/usr/share/mricron/templates/ch2better.nii.gz built into
// a store once, cached in --work-dir) with the VTK/ParaView peers' scene
// (../shared/peers/README.md: TF preset vtk-mri, the peers' camera), and
// `phantom` (phantom:shepp-logan:256x256x256:u8, preset shepp-logan, the same
// camera construction). --shading: DVR with Blinn-Phong shading (a `mode`
// message after open; rows labelled DATASET-sh). --interaction-scale and
// --interaction-lod send a `quality` message after open (default: the
// server's 0.5 and 4).
//
// Per configuration (dataset x size x clients), after a resize and its final
// frame:
//  - still changes: M cameras per client, each a new azimuth, sent with a new
//    id; the next one once the final frame of the previous has arrived.
//    camera -> first frame with that request_id, -> converged (first frame with
//    that request_id that is complete and full size: refinement or final),
//    -> final (lossless PNG);
//  - continuous rotation for S seconds: each client sends a camera every 33 ms
//    (2 degrees of azimuth per camera: a dragging user); frames per second per
//    client and the latency of the first frame of each camera id;
//  - bytes, encode_ms, render_ms and server_ms of every frame, by kind.
// Latencies are measured on the client thread: from just before the camera is
// queued on the socket to the moment the frame is taken off its inbox.
// p99 is the nearest-rank percentile (with 10 samples: the largest).
//
// Then a frame-encoding section: a real rendered 512^2 and 1024^2 frame (the
// server's last final PNG of that size, decoded with libpng) encoded with
// libjpeg-turbo (tjCompress2, 4:2:0, TJFLAG_FASTDCT from RGBX, as
// server/src/frame_encoder.cpp does) and OpenImageIO's JPEG writer (in-memory
// IOProxy), and PNG with libpng (level 1, SUB filter, as the server does)
// against OpenImageIO's PNG writer: median ms of --encode-runs runs and bytes.
//
// Last, the targets on 512^2, ch2better, 1 client (and 16 clients for
// fairness), each printed as met/missed with the numbers.
#include <png.h>
#include <sys/resource.h>
#include <turbojpeg.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <barrier>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <numbers>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/importer.h>
#include <volstream/codec/codec.h>
#include <volstream/protocol/messages.h>
#include <volstream/server/server.h>

#include "bench_support.h"
#include "ws_test_client.h"

namespace fs = std::filesystem;
namespace pr = volstream::protocol;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;
using nlohmann::json;
using volstream::testing::CpuSnapshot;
using volstream::testing::cpuSnapshot;
using volstream::testing::CpuUse;
using volstream::testing::cpuUse;
using volstream::testing::median;
using volstream::testing::WsTestClient;

namespace {

constexpr const char* kMriInput = "/usr/share/mricron/templates/ch2better.nii.gz";
constexpr const char* kPhantomSpec = "phantom:shepp-logan:256x256x256:u8";
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double msBetween(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

std::vector<std::string> splitList(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');)
    if (!item.empty()) out.push_back(item);
  return out;
}

std::vector<int> splitInts(const std::string& s) {
  std::vector<int> out;
  for (const auto& item : splitList(s)) out.push_back(std::stoi(item));
  return out;
}

/// Nearest-rank percentile (p in (0, 100]); NaN when empty.
double percentile(std::vector<double> v, double p) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const auto rank = std::size_t(std::ceil(p / 100.0 * double(v.size())));
  return v[std::clamp<std::size_t>(rank, 1, v.size()) - 1];
}

json num(double v) {
  return std::isfinite(v) ? json(v) : json();
}

std::string fmtMs(double v) {
  return std::isfinite(v) ? fmt::format("{:.0f}", v) : "-";
}

// ---- Machine load: cores other processes kept busy, load average ----

std::string loadAverage() {
  std::ifstream in("/proc/loadavg");
  std::string a, b, c;
  in >> a >> b >> c;
  return a + " " + b + " " + c;
}

// ---- The peers' camera ----

/// The VTK/ParaView peer scene's camera (../shared/peers/README.md), as
/// render_bench.cpp's peerCamera reproduces it: start on -y looking at the
/// centre, +z up, fit (vtkRenderer::ResetCamera: the eye at radius / sin(15 deg)
/// from the centre of VTK's bounds, which are the voxel centres) then Zoom(1.3)
/// (the field of view divided by 1.3), then `azimuthDeg` about +z.
pr::CameraMsg peerCamera(const pr::DatasetInfo& d, double azimuthDeg) {
  std::array<double, 3> lo{}, hi{}, centre{};
  double diag2 = 0;
  for (int i = 0; i < 3; ++i) {
    lo[i] = 0.5 * d.spacing[i];
    hi[i] = (double(d.dims[i]) - 0.5) * d.spacing[i];
    centre[i] = 0.5 * (lo[i] + hi[i]);
    diag2 += (hi[i] - lo[i]) * (hi[i] - lo[i]);
  }
  constexpr double kVtkViewAngle = 30.0, kZoom = 1.3;
  const double distance =
      0.5 * std::sqrt(diag2) / std::sin(kVtkViewAngle * std::numbers::pi / 360.0);
  const double a = -0.5 * std::numbers::pi + azimuthDeg * std::numbers::pi / 180.0;
  pr::CameraMsg m;
  m.target = centre;
  m.up = {0, 0, 1};
  m.eye = {centre[0] + std::cos(a) * distance, centre[1] + std::sin(a) * distance, centre[2]};
  m.fovYDeg = kVtkViewAngle / kZoom;
  return m;
}

// ---- Datasets ----

struct DatasetDef {
  std::string name;    // "ch2better", "phantom"
  std::string input;   // importer input
  std::string store;   // .vbs in the work dir
  std::string preset;  // TF preset the server opens it with
};

std::optional<DatasetDef> datasetDef(const std::string& name, const fs::path& workDir) {
  if (name == "ch2better")
    return DatasetDef{name, kMriInput, (workDir / "ch2better.vbs").string(), "vtk-mri"};
  if (name == "phantom")
    return DatasetDef{name, kPhantomSpec, (workDir / "phantom-shepp-logan-256.vbs").string(),
                      "shepp-logan"};
  return std::nullopt;
}

/// Builds the store once (the defaults of `volstream build`: 32^3 bricks,
/// apron 2, zstd) and keeps it in the work dir.
void ensureStore(const DatasetDef& d) {
  if (fs::exists(d.store)) {
    fmt::print(stderr, "stream_bench: {}: cached store {}\n", d.name, d.store);
    return;
  }
  const auto importers = volstream::brickstore::ImporterRegistry::withBuiltins();
  const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  auto source = importers.open(d.input);
  volstream::brickstore::BuildOptions o;
  o.metadataSource = d.input;
  const auto t = Clock::now();
  const auto s = volstream::brickstore::buildStore(*source, d.store, o, codecs);
  fmt::print(stderr, "stream_bench: {}: built {} from {} ({} levels, {} bricks) in {:.1f} s\n",
             d.name, d.store, d.input, s.levels, s.bricksTotal,
             volstream::testing::secondsSince(t));
}

// ---- The server, on its own thread ----

class BenchServer {
 public:
  explicit BenchServer(volstream::server::ServerConfig config) {
    config.port = 0;
    config.webRoot = VS_WEB_ROOT;
    server_ = std::make_unique<volstream::server::Server>(std::move(config));
    thread_ = std::thread([this] { server_->run(); });
  }
  ~BenchServer() {
    server_->stop();
    thread_.join();
  }
  BenchServer(const BenchServer&) = delete;
  BenchServer& operator=(const BenchServer&) = delete;
  std::uint16_t port() const { return server_->port(); }

 private:
  std::unique_ptr<volstream::server::Server> server_;
  std::thread thread_;
};

// ---- One viewer ----

struct FrameRecord {
  pr::FrameHeader header;
  std::size_t bytes = 0;  // the whole binary message
  Clock::time_point at;
};

struct ChangeResult {
  double firstMs = kNaN, convergedMs = kNaN, finalMs = kNaN;
  bool timedOut = false;
  std::string sequence;  // kinds of the frames of this request id: I, R, F (lower case: incomplete)
};

struct ClientResult {
  std::vector<ChangeResult> changes;
  // Rotation.
  int rotationFrames = 0, camerasSent = 0, camerasAnswered = 0;
  std::array<int, 3> rotationKinds{};
  std::vector<double> motionFirstMs;
  double settleMs = kNaN;  // last camera of the rotation -> its final frame
  double rotationSeconds = 0;
  // Every frame of the configuration (still and rotation phases).
  std::vector<FrameRecord> frames;
  pr::StatsReply stats;
  bool gotStats = false;
  std::string error;
  std::vector<std::uint8_t> lastFinalPng;  // of the still phase
  int lastFinalWidth = 0;
};

class Viewer {
 public:
  explicit Viewer(std::uint16_t port) {
    if (!ws_.connect(port)) throw std::runtime_error("cannot connect to the server");
  }

  void send(pr::ClientBody body, std::optional<std::uint32_t> id = {}) {
    ws_.sendText(pr::encode(pr::ClientMessage{id, std::move(body)}));
  }

  /// The next message within `timeout`: a frame is decoded, acknowledged at
  /// once and returned; a text message is parsed into `text`.
  struct Event {
    std::optional<FrameRecord> frame;
    std::optional<pr::ServerMessage> text;
  };
  std::optional<Event> next(std::chrono::milliseconds timeout) {
    auto m = ws_.next(timeout);
    if (!m) {
      if (ws_.closed())
        throw std::runtime_error(fmt::format("connection closed ({})", ws_.closeCode()));
      return std::nullopt;
    }
    Event e;
    if (m->binary) {
      std::size_t offset = 0;
      FrameRecord f;
      f.at = Clock::now();
      f.header = pr::decodeFrame(m->bytes, &offset);
      f.bytes = m->bytes.size();
      send(pr::Ack{f.header.frameId});
      if (f.header.kind == pr::FrameKind::kFinal && f.header.encoding == pr::Encoding::kPng) {
        lastPng.assign(m->bytes.begin() + std::ptrdiff_t(offset), m->bytes.end());
        lastPngWidth = f.header.width;
      }
      e.frame = f;
    } else {
      e.text = pr::parseServerMessage(m->text);
      if (const auto* err = std::get_if<pr::ErrorMsg>(&e.text->body))
        fmt::print(stderr, "stream_bench: server error {}: {}\n", pr::toString(err->code),
                   err->message);
    }
    return e;
  }

  /// A text reply of type T (frames in between are acknowledged and dropped).
  template <typename T>
  T expect(std::chrono::milliseconds timeout = 30s) {
    const auto deadline = Clock::now() + timeout;
    while (Clock::now() < deadline) {
      auto e = next(100ms);
      if (!e || !e->text) continue;
      if (auto* t = std::get_if<T>(&e->text->body)) return *t;
      if (const auto* err = std::get_if<pr::ErrorMsg>(&e->text->body))
        throw std::runtime_error(fmt::format("error reply ({}: {}) instead of {}",
                                             pr::toString(err->code), err->message,
                                             pr::messageType(pr::ServerBody{T{}})));
    }
    throw std::runtime_error("no reply in time");
  }

  /// Frames until the final frame of `requestId`; false on timeout. Every
  /// frame is passed to `onFrame`.
  template <typename F>
  bool waitFinal(std::uint32_t requestId, std::chrono::milliseconds timeout, F&& onFrame) {
    const auto deadline = Clock::now() + timeout;
    while (Clock::now() < deadline) {
      auto e = next(50ms);
      if (!e || !e->frame) continue;
      onFrame(*e->frame);
      if (e->frame->header.requestId == requestId && e->frame->header.kind == pr::FrameKind::kFinal)
        return true;
    }
    return false;
  }

  std::vector<std::uint8_t> lastPng;
  int lastPngWidth = 0;

 private:
  WsTestClient ws_;
};

struct RunParams {
  std::string dataset;
  int size = 512, clients = 1, changes = 10;
  double seconds = 5;
  bool shading = false;  // DVR with Blinn-Phong shading (mode message)
  // A quality message after open when set (PROTOCOL.md `quality`).
  std::optional<double> interactionScale, interactionLod;
};

/// One client's whole configuration; `sync` separates the phases so that every
/// client is in the same phase at the same time.
void runClient(std::uint16_t port, const RunParams& p, int index, std::barrier<>& sync,
               ClientResult& r) {
  bool arrived[3] = {false, false, false};
  auto phase = [&](int i) {
    arrived[i] = true;
    sync.arrive_and_wait();
  };
  try {
    Viewer v(port);
    std::uint32_t nextId = 1;
    pr::Hello hello;
    hello.client = fmt::format("stream_bench {}", index);
    v.send(hello, nextId++);
    v.expect<pr::Welcome>();
    v.send(pr::Open{p.dataset}, nextId++);
    const pr::Opened opened = v.expect<pr::Opened>();
    const std::uint32_t resizeId = nextId++;
    v.send(pr::ResizeMsg{pr::ViewKind::k3d, p.size, p.size}, resizeId);
    if (p.shading) v.send(pr::ModeMsg{pr::Mode::kDvr, std::nullopt, true}, nextId++);
    if (p.interactionScale || p.interactionLod) {
      pr::QualityMsg q;
      q.interactionScale = p.interactionScale;
      q.interactionLod = p.interactionLod;
      v.send(q, nextId++);
    }
    // The first camera (view 0) settles before the phases start.
    const std::uint32_t settleId = nextId++;
    v.send(peerCamera(opened.dataset, 0), settleId);
    if (!v.waitFinal(settleId, 120s, [](const FrameRecord&) {}))
      throw std::runtime_error("no final frame after open + resize");
    phase(0);

    // ---- Still camera changes ----
    auto record = [&](const FrameRecord& f) { r.frames.push_back(f); };
    for (int k = 0; k < p.changes; ++k) {
      // A new azimuth for every change and client: 10-degree steps (the peers'
      // orbit), each client starting elsewhere, never the settle camera's 0.
      const double azimuth = 10.0 * double(1 + (k + index * 7) % 35);
      const std::uint32_t id = nextId++;
      ChangeResult c;
      const auto t0 = Clock::now();
      v.send(peerCamera(opened.dataset, azimuth), id);
      const bool ok = v.waitFinal(id, 180s, [&](const FrameRecord& f) {
        record(f);
        if (f.header.requestId != id) return;
        const double ms = msBetween(t0, f.at);
        const char kind = "IRF"[std::size_t(f.header.kind)];
        c.sequence += f.header.complete ? kind : char(kind - 'A' + 'a');
        if (std::isnan(c.firstMs)) c.firstMs = ms;
        if (std::isnan(c.convergedMs) && f.header.complete && f.header.width == p.size &&
            f.header.height == p.size && f.header.kind != pr::FrameKind::kInteraction)
          c.convergedMs = ms;
        if (f.header.kind == pr::FrameKind::kFinal) c.finalMs = ms;
      });
      c.timedOut = !ok;
      r.changes.push_back(c);
      if (!ok)
        fmt::print(stderr, "stream_bench: client {}: no final frame for camera {} in 180 s\n",
                   index, id);
    }
    r.lastFinalPng = v.lastPng;
    r.lastFinalWidth = v.lastPngWidth;
    phase(1);

    // ---- Continuous rotation ----
    std::map<std::uint32_t, Clock::time_point> sentAt;
    std::map<std::uint32_t, bool> answered;
    const auto start = Clock::now();
    const auto end = start + std::chrono::duration_cast<Clock::duration>(
                                 std::chrono::duration<double>(p.seconds));
    auto nextSend = start;
    double azimuth = 30.0 * index;
    std::uint32_t lastId = 0;
    auto onMotionFrame = [&](const FrameRecord& f) {
      record(f);
      if (f.at <= end) {
        ++r.rotationFrames;
        ++r.rotationKinds[std::size_t(f.header.kind)];
      }
      const auto it = sentAt.find(f.header.requestId);
      if (it != sentAt.end() && !answered[f.header.requestId]) {
        answered[f.header.requestId] = true;
        ++r.camerasAnswered;
        if (f.at <= end) r.motionFirstMs.push_back(msBetween(it->second, f.at));
      }
    };
    while (true) {
      const auto now = Clock::now();
      if (now >= end) break;
      if (now >= nextSend) {
        lastId = nextId++;
        sentAt[lastId] = Clock::now();
        v.send(peerCamera(opened.dataset, azimuth), lastId);
        ++r.camerasSent;
        azimuth += 2.0;
        nextSend += 33ms;
        continue;
      }
      const auto wait = std::chrono::duration_cast<std::chrono::milliseconds>(
          std::min(nextSend, end) - now + 1ms);
      if (auto e = v.next(wait); e && e->frame) onMotionFrame(*e->frame);
    }
    r.rotationSeconds = msBetween(start, end) / 1000.0;
    const auto stopped = Clock::now();
    if (v.waitFinal(lastId, 180s, onMotionFrame))
      r.settleMs = msBetween(stopped, r.frames.back().at);
    v.send(pr::StatsRequest{}, nextId++);
    r.stats = v.expect<pr::StatsReply>();
    r.gotStats = true;
    phase(2);
  } catch (const std::exception& e) {
    r.error = e.what();
    fmt::print(stderr, "stream_bench: client {}: {}\n", index, e.what());
    // Keep the others from waiting for this one.
    for (bool& a : arrived)
      if (!a) {
        a = true;
        sync.arrive_and_drop();
        break;
      }
  }
}

// ---- One configuration's numbers ----

struct KindStats {
  int count = 0;
  double bytesMean = kNaN, bytesP50 = kNaN, encodeP50 = kNaN, renderP50 = kNaN, serverP50 = kNaN;
};

struct ConfigResult {
  RunParams params;
  std::vector<ClientResult> clients;
  std::string loadBefore;
  CpuUse cpu;
  double wallSeconds = 0;

  std::vector<double> first, converged, finals, motion, fps;
  int timeouts = 0, errors = 0;
  std::array<KindStats, 3> kinds;
  double renderFullP50 = kNaN, renderInteractionP50 = kNaN;
  double fpsMin = kNaN, fpsMedian = kNaN, fpsMax = kNaN, fpsRatio = kNaN;
  std::vector<double> clientFinalP50;    // fairness of the still phase
  std::map<std::string, int> sequences;  // still phase: frame-kind sequence -> count

  void summarize() {
    std::array<std::vector<double>, 3> bytes, enc, ren, srv;
    std::vector<double> full;
    for (const auto& c : clients) {
      if (!c.error.empty()) ++errors;
      std::vector<double> mine;
      for (const auto& ch : c.changes) {
        if (ch.timedOut) ++timeouts;
        ++sequences[ch.sequence];
        if (std::isfinite(ch.firstMs)) first.push_back(ch.firstMs);
        if (std::isfinite(ch.convergedMs)) converged.push_back(ch.convergedMs);
        if (std::isfinite(ch.finalMs)) {
          finals.push_back(ch.finalMs);
          mine.push_back(ch.finalMs);
        }
      }
      clientFinalP50.push_back(median(mine));
      motion.insert(motion.end(), c.motionFirstMs.begin(), c.motionFirstMs.end());
      if (c.rotationSeconds > 0) fps.push_back(double(c.rotationFrames) / c.rotationSeconds);
      for (const auto& f : c.frames) {
        const auto k = std::size_t(f.header.kind);
        bytes[k].push_back(double(f.bytes));
        enc[k].push_back(f.header.encodeMs);
        ren[k].push_back(f.header.renderMs);
        srv[k].push_back(f.header.serverMs);
        if (f.header.width == params.size && f.header.height == params.size &&
            f.header.kind != pr::FrameKind::kInteraction)
          full.push_back(f.header.renderMs);
      }
    }
    for (std::size_t k = 0; k < 3; ++k) {
      kinds[k].count = int(bytes[k].size());
      kinds[k].bytesMean = volstream::testing::mean(bytes[k]);
      kinds[k].bytesP50 = median(bytes[k]);
      kinds[k].encodeP50 = median(enc[k]);
      kinds[k].renderP50 = median(ren[k]);
      kinds[k].serverP50 = median(srv[k]);
    }
    renderFullP50 = median(full);
    renderInteractionP50 = kinds[0].renderP50;
    if (!fps.empty()) {
      const auto [lo, hi] = std::minmax_element(fps.begin(), fps.end());
      fpsMin = *lo;
      fpsMax = *hi;
      fpsMedian = median(fps);
      fpsRatio = *lo > 0 ? *hi / *lo : std::numeric_limits<double>::infinity();
    }
  }

  json toJson() const {
    auto dist = [](const std::vector<double>& v) {
      return json{{"p50", num(median(v))},
                  {"p99", num(percentile(v, 99))},
                  {"min", num(v.empty() ? kNaN : *std::min_element(v.begin(), v.end()))},
                  {"max", num(v.empty() ? kNaN : *std::max_element(v.begin(), v.end()))},
                  {"n", v.size()},
                  {"samples", v}};
    };
    json kindsJson = json::object();
    for (std::size_t k = 0; k < 3; ++k)
      kindsJson[std::string(pr::toString(pr::FrameKind(k)))] = {
          {"count", kinds[k].count},
          {"bytes_mean", num(kinds[k].bytesMean)},
          {"bytes_p50", num(kinds[k].bytesP50)},
          {"encode_ms_p50", num(kinds[k].encodeP50)},
          {"render_ms_p50", num(kinds[k].renderP50)},
          {"server_ms_p50", num(kinds[k].serverP50)}};
    json perClient = json::array();
    for (const auto& c : clients) {
      perClient.push_back(
          {{"error", c.error},
           {"rotation_frames", c.rotationFrames},
           {"rotation_fps",
            c.rotationSeconds > 0 ? num(c.rotationFrames / c.rotationSeconds) : json()},
           {"rotation_kinds", c.rotationKinds},
           {"cameras_sent", c.camerasSent},
           {"cameras_answered", c.camerasAnswered},
           {"settle_ms", num(c.settleMs)},
           {"still_final_ms_p50", num([&] {
              std::vector<double> v;
              for (const auto& ch : c.changes)
                if (std::isfinite(ch.finalMs)) v.push_back(ch.finalMs);
              return median(v);
            }())},
           {"frames", c.frames.size()},
           {"session_stats", c.gotStats ? json{{"frames_sent", c.stats.framesSent},
                                               {"bytes_sent", c.stats.bytesSent},
                                               {"frames_dropped", c.stats.framesDropped},
                                               {"server_frames_rendered", c.stats.framesRendered}}
                                        : json()}});
    }
    return {
        {"dataset", params.dataset},
        {"size", params.size},
        {"clients", params.clients},
        {"shading", params.shading},
        {"interaction_scale", params.interactionScale ? json(*params.interactionScale) : json()},
        {"interaction_lod", params.interactionLod ? json(*params.interactionLod) : json()},
        {"changes_per_client", params.changes},
        {"rotation_seconds", params.seconds},
        {"load_average_before", loadBefore},
        {"own_cores", cpu.ownCores},
        {"other_cores", cpu.otherCores},
        {"wall_s", wallSeconds},
        {"errors", errors},
        {"still",
         {{"first_frame_ms", dist(first)},
          {"converged_ms", dist(converged)},
          {"final_ms", dist(finals)},
          {"timeouts", timeouts},
          {"frame_sequences", sequences},
          {"client_final_p50_ms", clientFinalP50}}},
        {"rotation",
         {{"fps_per_client", fps},
          {"fps_min", num(fpsMin)},
          {"fps_median", num(fpsMedian)},
          {"fps_max", num(fpsMax)},
          {"fps_max_over_min", num(fpsRatio)},
          {"first_frame_ms", dist(motion)}}},
        {"frames_by_kind", kindsJson},
        {"render_ms_full_size_p50", num(renderFullP50)},
        {"per_client", perClient}};
  }
};

ConfigResult runConfig(std::uint16_t port, const RunParams& p) {
  ConfigResult result;
  result.params = p;
  result.loadBefore = loadAverage();
  result.clients.resize(std::size_t(p.clients));
  std::barrier sync(p.clients);
  const CpuSnapshot c0 = cpuSnapshot();
  const auto t0 = Clock::now();
  std::vector<std::thread> threads;
  for (int i = 0; i < p.clients; ++i)
    threads.emplace_back([&, i] { runClient(port, p, i, sync, result.clients[std::size_t(i)]); });
  for (auto& t : threads) t.join();
  result.wallSeconds = volstream::testing::secondsSince(t0);
  result.cpu = cpuUse(c0, cpuSnapshot());
  result.summarize();
  return result;
}

// ---- Frame encoding ----

struct Rgba {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgba;  // RGBX, row 0 at the top (what the server encodes from)
  std::vector<std::uint8_t> rgb;
};

std::optional<Rgba> decodePng(const std::vector<std::uint8_t>& bytes) {
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  if (bytes.empty() || !png_image_begin_read_from_memory(&image, bytes.data(), bytes.size()))
    return std::nullopt;
  image.format = PNG_FORMAT_RGB;
  Rgba out;
  out.rgb.resize(PNG_IMAGE_SIZE(image));
  if (!png_image_finish_read(&image, nullptr, out.rgb.data(), 0, nullptr)) return std::nullopt;
  out.width = int(image.width);
  out.height = int(image.height);
  out.rgba.resize(std::size_t(out.width) * std::size_t(out.height) * 4);
  for (std::size_t i = 0, n = out.rgb.size() / 3; i < n; ++i) {
    out.rgba[i * 4 + 0] = out.rgb[i * 3 + 0];
    out.rgba[i * 4 + 1] = out.rgb[i * 3 + 1];
    out.rgba[i * 4 + 2] = out.rgb[i * 3 + 2];
    out.rgba[i * 4 + 3] = 255;
  }
  return out;
}

// libjpeg-turbo exactly as server/src/frame_encoder.cpp calls it.
std::size_t tjEncode(tjhandle handle, const Rgba& img, int quality) {
  unsigned char* out = nullptr;
  unsigned long size = 0;
  if (tjCompress2(handle, img.rgba.data(), img.width, 0, img.height, TJPF_RGBX, &out, &size,
                  TJSAMP_420, quality, TJFLAG_FASTDCT) != 0) {
    const std::string message = tjGetErrorStr2(handle);
    tjFree(out);
    throw std::runtime_error("libjpeg-turbo: " + message);
  }
  tjFree(out);
  return size;
}

void pngWrite(png_structp png, png_bytep data, png_size_t length) {
  auto* out = static_cast<std::vector<std::uint8_t>*>(png_get_io_ptr(png));
  out->insert(out->end(), data, data + length);
}
void pngFlush(png_structp) {}

// The libpng calls of libpngEncode. libpng reports errors by longjmp: no object
// with a destructor lives in this frame.
bool libpngWrite(png_structp png, png_infop info, std::vector<std::uint8_t>* out, png_bytepp rows,
                 int width, int height, bool rgbx) {
  if (setjmp(png_jmpbuf(png))) return false;
  png_set_write_fn(png, out, pngWrite, pngFlush);
  png_set_compression_level(png, 1);
  png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_SUB);
  png_set_IHDR(png, info, png_uint_32(width), png_uint_32(height), 8, PNG_COLOR_TYPE_RGB,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_BASE, PNG_FILTER_TYPE_BASE);
  png_write_info(png, info);
  if (rgbx) png_set_filler(png, 0, PNG_FILLER_AFTER);  // RGBX rows: drop the 4th byte
  png_write_rows(png, rows, png_uint_32(height));
  png_write_end(png, nullptr);
  return true;
}

// libpng as the server writes frames: zlib level 1, SUB filter, RGBX rows with
// the filler byte dropped (rgbx false: from RGB rows, no filler transform).
std::size_t libpngEncode(const Rgba& img, bool rgbx = true) {
  std::vector<std::uint8_t> bytes;
  bytes.reserve(img.rgba.size() / 2);
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  if (!png || !info) throw std::runtime_error("libpng: cannot create a write struct");
  std::vector<png_const_bytep> rows(std::size_t(img.height));
  for (int y = 0; y < img.height; ++y)
    rows[std::size_t(y)] = rgbx ? img.rgba.data() + std::size_t(y) * std::size_t(img.width) * 4
                                : img.rgb.data() + std::size_t(y) * std::size_t(img.width) * 3;
  const bool ok = libpngWrite(png, info, &bytes, const_cast<png_bytepp>(rows.data()), img.width,
                              img.height, rgbx);
  png_destroy_write_struct(&png, &info);
  if (!ok) throw std::runtime_error("libpng: write failed");
  return bytes.size();
}

// OpenImageIO's writer for `format` ("jpg", "png") into memory (IOVecOutput),
// from the RGB image; a new ImageOutput per frame, as a caller would use it.
std::size_t oiioEncode(const Rgba& img, const std::string& format,
                       const std::vector<std::pair<std::string, std::string>>& attrs,
                       const std::vector<std::pair<std::string, int>>& intAttrs) {
  std::vector<unsigned char> buffer;
  OIIO::Filesystem::IOVecOutput proxy(buffer);
  auto out = OIIO::ImageOutput::create("frame." + format);
  if (!out) throw std::runtime_error("OpenImageIO: no " + format + " writer");
  if (!out->supports("ioproxy"))
    throw std::runtime_error("OpenImageIO: " + format + " has no ioproxy");
  OIIO::ImageSpec spec(img.width, img.height, 3, OIIO::TypeDesc::UINT8);
  for (const auto& [k, v] : attrs) spec.attribute(k, v);
  for (const auto& [k, v] : intAttrs) spec.attribute(k, v);
  out->set_ioproxy(&proxy);
  if (!out->open("frame." + format, spec) ||
      !out->write_image(OIIO::TypeDesc::UINT8, img.rgb.data()) || !out->close())
    throw std::runtime_error("OpenImageIO: " + out->geterror());
  return buffer.size();
}

struct EncodeRow {
  std::string encoder;
  int size = 0;
  double ms = kNaN;
  std::size_t bytes = 0;
};

template <typename F>
EncodeRow timeEncoder(const std::string& name, int size, int runs, F&& encode) {
  encode();  // warm-up
  std::vector<double> ms;
  std::size_t bytes = 0;
  for (int i = 0; i < runs; ++i) {
    const auto t = Clock::now();
    bytes = encode();
    ms.push_back(msBetween(t, Clock::now()));
  }
  return {name, size, median(ms), bytes};
}

// ---- Output ----

std::string kib(double bytes) {
  return std::isfinite(bytes) ? fmt::format("{:.0f}", bytes / 1024.0) : "-";
}

void printHeader() {
  fmt::print(
      "{:<9} {:>4} {:>2} | {:>9} {:>9} {:>9} | {:>16} {:>5} {:>9} {:>5} | {:>13} | {:>13} {:>9} "
      "| {:>6} {:>6} | {:>5} {:>4} {:>4}\n",
      "dataset", "size", "cl", "first", "converged", "final", "rot fps", "max/", "motion", "cams",
      "KiB/frame", "encode ms p50", "render", "other", "", "", "", "");
  fmt::print(
      "{:<9} {:>4} {:>2} | {:>9} {:>9} {:>9} | {:>16} {:>5} {:>9} {:>5} | {:>13} | {:>13} {:>9} "
      "| {:>6} {:>6} | {:>5} {:>4} {:>4}\n",
      "", "", "", "p50/p99", "p50/p99", "p50/p99", "min/med/max", "min", "p50/p99", "ans%",
      "int/ref/fin", "int/ref/fin", "int/full", "cores", "load1", "tmo", "err", "drop");
}

void printRow(const ConfigResult& r) {
  auto pair = [](const std::vector<double>& v) {
    return fmt::format("{}/{}", fmtMs(median(v)), fmtMs(percentile(v, 99)));
  };
  int sent = 0, answered = 0;
  std::uint64_t dropped = 0;
  for (const auto& c : r.clients) {
    sent += c.camerasSent;
    answered += c.camerasAnswered;
    dropped += c.stats.framesDropped;
  }
  auto f1 = [](double v) { return std::isfinite(v) ? fmt::format("{:.1f}", v) : "-"; };
  fmt::print(
      "{:<9} {:>4} {:>2} | {:>9} {:>9} {:>9} | {:>16} {:>5} {:>9} {:>5} | {:>13} | {:>13} {:>9} | "
      "{:>6.2f} {:>6} | {:>5} {:>4} {:>4}\n",
      r.params.shading ? r.params.dataset + "-sh" : r.params.dataset, r.params.size,
      r.params.clients, pair(r.first), pair(r.converged), pair(r.finals),
      fmt::format("{}/{}/{}", f1(r.fpsMin), f1(r.fpsMedian), f1(r.fpsMax)), f1(r.fpsRatio),
      pair(r.motion), sent > 0 ? fmt::format("{:.0f}", 100.0 * answered / sent) : "-",
      fmt::format("{}/{}/{}", kib(r.kinds[0].bytesMean), kib(r.kinds[1].bytesMean),
                  kib(r.kinds[2].bytesMean)),
      fmt::format("{}/{}/{}", f1(r.kinds[0].encodeP50), f1(r.kinds[1].encodeP50),
                  f1(r.kinds[2].encodeP50)),
      fmt::format("{}/{}", f1(r.renderInteractionP50), f1(r.renderFullP50)), r.cpu.otherCores,
      r.loadBefore.substr(0, r.loadBefore.find(' ')), r.timeouts, r.errors, dropped);
  std::string seq;
  for (const auto& [k, n] : r.sequences) seq += fmt::format(" {}x{}", k.empty() ? "(none)" : k, n);
  fmt::print(
      "    still-change frames (I/R/F = interaction/refinement/final, lower case: incomplete):{}\n",
      seq);
  std::fflush(stdout);
}

}  // namespace

static int run(int argc, char** argv) {
  std::string datasetsArg = "ch2better,phantom", sizesArg = "512,1024", clientsArg = "1,4,16";
  std::string workDir = "/tmp/stream_bench", jsonPath;
  double seconds = 5;
  int changes = 10, encodeRuns = 20;
  bool quick = false, secondsGiven = false, sizesGiven = false, clientsGiven = false;
  bool shading = false, encode = true;
  std::optional<double> interactionScale, interactionLod;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
      return argv[++i];
    };
    if (a == "--datasets")
      datasetsArg = next();
    else if (a == "--sizes")
      sizesArg = next(), sizesGiven = true;
    else if (a == "--clients")
      clientsArg = next(), clientsGiven = true;
    else if (a == "--seconds")
      seconds = std::stod(next()), secondsGiven = true;
    else if (a == "--changes")
      changes = std::stoi(next());
    else if (a == "--work-dir")
      workDir = next();
    else if (a == "--json")
      jsonPath = next();
    else if (a == "--encode-runs")
      encodeRuns = std::stoi(next());
    else if (a == "--quick")
      quick = true;
    else if (a == "--shading")
      shading = true;
    else if (a == "--no-encode")
      encode = false;
    else if (a == "--interaction-scale")
      interactionScale = std::stod(next());
    else if (a == "--interaction-lod")
      interactionLod = std::stod(next());
    else {
      fmt::print(stderr,
                 "usage: stream_bench [--datasets ch2better,phantom] [--sizes 512,1024] "
                 "[--clients 1,4,16]\n"
                 "  [--seconds S] [--changes M] [--work-dir DIR] [--json PATH] [--quick] "
                 "[--encode-runs N] [--shading] [--no-encode]\n"
                 "  [--interaction-scale X] [--interaction-lod Y]\n");
      return 2;
    }
  }
  if (quick) {
    if (!sizesGiven) sizesArg = "512";
    if (!clientsGiven) clientsArg = "1,4";
    if (!secondsGiven) seconds = 3;
  }
  const std::vector<std::string> datasetNames = splitList(datasetsArg);
  const std::vector<int> sizes = splitInts(sizesArg), clientCounts = splitInts(clientsArg);
  if (datasetNames.empty() || sizes.empty() || clientCounts.empty() || !(seconds > 0) ||
      changes <= 0 || encodeRuns <= 0) {
    fmt::print(stderr, "error: empty list or non-positive --seconds/--changes/--encode-runs\n");
    return 2;
  }
  for (int c : clientCounts)
    if (c < 1 || c > 64) throw std::runtime_error("--clients: 1..64 (the server's session limit)");
  for (int s : sizes)
    if (s < 16 || s > 2048) throw std::runtime_error("--sizes: 16..2048 (max_image_edge)");
  fs::create_directories(workDir);
  spdlog::set_level(spdlog::level::warn);

  fmt::print(
      "stream_bench: {} cores; datasets {}; sizes {}; clients {}; {} still changes per client; "
      "rotation {} s at one camera per 33 ms per client; {}; server defaults (256 MiB GPU cache, 1 "
      "GiB "
      "CPU cache, 2 encoders, 2 I/O threads, 2 frames in flight, still_ms 170); load average {}\n",
      ::sysconf(_SC_NPROCESSORS_ONLN), datasetsArg, sizesArg, clientsArg, changes, seconds,
      fmt::format("{}; interaction scale {} LOD factor {}",
                  shading ? "DVR shaded (Blinn-Phong)" : "DVR unshaded",
                  interactionScale ? fmt::format("{:g}", *interactionScale) : "0.5 (default)",
                  interactionLod ? fmt::format("{:g}", *interactionLod) : "4 (default)"),
      loadAverage());
  fmt::print(
      "latencies in ms from the camera message to the frame on the client: first = first frame "
      "of that request id, converged = first complete full-size frame, final = the lossless PNG; "
      "rot fps = frames per second per client during rotation (min/median/max over clients), "
      "motion = camera -> its first frame during rotation, cams ans% = cameras that got a frame "
      "of their own (the rest were coalesced); KiB/frame mean by kind (interaction/refinement/"
      "final); encode and render = the frame header's encode_ms and render_ms p50; other cores = "
      "CPU other processes kept busy meanwhile; tmo = still changes without a final frame in 180 "
      "s; "
      "drop = frames_dropped in stats\n\n");
  std::fflush(stdout);

  std::vector<ConfigResult> results;
  json configsJson = json::array();
  std::map<int, std::vector<std::uint8_t>> sampleFrames;  // size -> a final PNG
  std::map<int, std::string> sampleFrom;
  bool headerPrinted = false;
  for (const std::string& name : datasetNames) {
    const auto def = datasetDef(name, workDir);
    if (!def) throw std::runtime_error("--datasets: unknown '" + name + "' (ch2better, phantom)");
    ensureStore(*def);
    volstream::server::ServerConfig config;
    config.datasets.push_back({def->name, def->store, {}});
    config.defaultTf = def->preset;
    BenchServer server(std::move(config));
    fmt::print(stderr, "stream_bench: {}: server on port {} (TF {})\n", name, server.port(),
               def->preset);
    // Warm-up: one client loads the store into the caches (a full orbit at the
    // first size) so that the first configuration does not pay for it alone.
    {
      RunParams warm{name, sizes.front(), 1, 4, 0.5, shading, interactionScale, interactionLod};
      fmt::print(stderr, "stream_bench: {}: warm-up\n", name);
      runConfig(server.port(), warm);
    }
    for (int size : sizes)
      for (int clients : clientCounts) {
        RunParams p{name,    size,    clients,          changes,
                    seconds, shading, interactionScale, interactionLod};
        fmt::print(stderr, "stream_bench: {} {}^2 {} client(s): load average {} ...\n", name, size,
                   clients, loadAverage());
        ConfigResult r = runConfig(server.port(), p);
        if (!headerPrinted) {
          printHeader();
          headerPrinted = true;
        }
        printRow(r);
        fmt::print(stderr, "stream_bench: ... done in {:.1f} s\n", r.wallSeconds);
        for (const auto& c : r.clients)
          if (!c.lastFinalPng.empty() && c.lastFinalWidth == size &&
              (!sampleFrames.count(size) || (name == "ch2better" && sampleFrom[size] != name))) {
            sampleFrames[size] = c.lastFinalPng;
            sampleFrom[size] = name;
          }
        configsJson.push_back(r.toJson());
        results.push_back(std::move(r));
      }
  }

  // ---- Frame encoding ----
  fmt::print(
      "\nframe encoding (load average {}): median ms of {} runs, bytes; RGBX in, as the server\n",
      loadAverage(), encodeRuns);
  fmt::print("  {:<44} {:>5} {:>9} {:>9}\n", "encoder", "size", "ms", "KiB");
  std::vector<EncodeRow> encodeRows;
  tjhandle tj = tjInitCompress();
  if (!tj) throw std::runtime_error(std::string("libjpeg-turbo: ") + tjGetErrorStr());
  if (!encode) sampleFrames.clear();
  for (const auto& [size, png] : sampleFrames) {
    const auto img = decodePng(png);
    if (!img) {
      fmt::print("  {}^2: cannot decode the sample frame\n", size);
      continue;
    }
    const std::string from = sampleFrom[size];
    auto add = [&](EncodeRow row) {
      fmt::print("  {:<44} {:>5} {:>9.2f} {:>9.1f}\n", row.encoder, row.size, row.ms,
                 double(row.bytes) / 1024.0);
      encodeRows.push_back(std::move(row));
    };
    fmt::print("  ({}^2 frame: {}'s final PNG from the server, {} KiB)\n", size, from,
               png.size() / 1024);
    add(timeEncoder("libjpeg-turbo tjCompress2 q85 4:2:0 FASTDCT", size, encodeRuns,
                    [&] { return tjEncode(tj, *img, 85); }));
    add(timeEncoder("libjpeg-turbo tjCompress2 q60 4:2:0 FASTDCT", size, encodeRuns,
                    [&] { return tjEncode(tj, *img, 60); }));
    add(timeEncoder("OpenImageIO JPEG q85 4:2:0 (in memory)", size, encodeRuns, [&] {
      return oiioEncode(*img, "jpg", {{"Compression", "jpeg:85"}, {"jpeg:subsampling", "4:2:0"}},
                        {});
    }));
    add(timeEncoder("libpng level 1, SUB filter (the server's)", size, encodeRuns,
                    [&] { return libpngEncode(*img); }));
    add(timeEncoder("libpng level 1, SUB filter, from RGB rows", size, encodeRuns,
                    [&] { return libpngEncode(*img, false); }));
    add(timeEncoder("OpenImageIO PNG (its defaults)", size, encodeRuns,
                    [&] { return oiioEncode(*img, "png", {}, {}); }));
    add(timeEncoder("OpenImageIO PNG level 1, SUB filter", size, encodeRuns, [&] {
      return oiioEncode(*img, "png", {}, {{"png:compressionLevel", 1}, {"png:filter", 16}});
    }));
  }
  tjDestroy(tj);
  auto findEnc = [&](const std::string& prefix, int size) -> const EncodeRow* {
    for (const auto& r : encodeRows)
      if (r.size == size && r.encoder.rfind(prefix, 0) == 0) return &r;
    return nullptr;
  };
  for (const auto& [size, png] : sampleFrames) {
    const EncodeRow* tj85 = findEnc("libjpeg-turbo tjCompress2 q85", size);
    const EncodeRow* oiio85 = findEnc("OpenImageIO JPEG q85", size);
    const EncodeRow* lp = findEnc("libpng level 1", size);
    const EncodeRow* op = findEnc("OpenImageIO PNG (its", size);
    if (tj85 && oiio85)
      fmt::print(
          "  {}^2 JPEG q85: OpenImageIO / libjpeg-turbo = {:.2f}x the time ({:.2f} / {:.2f} ms), "
          "{:.2f}x the bytes -> keep {}\n",
          size, oiio85->ms / tj85->ms, oiio85->ms, tj85->ms,
          double(oiio85->bytes) / double(tj85->bytes),
          std::abs(oiio85->ms / tj85->ms - 1.0) < 0.05
              ? "libjpeg-turbo (tjCompress2): the same within 5%, and already the server's"
          : tj85->ms < oiio85->ms ? "libjpeg-turbo (tjCompress2)"
                                  : "OpenImageIO");
    if (lp && op)
      fmt::print(
          "  {}^2 PNG: OpenImageIO default / libpng level 1 = {:.2f}x the time, {:.2f}x the "
          "bytes\n",
          size, op->ms / lp->ms, double(op->bytes) / double(lp->bytes));
  }

  // ---- Targets ----
  auto find = [&](const std::string& data, int size, int clients) -> const ConfigResult* {
    for (const auto& r : results)
      if (r.params.dataset == data && r.params.size == size && r.params.clients == clients)
        return &r;
    return nullptr;
  };
  json targets = json::array();
  auto target = [&](const std::string& what, bool measured, bool met, const std::string& numbers) {
    fmt::print("  {:<62} {:<8} {}\n", what, !measured ? "n/a" : met ? "MET" : "MISSED", numbers);
    targets.push_back(
        {{"target", what}, {"measured", measured}, {"met", measured && met}, {"numbers", numbers}});
  };
  fmt::print("\ntargets (512^2, ch2better{})\n",
             shading ? "; this run is SHADED, the issue's targets are for the unshaded scene" : "");
  if (const ConfigResult* one = find("ch2better", 512, 1)) {
    const double conv = median(one->converged), budget = one->renderFullP50 + 15.0;
    target("converged p50 <= render_ms p50 (full size) + 15 ms, 1 client",
           std::isfinite(conv) && std::isfinite(budget), conv <= budget,
           fmt::format("{:.1f} ms vs {:.1f} + 15 = {:.1f} ms (ratio {:.2f})", conv,
                       one->renderFullP50, budget, conv / budget));
    const double first = median(one->first);
    target("first frame after a camera change p50 <= 100 ms, 1 client", std::isfinite(first),
           first <= 100.0, fmt::format("{:.1f} ms (ratio {:.2f})", first, first / 100.0));
    target(">= 8 fps under continuous rotation, 1 client", std::isfinite(one->fpsMin),
           one->fpsMin >= 8.0,
           fmt::format("{:.1f} fps (ratio {:.2f})", one->fpsMin, one->fpsMin / 8.0));
  } else {
    target("1-client targets", false, false, "(ch2better 512^2 1 client not run)");
  }
  if (const ConfigResult* many = find("ch2better", 512, 16)) {
    target("16 clients: every client's fps within 2x of the others", std::isfinite(many->fpsRatio),
           many->fpsRatio <= 2.0,
           fmt::format("max/min {:.1f}/{:.1f} = {:.2f} (ratio to 2x: {:.2f})", many->fpsMax,
                       many->fpsMin, many->fpsRatio, many->fpsRatio / 2.0));
  } else {
    target("16-client fairness", false, false, "(ch2better 512^2 16 clients not run)");
  }
  // Fairness in every configuration with several clients, for the record.
  for (const auto& r : results)
    if (r.params.clients > 1)
      fmt::print(
          "  fairness {} {}^2 {} clients: rotation fps max/min = {} (frames per client in {:g} s: "
          "{}; all clients {:.1f} fps); still final p50 per client min/max = {}/{} ms\n",
          r.params.shading ? r.params.dataset + "-sh" : r.params.dataset, r.params.size,
          r.params.clients, std::isfinite(r.fpsRatio) ? fmt::format("{:.2f}", r.fpsRatio) : "-",
          r.params.seconds,
          [&] {
            std::string v;
            for (const auto& c : r.clients)
              v += (v.empty() ? "" : ",") + std::to_string(c.rotationFrames);
            return v;
          }(),
          [&] {
            double sum = 0;
            for (double f : r.fps) sum += f;
            return sum;
          }(),
          fmtMs(*std::min_element(r.clientFinalP50.begin(), r.clientFinalP50.end())),
          fmtMs(*std::max_element(r.clientFinalP50.begin(), r.clientFinalP50.end())));

  if (!jsonPath.empty()) {
    json enc = json::array();
    for (const auto& r : encodeRows)
      enc.push_back(
          {{"encoder", r.encoder}, {"size", r.size}, {"ms_median", num(r.ms)}, {"bytes", r.bytes}});
    std::ofstream out(jsonPath);
    out << json{{"cores", ::sysconf(_SC_NPROCESSORS_ONLN)},
                {"datasets", datasetNames},
                {"sizes", sizes},
                {"clients", clientCounts},
                {"seconds", seconds},
                {"changes", changes},
                {"encode_runs", encodeRuns},
                {"configs", configsJson},
                {"encoding", enc},
                {"targets", targets},
                {"load_average_end", loadAverage()}}
               .dump(1)
        << "\n";
    if (!out) throw std::runtime_error(jsonPath + ": cannot write");
    fmt::print(stderr, "stream_bench: wrote {}\n", jsonPath);
  }
  fmt::print("stream_bench: done\n");
  return 0;
}

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    fmt::print(stderr, "stream_bench: error: {}\n", e.what());
    return 1;
  }
}
