// The three things volstream-client does: list datasets (optionally opening
// one and fetching its first final frame), orbit around a dataset saving the
// final frames, and benchmark (continuous rotation, then still cameras).
#include "client_commands.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "client_error.h"
#include "json_writer.h"
#include "orbit.h"
#include "server_url.h"
#include "viewer_session.h"

namespace volstream::client {
namespace {

using namespace volstream::protocol;
namespace fs = std::filesystem;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr auto kRotationPeriod = std::chrono::milliseconds(33);

std::string dimsText(const DatasetInfo& d) {
  return fmt::format("{}x{}x{}", d.dims[0], d.dims[1], d.dims[2]);
}

// Nearest-rank percentile (p in [0, 100]); NaN without samples.
double percentile(std::vector<double> samples, double p) {
  if (samples.empty()) return kNaN;
  std::sort(samples.begin(), samples.end());
  const auto rank = std::size_t(std::ceil(p / 100.0 * double(samples.size())));
  return samples[std::min(samples.size(), std::max<std::size_t>(rank, 1)) - 1];
}

double mean(const std::vector<double>& samples) {
  if (samples.empty()) return kNaN;
  double sum = 0;
  for (double s : samples) sum += s;
  return sum / double(samples.size());
}

std::string ms(double v) {
  return std::isfinite(v) ? fmt::format("{:.1f}", v) : "-";
}

// One view-changing message and how the server answered it.
struct ViewTiming {
  std::uint32_t id = 0;
  CameraMsg camera;
  double firstFrameMs = kNaN;  ///< send -> first frame with request_id == id
  double convergedMs = kNaN;   ///< send -> the final frame with it
  int frames = 0;              ///< frames answering id
  ReceivedFrame final;
};

ViewTiming awaitFinal(ViewerSession& session, std::uint32_t id) {
  ViewTiming t;
  t.id = id;
  const Clock::time_point sent = session.sentAt(id);
  t.final = session.waitFinal(id, [&](const ReceivedFrame& f) {
    if (f.header.requestId != id) return;
    if (t.frames++ == 0) t.firstFrameMs = millisecondsBetween(sent, f.receivedAt);
  });
  t.convergedMs = millisecondsBetween(sent, t.final.receivedAt);
  return t;
}

ViewTiming measureCamera(ViewerSession& session, const CameraMsg& camera) {
  ViewTiming t = awaitFinal(session, session.send(camera));
  t.camera = camera;
  return t;
}

void writeHeaderFields(JsonWriter& j, const FrameHeader& h) {
  j.field("frame_id", h.frameId)
      .field("request_id", h.requestId)
      .field("width", unsigned(h.width))
      .field("height", unsigned(h.height))
      .field("encoding", toString(h.encoding))
      .field("kind", toString(h.kind))
      .field("view", toString(h.view))
      .field("complete", h.complete)
      .field("lossless", h.lossless)
      .field("completeness", h.completeness)
      .field("max_error", h.maxError)
      .field("render_ms", h.renderMs)
      .field("encode_ms", h.encodeMs)
      .field("server_ms", h.serverMs)
      .field("cache_hit_rate", h.cacheHitRate)
      .field("finest_level", unsigned(h.finestLevel))
      .field("coarsest_level", unsigned(h.coarsestLevel))
      .field("bricks_drawn", h.bricksDrawn)
      .field("payload_bytes", h.payloadBytes);
}

void writeVec3(JsonWriter& j, std::string_view key, const Vec3& v) {
  j.key(key).beginArray().value(v[0]).value(v[1]).value(v[2]).endArray();
}

// --out DIR: the final frames as DIR/frame_NNNN.png (or .jpg), payload as is,
// and DIR/frames.json describing them.
class FrameSaver {
 public:
  explicit FrameSaver(std::string dir) : dir_(std::move(dir)) {
    if (dir_.empty()) return;
    std::error_code ec;
    fs::create_directories(dir_, ec);
    if (ec) throw ClientError("cannot create " + dir_ + ": " + ec.message());
  }
  bool enabled() const { return !dir_.empty(); }

  void save(const ViewTiming& t) {
    if (!enabled()) return;
    const char* ext = t.final.header.encoding == Encoding::kPng ? "png" : "jpg";
    const std::string name = fmt::format("frame_{:04d}.{}", views_.size(), ext);
    const fs::path path = fs::path(dir_) / name;
    std::ofstream out(path, std::ios::binary);
    out.write(reinterpret_cast<const char*>(t.final.payload.data()),
              std::streamsize(t.final.payload.size()));
    if (!out) throw ClientError("cannot write " + path.string());
    views_.push_back({name, t});
  }

  void writeIndex(const DatasetInfo& dataset) {
    if (!enabled()) return;
    JsonWriter j;
    j.beginObject().field("dataset", dataset.name).key("frames").beginArray();
    for (std::size_t i = 0; i < views_.size(); ++i) {
      const auto& [file, t] = views_[i];
      j.beginObject().field("index", std::uint64_t(i)).field("file", file);
      writeVec3(j, "eye", t.camera.eye);
      writeVec3(j, "target", t.camera.target);
      writeHeaderFields(j, t.final.header);
      j.field("first_frame_ms", t.firstFrameMs)
          .field("converged_ms", t.convergedMs)
          .field("frames_received", t.frames)
          .endObject();
    }
    j.endArray().endObject();
    const fs::path path = fs::path(dir_) / "frames.json";
    std::ofstream out(path);
    out << j.str() << '\n';
    if (!out) throw ClientError("cannot write " + path.string());
  }

 private:
  std::string dir_;
  std::vector<std::pair<std::string, ViewTiming>> views_;
};

void writeDataset(JsonWriter& j, const DatasetInfo& d) {
  j.beginObject()
      .field("name", d.name)
      .key("dims")
      .beginArray()
      .value(d.dims[0])
      .value(d.dims[1])
      .value(d.dims[2])
      .endArray()
      .field("type", d.type)
      .field("levels", d.levels)
      .field("brick_size", d.brickSize);
  writeVec3(j, "spacing", d.spacing);
  j.key("value_range").beginArray().value(d.valueRange[0]).value(d.valueRange[1]).endArray();
  j.endObject();
}

// Connected, said hello, listed; opened the dataset and sent the view state
// of the options when `open` is set.
struct Prepared {
  std::unique_ptr<ViewerSession> session;
  Welcome welcome;
  std::vector<DatasetInfo> datasets;
  DatasetInfo dataset;
  CameraMsg defaultCamera;        ///< the opened dataset's default 3D camera
  std::uint32_t lastStateId = 0;  ///< the newest message that changed the 3D view
};

Prepared prepare(const ClientOptions& o, bool open) {
  ServerAddress address = parseServerUrl(o.url);
  if (!o.token.empty()) address.token = o.token;
  // The dataset in the WebSocket URL's query lets a reverse proxy route the
  // session to the server that holds it (config/nginx/volstream.conf hashes
  // on it); the server ignores it (PROTOCOL.md "Transport"). Valid names
  // are [A-Za-z0-9._-], nothing to escape; an invalid one is left to `open`
  // to reject with its bad_name error.
  if (isValidDatasetName(o.dataset) && address.target.find('?') == std::string::npos)
    address.target += "?dataset=" + o.dataset;
  Prepared p;
  const auto timeout = std::chrono::milliseconds(std::int64_t(o.timeoutSeconds * 1000));
  p.session = std::make_unique<ViewerSession>(address, timeout);
  p.welcome = p.session->hello(address.token);
  p.datasets = p.session->list();
  if (!open) return p;
  std::string name = o.dataset;
  if (name.empty()) {
    if (p.datasets.empty()) throw ClientError("the server serves no datasets");
    name = p.datasets.front().name;
  }
  Opened opened = p.session->open(name);
  p.dataset = std::move(opened.dataset);
  p.defaultCamera = opened.camera;
  p.lastStateId = p.session->lastId();
  if (o.size)
    p.lastStateId = p.session->send(ResizeMsg{ViewKind::k3d, o.size->first, o.size->second});
  if (!o.tfPreset.empty())
    p.lastStateId = p.session->send(TfMsg{o.tfPreset, {}, std::nullopt, 256});
  if (!o.mode.empty()) {
    ModeMsg m;
    m.mode = o.mode == "mip" ? Mode::kMip : o.mode == "iso" ? Mode::kIso : Mode::kDvr;
    p.lastStateId = p.session->send(m);
  }
  return p;
}

std::string viewLine(std::size_t index, std::size_t count, const ViewTiming& t) {
  const FrameHeader& h = t.final.header;
  return fmt::format(
      "view {}/{}: final frame {} {}x{} {} {} B, first frame {} ms, converged {} ms, {} frames, "
      "render {:.1f} ms, encode {:.1f} ms, bricks {}",
      index + 1, count, h.frameId, h.width, h.height, toString(h.encoding), h.payloadBytes,
      ms(t.firstFrameMs), ms(t.convergedMs), t.frames, h.renderMs, h.encodeMs, h.bricksDrawn);
}

void writeViewJson(JsonWriter& j, const ViewTiming& t) {
  j.beginObject();
  writeVec3(j, "eye", t.camera.eye);
  writeHeaderFields(j, t.final.header);
  j.field("first_frame_ms", t.firstFrameMs)
      .field("converged_ms", t.convergedMs)
      .field("frames_received", t.frames)
      .endObject();
}

int runList(const ClientOptions& o) {
  const bool open = !o.dataset.empty();
  Prepared p = prepare(o, open);
  JsonWriter j;
  j.beginObject().key("datasets").beginArray();
  for (const DatasetInfo& d : p.datasets) {
    if (o.json) {
      writeDataset(j, d);
    } else {
      fmt::print("{} {} {} {}\n", d.name, dimsText(d), d.type, d.levels);
    }
  }
  j.endArray();
  if (open) {
    // The first final frame of the opened dataset's default view.
    FrameSaver saver(o.outDir);
    ViewTiming t = awaitFinal(*p.session, p.lastStateId);
    t.camera = p.defaultCamera;
    saver.save(t);
    saver.writeIndex(p.dataset);
    if (o.json) {
      j.key("opened");
      writeViewJson(j, t);
    } else {
      fmt::print("opened {}: {}\n", p.dataset.name, viewLine(0, 1, t));
    }
  }
  if (o.json) fmt::print("{}\n", j.endObject().str());
  p.session->close();
  return 0;
}

// Runs `step` and, when the connection is lost, reconnects with exponential
// back-off (0.25 s doubling to 4 s) for up to --reconnect seconds from the
// loss, prepares the session again and repeats `step`. Counts reconnections.
template <typename Step>
auto withReconnect(const ClientOptions& o, Prepared& p, int& reconnects, Step&& step) {
  for (;;) {
    try {
      return step();
    } catch (const ConnectionLost& lost) {
      if (!(o.reconnectSeconds > 0)) throw;
      const Clock::time_point giveUp =
          Clock::now() + std::chrono::duration_cast<Clock::duration>(
                             std::chrono::duration<double>(o.reconnectSeconds));
      std::fprintf(stderr, "volstream-client: %s; reconnecting (up to %g s)\n", lost.what(),
                   o.reconnectSeconds);
      auto wait = std::chrono::milliseconds(250);
      for (;;) {
        std::this_thread::sleep_for(wait);
        try {
          p = prepare(o, true);
          break;
        } catch (const ConnectionLost& again) {
          if (Clock::now() + wait > giveUp) {
            throw ConnectionLost(fmt::format("{} (gave up reconnecting after {:g} s)", again.what(),
                                             o.reconnectSeconds));
          }
          wait = std::min(wait * 2, std::chrono::milliseconds(4000));
        }
      }
      ++reconnects;
      std::fprintf(stderr, "volstream-client: reconnected (%d)\n", reconnects);
    }
  }
}

int runOrbit(const ClientOptions& o) {
  Prepared p = prepare(o, true);
  FrameSaver saver(o.outDir);
  std::vector<ViewTiming> views;
  std::vector<double> first, converged;
  int reconnects = 0;
  const Clock::time_point start = Clock::now();
  for (int i = 0; i < o.orbit; ++i) {
    // A lost connection repeats this view on the new one.
    views.push_back(withReconnect(o, p, reconnects, [&] {
      return measureCamera(*p.session, orbitCamera(p.dataset, i, o.orbit));
    }));
    const ViewTiming& t = views.back();
    saver.save(t);
    first.push_back(t.firstFrameMs);
    converged.push_back(t.convergedMs);
    if (!o.json) {
      fmt::print("{}\n", viewLine(std::size_t(i), std::size_t(o.orbit), t));
      std::fflush(stdout);  // a line per view as it happens, also into a pipe
    }
  }
  const double seconds = millisecondsBetween(start, Clock::now()) / 1000;
  saver.writeIndex(p.dataset);
  if (o.json) {
    JsonWriter j;
    j.beginObject()
        .field("dataset", p.dataset.name)
        .field("views_count", o.orbit)
        .field("reconnects", reconnects);
    j.field("first_frame_ms_p50", percentile(first, 50))
        .field("converged_ms_p50", percentile(converged, 50))
        .field("converged_ms_p99", percentile(converged, 99))
        .field("seconds", seconds)
        .key("views")
        .beginArray();
    for (const ViewTiming& t : views) writeViewJson(j, t);
    fmt::print("{}\n", j.endArray().endObject().str());
  } else {
    fmt::print("orbit of {} views of {} in {:.2f} s: converged p50 {} ms, p99 {} ms{}\n", o.orbit,
               p.dataset.name, seconds, ms(percentile(converged, 50)),
               ms(percentile(converged, 99)),
               reconnects ? fmt::format(", {} reconnection(s)", reconnects) : std::string());
  }
  p.session->close();
  return 0;
}

int runBench(const ClientOptions& o) {
  Prepared p = prepare(o, true);
  ViewerSession& s = *p.session;
  // Let the opened view settle so that the rotation starts from a warm state.
  awaitFinal(s, p.lastStateId);

  // Phase 1: continuous rotation, a camera every 33 ms (one turn in the
  // rotation time), every frame acknowledged as it arrives.
  std::map<std::uint32_t, Clock::time_point> pending;  // cameras not yet answered
  std::vector<double> rotationFirst, frameBytes, renderMs, encodeMs;
  std::uint64_t rotationFrames = 0;
  const auto rotation =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(o.seconds));
  const Clock::time_point start = Clock::now(), end = start + rotation;
  const double steps = std::max(1.0, o.seconds * 1000.0 / double(kRotationPeriod.count()));
  Clock::time_point nextSend = start;
  int step = 0;
  std::uint32_t lastCamera = 0;
  auto record = [&](const ReceivedFrame& f) {
    renderMs.push_back(f.header.renderMs);
    encodeMs.push_back(f.header.encodeMs);
  };
  while (Clock::now() < end) {
    if (Clock::now() >= nextSend) {
      lastCamera = s.send(orbitCamera(p.dataset, step++, steps));
      pending[lastCamera] = s.sentAt(lastCamera);
      nextSend += kRotationPeriod;
    }
    std::optional<ReceivedFrame> f = s.nextFrame(std::min(nextSend, end));
    if (!f) continue;
    ++rotationFrames;
    frameBytes.push_back(double(f->payload.size()));
    record(*f);
    if (auto it = pending.find(f->header.requestId); it != pending.end()) {
      rotationFirst.push_back(millisecondsBetween(it->second, f->receivedAt));
      // Older cameras were replaced (latest wins) and never get a frame.
      pending.erase(pending.begin(), std::next(it));
    }
  }
  const double rotationSeconds = millisecondsBetween(start, Clock::now()) / 1000;
  // The last rotation camera converges before the still measurements start.
  if (lastCamera) awaitFinal(s, lastCamera);

  // Phase 2: still cameras, each waited for until its final frame.
  std::vector<double> stillFirst, converged;
  std::uint64_t stillFrames = s.framesReceived();
  FrameSaver saver(o.outDir);
  for (int i = 0; i < o.stillViews; ++i) {
    const CameraMsg camera = orbitCamera(p.dataset, i + 0.5, o.stillViews);
    const std::uint32_t id = s.send(camera);
    ViewTiming t;
    t.id = id;
    t.camera = camera;
    const Clock::time_point sent = s.sentAt(id);
    t.final = s.waitFinal(id, [&](const ReceivedFrame& f) {
      record(f);
      if (f.header.requestId == id && t.frames++ == 0) {
        t.firstFrameMs = millisecondsBetween(sent, f.receivedAt);
      }
    });
    t.convergedMs = millisecondsBetween(sent, t.final.receivedAt);
    stillFirst.push_back(t.firstFrameMs);
    converged.push_back(t.convergedMs);
    saver.save(t);
  }
  stillFrames = s.framesReceived() - stillFrames;
  saver.writeIndex(p.dataset);
  p.session->close();

  std::vector<double> allFirst = rotationFirst;
  allFirst.insert(allFirst.end(), stillFirst.begin(), stillFirst.end());
  const double fps = rotationSeconds > 0 ? double(rotationFrames) / rotationSeconds : kNaN;
  if (o.json) {
    JsonWriter j;
    j.beginObject()
        .field("dataset", p.dataset.name)
        .field("frames", rotationFrames)
        .field("fps", fps)
        .field("bytes_per_frame", mean(frameBytes))
        .field("first_frame_ms_p50", percentile(allFirst, 50))
        .field("first_frame_ms_p99", percentile(allFirst, 99))
        .field("converged_ms_p50", percentile(converged, 50))
        .field("converged_ms_p99", percentile(converged, 99))
        .field("encode_ms_p50", float(percentile(encodeMs, 50)))
        .field("render_ms_p50", float(percentile(renderMs, 50)))
        .field("rotation_seconds", rotationSeconds)
        .field("rotation_cameras", step)
        .field("rotation_first_frame_ms_p50", percentile(rotationFirst, 50))
        .field("rotation_first_frame_ms_p99", percentile(rotationFirst, 99))
        .field("still_views", o.stillViews)
        .field("still_frames", stillFrames)
        .field("still_first_frame_ms_p50", percentile(stillFirst, 50))
        .field("still_first_frame_ms_p99", percentile(stillFirst, 99));
    fmt::print("{}\n", j.endObject().str());
    return 0;
  }
  fmt::print("volstream-client bench: {} ({} {}), {:.1f} s rotation ({} cameras), {} still views\n",
             p.dataset.name, dimsText(p.dataset), p.dataset.type, rotationSeconds, step,
             o.stillViews);
  fmt::print("{:<28} {:>12} {:>12}\n", "metric", "p50", "p99");
  auto row = [](const char* name, const std::vector<double>& v) {
    fmt::print("{:<28} {:>12} {:>12}\n", name, ms(percentile(v, 50)), ms(percentile(v, 99)));
  };
  row("first frame, rotation (ms)", rotationFirst);
  row("first frame, still (ms)", stillFirst);
  row("converged, still (ms)", converged);
  row("render (ms)", renderMs);
  row("encode (ms)", encodeMs);
  fmt::print("{:<28} {:>12}\n", "frames (rotation)", rotationFrames);
  fmt::print("{:<28} {:>12.1f}\n", "fps (rotation)", fps);
  fmt::print("{:<28} {:>12.0f}\n", "bytes per frame (rotation)", mean(frameBytes));
  return 0;
}

}  // namespace

int runClient(const ClientOptions& o) {
  if (o.bench) return runBench(o);
  if (o.orbit > 0) return runOrbit(o);
  return runList(o);
}

}  // namespace volstream::client
