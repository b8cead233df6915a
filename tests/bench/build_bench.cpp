// build_bench: brick-store build throughput against the time to read the input
// once (the I/O floor), peak RSS, bytes on disk, random brick read latency from
// a cold and a warm page cache, and peak RSS as a function of depth. Not a test.
//
//   build_bench [--edge N] [--mri PATH] [--skip-depth] [--huge SPEC] [--dir DIR]
//               [--rows raw,zstd-1,zstd-9] [--threads N] [--repeat N] [--skip-mri]
//               [--skip-latency]
//
// Each build runs in a child process so that its peak RSS (wait4 ru_maxrss) and
// user CPU time are its own; the baseline RSS of an idle child (shared
// libraries) is printed too. With --repeat N each row is built N times and the
// median wall time (with that run's CPU time and RSS) is printed, against the
// median of N reads.
#include <fcntl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/importer.h>
#include <volstream/brickstore/store.h>

#include "bench_support.h"

namespace bs = volstream::brickstore;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double since(Clock::time_point t) {
  return volstream::testing::secondsSince(t);
}

struct ChildResult {
  double seconds = 0;
  double peakRssMb = 0;
  double userSeconds = 0;  ///< user CPU time of the child, all its threads
  bool ok = false;
};

// Runs fn() in a forked child; returns its wall time, peak RSS and CPU time.
template <typename F>
ChildResult inChild(F&& fn) {
  const auto t = Clock::now();
  const pid_t pid = ::fork();
  if (pid == 0) {
    try {
      fn();
    } catch (const std::exception& e) {
      fmt::print(stderr, "error: {}\n", e.what());
      ::_exit(1);
    }
    ::_exit(0);
  }
  int status = 0;
  rusage ru{};
  ::wait4(pid, &status, 0, &ru);
  return {since(t), double(ru.ru_maxrss) / 1024.0,
          double(ru.ru_utime.tv_sec) + double(ru.ru_utime.tv_usec) * 1e-6,
          WIFEXITED(status) && WEXITSTATUS(status) == 0};
}

/// What to build and how often.
struct BenchConfig {
  std::vector<std::string> rows = {"raw", "zstd-1", "zstd-9"};
  int threads = 0;  ///< BuildOptions::threads (0: all cores)
  int repeat = 1;
  bool latency = true;
};

// The run of median wall time among `runs` (all of which succeeded).
ChildResult median(std::vector<ChildResult> runs) {
  std::sort(runs.begin(), runs.end(),
            [](const ChildResult& a, const ChildResult& b) { return a.seconds < b.seconds; });
  return runs[runs.size() / 2];
}

double readOnceSeconds(const std::string& input) {
  const auto registry = bs::ImporterRegistry::withBuiltins();
  auto src = registry.open(input);
  const auto t = Clock::now();
  std::uint64_t sink = 0;
  bs::forEachSlab(*src, 32u << 20,
                  [&](std::uint64_t, std::uint64_t, auto b) { sink += std::uint64_t(b[0]); });
  if (sink == 1) std::puts("");
  return since(t);
}

struct Latency {
  double p50Us = 0, p99Us = 0;
};

Latency randomReadLatency(const std::string& path, bool cold, int samples) {
  auto store = bs::Store::open(path);
  const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  std::vector<bs::BrickKey> keys;
  for (std::uint64_t n = 0; n < store->layout().totalBricks(); ++n)
    if (!store->info(n).empty()) keys.push_back(store->layout().keyAt(n));
  std::mt19937_64 rng(42);
  std::vector<std::byte> out(store->brickShape().byteSize());
  if (!cold)
    for (const auto& k : keys) (void)store->readBrick(k, codecs, out);  // warm every page
  const int fd = ::open(path.c_str(), O_RDONLY);
  std::vector<double> us;
  for (int s = 0; s < samples && !keys.empty(); ++s) {
    if (cold) ::posix_fadvise(fd, 0, 0, POSIX_FADV_DONTNEED);  // drop the file's cached pages
    const auto& key = keys[rng() % keys.size()];
    const auto t = Clock::now();
    if (store->readBrick(key, codecs, out))
      fmt::print(stderr, "read of {} failed\n", key.toString());
    us.push_back(since(t) * 1e6);
  }
  ::close(fd);
  std::sort(us.begin(), us.end());
  if (us.empty()) return {};
  return {us[us.size() / 2], us[std::min(us.size() - 1, us.size() * 99 / 100)]};
}

void benchInput(const std::string& input, const fs::path& dir, const BenchConfig& config) {
  const auto registry = bs::ImporterRegistry::withBuiltins();
  const std::uint64_t bytes = registry.open(input)->desc().totalBytes();
  readOnceSeconds(input);  // warm the page cache for file inputs
  std::vector<double> floors;
  for (int rep = 0; rep < std::max(1, config.repeat); ++rep)
    floors.push_back(readOnceSeconds(input));
  std::sort(floors.begin(), floors.end());
  const double floorS = floors[floors.size() / 2];  // the median, as for the builds
  fmt::print("\n{}: {:.0f} MB; reading it once (the I/O floor) takes {:.2f} s = {:.0f} MB/s\n",
             input, double(bytes) / 1e6, floorS, double(bytes) / 1e6 / floorS);
  fmt::print("threads: {}; {} run(s) per row, median wall time\n",
             config.threads > 0 ? fmt::format("{}", config.threads) : std::string("all cores"),
             config.repeat);
  fmt::print("{:<10} {:>8} {:>9} {:>10} {:>8} {:>10} {:>10} {:>8} {:>10} {:>10} {:>10} {:>10}\n",
             "codec", "build s", "MB/s", "x floor", "user s", "peak RSS", "store MB", "ratio",
             "cold p50", "cold p99", "warm p50", "warm p99");
  struct Setting {
    const char* row;   // --rows name
    const char* name;  // as printed
    const char* codec;
    const char* level;
  };
  for (const Setting& s :
       {Setting{"raw", "raw", "raw", nullptr}, Setting{"zstd-1", "zstd -1", "zstd", "1"},
        Setting{"zstd-9", "zstd -9", "zstd", "9"}}) {
    if (std::find(config.rows.begin(), config.rows.end(), s.row) == config.rows.end()) continue;
    const std::string out = (dir / "bench.vbs").string();
    std::vector<ChildResult> runs;
    for (int rep = 0; rep < std::max(1, config.repeat); ++rep) {
      runs.push_back(inChild([&] {
        auto src = bs::ImporterRegistry::withBuiltins().open(input);
        bs::BuildOptions o;
        o.codec = s.codec;
        o.threads = config.threads;
        if (s.level) o.codecParams["level"] = s.level;
        bs::buildStore(*src, out, o, volstream::codec::CodecRegistry::withBuiltins());
      }));
      if (!runs.back().ok) break;
    }
    if (!runs.back().ok) {
      fmt::print("{:<10} build failed\n", s.name);
      continue;
    }
    const ChildResult r = median(runs);
    const double storeMb = double(fs::file_size(out)) / 1e6;
    const Latency cold = config.latency ? randomReadLatency(out, true, 300) : Latency{};
    const Latency warm = config.latency ? randomReadLatency(out, false, 3000) : Latency{};
    fmt::print(
        "{:<10} {:>8.2f} {:>9.1f} {:>10.2f} {:>8.2f} {:>7.0f} MB {:>10.1f} {:>7.2f}: {:>7.0f} us "
        "{:>7.0f} us {:>7.0f} us {:>7.0f} us\n",
        s.name, r.seconds, double(bytes) / 1e6 / r.seconds, r.seconds / floorS, r.userSeconds,
        r.peakRssMb, storeMb, double(bytes) / 1e6 / storeMb, cold.p50Us, cold.p99Us, warm.p50Us,
        warm.p99Us);
    fs::remove(out);
  }
}

std::vector<std::string> splitList(const std::string& list) {
  std::vector<std::string> out;
  std::size_t begin = 0;
  for (std::size_t comma; (comma = list.find(',', begin)) != std::string::npos; begin = comma + 1)
    out.push_back(list.substr(begin, comma - begin));
  out.push_back(list.substr(begin));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  std::uint64_t edge = 1024;
  std::string mri = "/usr/share/mricron/templates/ch2better.nii.gz";
  std::string huge;
  bool depth = true, withMri = true;
  BenchConfig config;
  fs::path dir = fs::temp_directory_path() / "volstream-build-bench";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--edge" && i + 1 < argc)
      edge = std::stoull(argv[++i]);
    else if (a == "--mri" && i + 1 < argc)
      mri = argv[++i];
    else if (a == "--huge" && i + 1 < argc)
      huge = argv[++i];
    else if (a == "--skip-depth")
      depth = false;
    else if (a == "--dir" && i + 1 < argc)
      dir = argv[++i];
    else if (a == "--rows" && i + 1 < argc)
      config.rows = splitList(argv[++i]);
    else if (a == "--threads" && i + 1 < argc)
      config.threads = std::stoi(argv[++i]);
    else if (a == "--repeat" && i + 1 < argc)
      config.repeat = std::stoi(argv[++i]);
    else if (a == "--skip-mri")
      withMri = false;
    else if (a == "--skip-latency")
      config.latency = false;
    else {
      fmt::print(stderr,
                 "usage: build_bench [--edge N] [--mri PATH] [--skip-depth] [--huge SPEC] [--dir "
                 "DIR] [--rows raw,zstd-1,zstd-9] [--threads N] [--repeat N] [--skip-mri] "
                 "[--skip-latency]\n");
      return 2;
    }
  }
  fs::create_directories(dir);
  const ChildResult idle = inChild([] {});
  fmt::print("build_bench: {} threads; idle child peak RSS {:.0f} MB (shared libraries)\n",
             std::thread::hardware_concurrency(), idle.peakRssMb);

  benchInput(fmt::format("phantom:shepp-logan:{0}x{0}x{0}:u16", edge), dir, config);
  if (withMri && fs::exists(mri)) benchInput(mri, dir, config);

  if (depth) {
    fmt::print("\npeak RSS against depth (zstd, brick 32, memory limit 1024 MB)\n");
    double first = 0;
    for (std::uint64_t z : {512u, 4096u}) {
      const std::string spec = fmt::format("phantom:cloud:512x512x{}:u8", z);
      const ChildResult r = inChild([&] {
        auto src = bs::ImporterRegistry::withBuiltins().open(spec);
        bs::buildStore(*src, (dir / "depth.vbs").string(), {},
                       volstream::codec::CodecRegistry::withBuiltins());
      });
      if (first == 0) first = r.peakRssMb;
      fmt::print(
          "  {:<32} {:6.1f} s  user {:6.1f} s  peak RSS {:5.0f} MB  ({:.2f}x the 512-deep build)\n",
          spec, r.seconds, r.userSeconds, r.peakRssMb, r.peakRssMb / first);
    }
    fs::remove(dir / "depth.vbs");
  }
  if (!huge.empty()) {
    const std::string out = (dir / "huge.vbs").string();
    fmt::print(
        "\nout-of-core build of {} (zstd, --no-errors, background 0, memory limit 2048 MB)\n",
        huge);
    const ChildResult r = inChild([&] {
      auto src = bs::ImporterRegistry::withBuiltins().open(huge);
      bs::BuildOptions o;
      o.background = 0;
      o.measureErrors = false;
      o.memoryLimitBytes = 2048ull << 20;
      o.threads = config.threads;
      bs::buildStore(*src, out, o, volstream::codec::CodecRegistry::withBuiltins());
    });
    const auto bytes = bs::ImporterRegistry::withBuiltins().open(huge)->desc().totalBytes();
    const double floorS = readOnceSeconds(huge);
    fmt::print(
        "  {:.0f} s ({:.2f}x the read-once floor of {:.0f} s), user {:.0f} s, peak RSS {:.0f} MB, "
        "input {:.1f} GB, store {:.1f} MB\n",
        r.seconds, r.seconds / floorS, floorS, r.userSeconds, r.peakRssMb, double(bytes) / 1e9,
        r.ok ? double(fs::file_size(out)) / 1e6 : 0.0);
  }
  fs::remove_all(dir);
  return 0;
}
