// The soak run shared by the server test (16 clients, 60 s) and the soak
// benchmark (tests/bench/soak_bench.cpp: 64 clients, 10 minutes): clients on
// loopback rotate the camera and switch presets at random against a running
// Server, and every second the process's resident set and live heap and the
// server's GPU and CPU cache (its `stats` reply) are sampled.
#pragma once

#include <malloc.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
// The sanitizer runtimes' allocator statistics (sanitizer/allocator_interface.h,
// which gcc does not install).
extern "C" std::size_t __sanitizer_get_current_allocated_bytes();
#define VS_SOAK_SANITIZER_HEAP 1
#endif

#include <volstream/protocol/messages.h>

#include "ws_test_client.h"

namespace volstream::testing {

/// Resident set of this process in bytes (VmRSS), 0 if unknown.
inline double residentBytes() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) * 1024.0;
  return 0.0;
}

/// Bytes the program has allocated and not freed: the sanitizer allocator's
/// count under ASan/TSan (its quarantine and shadow memory make the resident
/// set grow for a while although nothing leaks), else glibc's (mallinfo2).
inline double liveHeapBytes() {
#ifdef VS_SOAK_SANITIZER_HEAP
  return double(__sanitizer_get_current_allocated_bytes());
#else
  // mallinfo2 sees the main arena only; malloc_info's closing totals cover
  // every arena: in use = system current - free (fast + rest) + mmapped.
  char* text = nullptr;
  std::size_t size = 0;
  FILE* f = ::open_memstream(&text, &size);
  if (!f) return 0;
  ::malloc_info(0, f);
  std::fclose(f);
  const std::string xml(text, size);
  std::free(text);
  auto lastSize = [&](const std::string& tag) {
    const auto at = xml.rfind(tag);
    if (at == std::string::npos) return 0.0;
    const auto value = xml.find("size=\"", at);
    return value == std::string::npos ? 0.0 : std::atof(xml.c_str() + value + 6);
  };
  return lastSize("<system type=\"current\"") - lastSize("<total type=\"fast\"") -
         lastSize("<total type=\"rest\"") + lastSize("<total type=\"mmap\"");
#endif
}

struct SoakOptions {
  std::uint16_t port = 0;
  int clients = 16;
  std::chrono::milliseconds duration{60000};
  int imageEdge = 64;
  /// Each client waits up to this long (uniformly random) between changes.
  std::chrono::milliseconds maxPause{200};
  /// One camera change in `holdOneIn` is followed by holding still until the
  /// view's final frame arrives (or `maxHold` passes), as a user who stops
  /// to look: refinement then asks for the fine bricks. 0: never hold.
  int holdOneIn = 4;
  std::chrono::milliseconds maxHold{4000};
};

struct SoakSample {
  double seconds = 0, residentBytes = 0, heapBytes = 0;
  protocol::StatsReply stats;
};

struct SoakResult {
  std::vector<SoakSample> samples;  ///< one a second
  std::vector<int> framesPerClient;
  std::vector<double> firstFrameMs;   ///< camera sent -> the first frame answering it
  std::vector<std::string> failures;  ///< one per client or sampler that failed ("" if none)
  std::uint64_t errors = 0;           ///< `error` messages received by any client
  std::uint64_t cameras = 0;
  std::uint64_t holds = 0;        ///< camera changes followed by holding still
  std::uint64_t finalFrames = 0;  ///< holds that ended with the view's final frame

  /// Nearest-rank percentile of firstFrameMs; 0 without samples.
  double latencyPercentile(double p) const {
    if (firstFrameMs.empty()) return 0;
    std::vector<double> v = firstFrameMs;
    std::sort(v.begin(), v.end());
    const auto rank = std::size_t(std::ceil(p / 100.0 * double(v.size())));
    return v[std::min(v.size(), std::max<std::size_t>(rank, 1)) - 1];
  }
  /// The largest growth of `field` from the first sample at or after
  /// `warmupSeconds` to any later sample (0 with fewer samples).
  template <typename Field>
  double growthAfter(double warmupSeconds, Field field) const {
    const SoakSample* base = nullptr;
    double most = 0;
    for (const SoakSample& s : samples) {
      if (s.seconds < warmupSeconds) continue;
      if (!base) base = &s;
      most = std::max(most, field(s) - field(*base));
    }
    return most;
  }
};

namespace soak_detail {

// Protocol over WsTestClient: hello, list, open the first dataset.
inline protocol::Opened openFirst(WsTestClient& ws, std::chrono::milliseconds timeout) {
  auto next = [&]() {
    for (;;) {
      auto m = ws.next(timeout);
      if (!m) throw std::runtime_error("no reply from the server");
      if (!m->binary) return protocol::parseServerMessage(m->text);
    }
  };
  auto send = [&](protocol::ClientBody body, std::uint32_t id) {
    ws.sendText(protocol::encode(protocol::ClientMessage{id, std::move(body)}));
  };
  send(protocol::Hello{}, 1);
  if (!std::holds_alternative<protocol::Welcome>(next().body))
    throw std::runtime_error("no welcome");
  send(protocol::ListDatasets{}, 2);
  const auto list = next();
  const auto& datasets = std::get<protocol::Datasets>(list.body).datasets;
  if (datasets.empty()) throw std::runtime_error("no dataset");
  send(protocol::Open{datasets.front().name}, 3);
  const auto opened = next();
  if (!std::holds_alternative<protocol::Opened>(opened.body)) throw std::runtime_error("no opened");
  return std::get<protocol::Opened>(opened.body);
}

inline protocol::CameraMsg orbitCamera(const protocol::Opened& o, double angleDeg) {
  protocol::CameraMsg c = o.camera;
  const double dx = c.eye[0] - c.target[0], dy = c.eye[1] - c.target[1];
  const double r = std::sqrt(dx * dx + dy * dy), a = angleDeg * 3.14159265358979 / 180.0;
  c.eye = {c.target[0] + r * std::cos(a), c.target[1] + r * std::sin(a), c.eye[2]};
  return c;
}

}  // namespace soak_detail

/// Runs the soak against a server on 127.0.0.1:options.port and returns what
/// it saw. Never throws; failures are in the result.
inline SoakResult runSoak(const SoakOptions& options) {
  using namespace std::chrono_literals;
  using Clock = std::chrono::steady_clock;
  SoakResult result;
  result.framesPerClient.assign(std::size_t(options.clients), 0);
  result.failures.assign(std::size_t(options.clients) + 1, "");
  std::atomic<bool> stop{false};
  std::mutex mutex;  // result.firstFrameMs, errors, cameras, holds, finalFrames
  const Clock::time_point start = Clock::now();

  auto client = [&](int c) {
    try {
      WsTestClient ws;
      if (!ws.connect(options.port)) throw std::runtime_error("cannot connect");
      const protocol::Opened opened = soak_detail::openFirst(ws, 20s);
      auto send = [&](protocol::ClientBody body, std::uint32_t id) {
        ws.sendText(protocol::encode(protocol::ClientMessage{id, std::move(body)}));
      };
      send(protocol::ResizeMsg{protocol::ViewKind::k3d, options.imageEdge, options.imageEdge}, 4);
      std::mt19937 rng{std::uint32_t(c) * 7919u + 1u};
      std::uint32_t id = 10;
      std::map<std::uint32_t, Clock::time_point> pending;  // cameras not yet answered
      std::vector<double> latencies;
      std::uint64_t errors = 0, cameras = 0, holds = 0, finals = 0;
      int frames = 0;
      while (!stop) {
        bool hold = false;
        if (rng() % 8 == 0) {
          protocol::TfMsg tf;
          tf.preset = opened.presets[rng() % opened.presets.size()];
          send(tf, ++id);
        } else {
          send(soak_detail::orbitCamera(opened, double(rng() % 360)), ++id);
          pending[id] = Clock::now();
          ++cameras;
          hold = options.holdOneIn > 0 && rng() % std::uint32_t(options.holdOneIn) == 0;
          holds += hold;
        }
        const std::uint32_t held = id;
        const auto until =
            Clock::now() +
            (hold ? options.maxHold
                  : std::chrono::milliseconds(rng() % std::uint32_t(options.maxPause.count() + 1)));
        while (Clock::now() < until && !stop) {
          auto m = ws.next(20ms);
          if (!m) {
            if (ws.closed()) throw std::runtime_error("the server closed the connection");
            continue;
          }
          if (!m->binary) {
            if (std::holds_alternative<protocol::ErrorMsg>(
                    protocol::parseServerMessage(m->text).body))
              ++errors;
            continue;
          }
          std::size_t offset = 0;
          const protocol::FrameHeader h = protocol::decodeFrame(m->bytes, &offset);
          ++frames;
          ws.sendText(
              protocol::encode(protocol::ClientMessage{std::nullopt, protocol::Ack{h.frameId}}));
          if (auto it = pending.find(h.requestId); it != pending.end()) {
            latencies.push_back(
                std::chrono::duration<double, std::milli>(Clock::now() - it->second).count());
            // Older cameras were replaced (latest wins) and never get a frame.
            pending.erase(pending.begin(), std::next(it));
          }
          if (hold && h.requestId == held && h.kind == protocol::FrameKind::kFinal) {
            ++finals;
            break;
          }
        }
      }
      result.framesPerClient[std::size_t(c)] = frames;
      std::lock_guard lock(mutex);
      result.firstFrameMs.insert(result.firstFrameMs.end(), latencies.begin(), latencies.end());
      result.errors += errors;
      result.cameras += cameras;
      result.holds += holds;
      result.finalFrames += finals;
    } catch (const std::exception& e) {
      result.failures[std::size_t(c)] = e.what();
    }
  };

  // One more session asks for `stats` once a second.
  auto sampler = [&] {
    try {
      WsTestClient ws;
      if (!ws.connect(options.port)) throw std::runtime_error("sampler cannot connect");
      soak_detail::openFirst(ws, 20s);
      std::uint32_t id = 100;
      Clock::time_point next = Clock::now();
      while (!stop) {
        ws.sendText(protocol::encode(protocol::ClientMessage{++id, protocol::StatsRequest{}}));
        SoakSample s;
        s.seconds = std::chrono::duration<double>(Clock::now() - start).count();
        s.residentBytes = residentBytes();
        s.heapBytes = liveHeapBytes();
        for (;;) {
          auto m = ws.next(20s);
          if (!m) throw std::runtime_error("no stats reply in 20 s");
          if (m->binary) continue;
          const auto reply = protocol::parseServerMessage(m->text);
          if (const auto* st = std::get_if<protocol::StatsReply>(&reply.body)) {
            s.stats = *st;
            break;
          }
        }
        result.samples.push_back(s);
        next += 1s;
        while (Clock::now() < next && !stop) std::this_thread::sleep_for(20ms);
      }
    } catch (const std::exception& e) {
      result.failures.back() = e.what();
    }
  };

  std::vector<std::thread> threads;
  for (int c = 0; c < options.clients; ++c) threads.emplace_back(client, c);
  threads.emplace_back(sampler);
  std::this_thread::sleep_for(options.duration);
  stop = true;
  for (auto& t : threads) t.join();
  return result;
}

}  // namespace volstream::testing
