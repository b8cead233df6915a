// What the benchmarks under tests/bench share: wall time, median and mean of
// repeated measurements, and the process's peak resident set.
#pragma once

#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

namespace volstream::testing {

using BenchClock = std::chrono::steady_clock;

/// Seconds since `t`.
inline double secondsSince(BenchClock::time_point t) {
  return std::chrono::duration<double>(BenchClock::now() - t).count();
}

/// Median (the mean of the middle two for an even count); NaN when empty.
inline double median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/// Arithmetic mean; NaN when empty.
inline double mean(const std::vector<double>& v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  double s = 0;
  for (double x : v) s += x;
  return s / double(v.size());
}

/// Peak resident set of this process in bytes (VmHWM), 0 if unknown.
inline std::uint64_t peakRssBytes() {
  std::ifstream s("/proc/self/status");
  std::string line;
  while (std::getline(s, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stoull(line.substr(6)) * 1024;
  return 0;
}

struct CpuSnapshot {
  double machineBusy = 0;  // CPU-seconds of the whole machine
  double own = 0;          // CPU-seconds of this process (server, llvmpipe, clients)
  BenchClock::time_point at = BenchClock::now();
};

/// The machine's and this process's CPU time now (/proc/stat, getrusage).
inline CpuSnapshot cpuSnapshot() {
  CpuSnapshot s;
  if (std::FILE* f = std::fopen("/proc/stat", "r")) {
    unsigned long long v[8] = {};
    if (std::fscanf(f, "cpu %llu %llu %llu %llu %llu %llu %llu %llu", &v[0], &v[1], &v[2], &v[3],
                    &v[4], &v[5], &v[6], &v[7]) == 8)
      s.machineBusy =
          double(v[0] + v[1] + v[2] + v[5] + v[6] + v[7]) / double(::sysconf(_SC_CLK_TCK));
    std::fclose(f);
  }
  rusage ru{};
  ::getrusage(RUSAGE_SELF, &ru);
  s.own = double(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) +
          1e-6 * double(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
  return s;
}

struct CpuUse {
  double ownCores = 0, otherCores = 0;
};
/// Cores this process and the rest of the machine kept busy between a and b.
inline CpuUse cpuUse(const CpuSnapshot& a, const CpuSnapshot& b) {
  const double wall = std::chrono::duration<double>(b.at - a.at).count();
  if (!(wall > 0)) return {};
  return {(b.own - a.own) / wall, ((b.machineBusy - a.machineBusy) - (b.own - a.own)) / wall};
}

}  // namespace volstream::testing
