// soak_bench: the server under sustained load. An in-process
// volstream::server::Server (defaults of `volstream serve`, GPU budget set to
// 1/8 of the store's decoded bricks so that it must evict all the time) and N
// WebSocket clients on loopback (tests/support/soak.h: each sends a random
// orbit camera, or 1 in 8 times a random TF preset, then reads and
// acknowledges frames for up to --max-pause ms, or, after one camera in four,
// until that view's final frame arrives (at most 4 s), and again). One more session
// asks for `stats` every second; the process's resident set (VmRSS), its live
// heap (mallinfo2, or the sanitizer allocator's count) and the GPU/CPU cache
// are sampled with it. Not a test (the suite runs the same loop for 60 s with
// 16 clients: Server.SoakSixteenClientsAgainstAStoreEightTimesTheGpuBudget).
//
//   soak_bench [--clients 64] [--seconds 600] [--size 128] [--store PATH |
//              --phantom SPEC] [--max-pause MS] [--csv PATH] [--work-dir DIR]
//
// Prints one line per 10 s (RSS, heap, cache), then the summary: first-frame
// latency p50/p99 over every camera, errors, frames per client, and the growth
// of RSS and heap from the end of the warm-up (the first quarter) to the end
// and to the maximum. --csv writes every sample.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>

#include <fmt/format.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/server/server.h>

#include "bench_support.h"
#include "soak.h"

namespace {

using namespace volstream;

struct Args {
  int clients = 64;
  double seconds = 600;
  int size = 128;
  int maxPauseMs = 200;
  std::string store;
  std::string phantom = "phantom:shepp-logan:256x256x256:u8";
  std::string csv;
  std::string workDir = "/tmp/volstream-soak";
};

[[noreturn]] void usage(const char* why) {
  std::fprintf(stderr,
               "soak_bench: %s\nusage: soak_bench [--clients N] [--seconds S] [--size PX] "
               "[--store PATH | --phantom SPEC] [--max-pause MS] [--csv PATH] [--work-dir DIR]\n",
               why);
  std::exit(2);
}

Args parse(int argc, char** argv) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    const std::string k = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage(("missing value for " + k).c_str());
      return argv[++i];
    };
    if (k == "--clients")
      a.clients = std::stoi(value());
    else if (k == "--seconds")
      a.seconds = std::stod(value());
    else if (k == "--size")
      a.size = std::stoi(value());
    else if (k == "--max-pause")
      a.maxPauseMs = std::stoi(value());
    else if (k == "--store")
      a.store = value();
    else if (k == "--phantom")
      a.phantom = value();
    else if (k == "--csv")
      a.csv = value();
    else if (k == "--work-dir")
      a.workDir = value();
    else if (k == "--help" || k == "-h")
      usage("the server under sustained load");
    else
      usage(("unknown option " + k).c_str());
  }
  if (a.clients < 1 || !(a.seconds > 0) || a.size < 16) usage("bad value");
  return a;
}

std::string ensureStore(const Args& a) {
  if (!a.store.empty()) return a.store;
  std::filesystem::create_directories(a.workDir);
  std::string name = a.phantom;
  for (char& c : name)
    if (c == ':') c = '_';
  const std::string path = a.workDir + "/" + name + ".vbs";
  if (!std::filesystem::exists(path)) {
    std::printf("building %s (once) ...\n", path.c_str());
    auto source = brickstore::makePhantomSource(*brickstore::parsePhantomSpec(a.phantom));
    brickstore::BuildOptions options;
    options.threads = 2;
    brickstore::buildStore(*source, path, options, codec::CodecRegistry::withBuiltins());
  }
  return path;
}

}  // namespace

int main(int argc, char** argv) {
  const Args a = parse(argc, argv);
  const std::string path = ensureStore(a);
  const auto store = brickstore::Store::open(path);
  std::uint64_t decodedBytes = 0;
  for (std::uint32_t l = 0; l < store->header().levelCount; ++l)
    decodedBytes += store->level(int(l)).storedBricks * store->brickShape().byteSize();

  server::ServerConfig config;
  config.datasets.push_back({"soak", path, {}});
  config.port = 0;
  config.webRoot = VS_WEB_ROOT;
  config.maxSessions = std::max(64, a.clients + 1);
  config.gpuBudgetBytes = std::max<std::uint64_t>(decodedBytes / 8, store->brickShape().byteSize());
  server::Server server(config);
  std::thread serving([&] { server.run(); });

  std::printf(
      "soak_bench: %d clients, %.0f s, %dx%d frames; store %s: %.1f MB decoded bricks, GPU "
      "budget %.1f MB (1/8), CPU cache %.0f MB\n",
      a.clients, a.seconds, a.size, a.size, path.c_str(), double(decodedBytes) / 1e6,
      double(config.gpuBudgetBytes) / 1e6, double(config.cpuCacheBytes) / 1e6);
  std::fflush(stdout);
  testing::SoakOptions options;
  options.port = server.port();
  options.clients = a.clients;
  options.imageEdge = a.size;
  options.maxPause = std::chrono::milliseconds(a.maxPauseMs);
  options.duration = std::chrono::milliseconds(std::int64_t(a.seconds * 1000));
  const testing::SoakResult r = testing::runSoak(options);
  server.stop();
  serving.join();

  for (std::size_t i = 0; i < r.samples.size(); i += 10) {
    const auto& s = r.samples[i];
    std::printf(
        "t %5.0f s  RSS %7.1f MB  heap %7.1f MB  GPU %llu/%llu slots  CPU cache %6.1f MB  "
        "frames rendered %llu\n",
        s.seconds, s.residentBytes / 1e6, s.heapBytes / 1e6, (unsigned long long)s.stats.resident,
        (unsigned long long)s.stats.slots, double(s.stats.cpuResidentBytes) / 1e6,
        (unsigned long long)s.stats.framesRendered);
  }
  if (!a.csv.empty()) {
    std::ofstream csv(a.csv);
    csv << "seconds,rss_bytes,heap_bytes,gpu_resident_slots,gpu_slots,cpu_resident_bytes,"
           "frames_rendered,evictions\n";
    for (const auto& s : r.samples)
      csv << s.seconds << ',' << s.residentBytes << ',' << s.heapBytes << ',' << s.stats.resident
          << ',' << s.stats.slots << ',' << s.stats.cpuResidentBytes << ','
          << s.stats.framesRendered << ',' << s.stats.evictions << '\n';
  }
  int failures = 0;
  for (const auto& f : r.failures)
    if (!f.empty()) {
      std::printf("failure: %s\n", f.c_str());
      ++failures;
    }
  const double warmup = a.seconds / 4;
  const auto [lo, hi] = std::minmax_element(r.framesPerClient.begin(), r.framesPerClient.end());
  const double heapGrowth = r.growthAfter(warmup, [](const auto& s) { return s.heapBytes; });
  const double rssGrowth = r.growthAfter(warmup, [](const auto& s) { return s.residentBytes; });
  const auto endOf = [&](auto field) {
    const testing::SoakSample* base = nullptr;
    for (const auto& s : r.samples)
      if (s.seconds >= warmup) {
        base = &s;
        break;
      }
    return base && !r.samples.empty() ? field(r.samples.back()) - field(*base) : 0.0;
  };
  std::printf(
      "summary: %d clients x %.0f s: %llu cameras (%llu held still, %llu reached their final "
      "frame), first frame p50 %.0f ms p99 %.0f ms; errors "
      "%llu, client failures %d; frames per client %d..%d; after the %.0f s warm-up: RSS "
      "+%.1f MB at most (+%.1f MB at the end), live heap +%.1f MB at most (+%.1f MB at the "
      "end); evictions %llu\n",
      a.clients, a.seconds, (unsigned long long)r.cameras, (unsigned long long)r.holds,
      (unsigned long long)r.finalFrames, r.latencyPercentile(50), r.latencyPercentile(99),
      (unsigned long long)r.errors, failures, *lo, *hi, warmup, rssGrowth / 1e6,
      endOf([](const auto& s) { return s.residentBytes; }) / 1e6, heapGrowth / 1e6,
      endOf([](const auto& s) { return s.heapBytes; }) / 1e6,
      r.samples.empty() ? 0ull : (unsigned long long)r.samples.back().stats.evictions);
  return failures == 0 && r.errors == 0 ? 0 : 1;
}
