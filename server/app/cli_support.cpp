#include "cli_support.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <sstream>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

namespace volstream::app {

using brickstore::Errc;
using brickstore::Error;

void InputArgs::addTo(CLI::App& cmd) {
  cmd.add_option("INPUT", input,
                 "Volume: a .nii/.nii.gz, .vdb, .nhdr/.mhd, raw file (with --dims/--type), "
                 "a folder or printf pattern of TIFF/PNG slices, or phantom:KIND:XxYxZ[:TYPE] "
                 "(KIND: shepp-logan, marschner-lobb, cloud)")
      ->required();
  cmd.add_option("--dims", dims, "Raw input: dimensions X Y Z")->expected(3);
  cmd.add_option("--type", type, "Raw input: voxel type u8|u16|i16|f32");
  cmd.add_option("--endian", endian, "Raw input: byte order little|big")
      ->check(CLI::IsMember({"little", "big"}));
  cmd.add_option("--spacing", spacing, "Voxel spacing X Y Z (overrides the file's)")->expected(3);
  cmd.add_option("--header-bytes", headerBytes, "Raw input: bytes to skip before the voxels");
}

brickstore::ImportOptions InputArgs::options() const {
  brickstore::ImportOptions o;
  if (!dims.empty()) o.dims = brickstore::Dims{dims[0], dims[1], dims[2]};
  if (!type.empty()) {
    o.type = codec::parseVoxelType(type);
    if (!o.type)
      throw Error(
          Errc::kInvalidArgument,
          fmt::format("--type: unknown voxel type '{}' (accepted: u8, u16, i16, f32)", type));
  }
  o.endian = endian == "big" ? brickstore::Endian::kBig : brickstore::Endian::kLittle;
  if (!spacing.empty()) {
    for (double s : spacing)
      if (!(s > 0) || !std::isfinite(s))
        throw Error(Errc::kInvalidArgument,
                    fmt::format("--spacing: {} is not a positive finite number", s));
    o.spacing = std::array<double, 3>{spacing[0], spacing[1], spacing[2]};
  }
  o.headerBytes = headerBytes;
  return o;
}

void CodecArgs::addTo(CLI::App& cmd) {
  cmd.add_option("--level", level, "zstd: compression level");
  cmd.add_option("--max-error", maxError,
                 "wavelet, auto: max abs error per voxel (a guarantee for every voxel)");
  cmd.add_option("--psnr", psnr,
                 "wavelet: target PSNR in dB of the whole volume (level 0, every voxel, "
                 "peak = the volume's value range), met within [P, P+0.5] by one quantiser "
                 "step; `info` shows what each level got");
  cmd.add_option("--codebook", codebook, "vq: codebook entries (256, 1024, 4096)");
  cmd.add_option("--tolerance", tolerance, "zfp: fixed-accuracy tolerance");
  cmd.add_option("--rate", rate, "zfp: fixed rate in bits per voxel");
  cmd.add_option("--param", extra, "Any codec parameter as NAME=VALUE (repeatable)");
}

codec::CodecParams CodecArgs::params() const {
  codec::CodecParams p;
  auto set = [&](const char* name, const std::optional<std::string>& v) {
    if (v) p[name] = *v;
  };
  set("level", level);
  set("max_error", maxError);
  set("psnr", psnr);
  set("codebook", codebook);
  set("tolerance", tolerance);
  set("rate", rate);
  for (const std::string& kv : extra) {
    const auto eq = kv.find('=');
    if (eq == std::string::npos || eq == 0)
      throw Error(Errc::kInvalidArgument,
                  fmt::format("--param: expected NAME=VALUE, got '{}'", kv));
    p[kv.substr(0, eq)] = kv.substr(eq + 1);
  }
  return p;
}

ProgressBar::ProgressBar(std::string label, std::uint64_t total, std::string unit, double unitScale)
    : label_(std::move(label)),
      unit_(std::move(unit)),
      total_(total),
      unitScale_(unitScale),
      tty_(::isatty(STDERR_FILENO) != 0),
      start_(std::chrono::steady_clock::now()),
      lastDraw_(start_) {}

ProgressBar::~ProgressBar() {
  finish();
}

void ProgressBar::update(std::uint64_t done) {
  done_ = done;
  const auto now = std::chrono::steady_clock::now();
  if (tty_) {
    if (now - lastDraw_ < std::chrono::milliseconds(100)) return;
    lastDraw_ = now;
    draw(false);
  }
}

void ProgressBar::finish() {
  if (finished_) return;
  finished_ = true;
  if (tty_) draw(true);
}

void ProgressBar::draw(bool final) {
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  const double frac = total_ ? std::min(1.0, double(done_) / double(total_)) : 1.0;
  const double rate = elapsed > 0 ? double(done_) * unitScale_ / elapsed : 0.0;
  const double eta = frac > 0 ? elapsed * (1.0 - frac) / frac : 0.0;
  constexpr int kWidth = 30;
  const int filled = int(frac * kWidth);
  std::string bar(std::size_t(filled), '#');
  bar.append(std::size_t(kWidth - filled), '.');
  const std::string line =
      fmt::format("{} [{}] {:5.1f}%  {:.1f} {}/s  {}", label_, bar, 100.0 * frac, rate, unit_,
                  final ? fmt::format("took {:.1f}s", elapsed) : fmt::format("eta {:.0f}s", eta));
  std::fprintf(stderr, "\r%s\x1b[K%s", line.c_str(), final ? "\n" : "");
  std::fflush(stderr);
}

std::string formatBytes(double bytes) {
  const char* units[] = {"B", "KiB", "MiB", "GiB", "TiB"};
  int u = 0;
  while (bytes >= 1024.0 && u < 4) {
    bytes /= 1024.0;
    ++u;
  }
  return u == 0 ? fmt::format("{:.0f} B", bytes) : fmt::format("{:.1f} {}", bytes, units[u]);
}

std::uint64_t peakRssBytes() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stoull(line.substr(6)) * 1024;
  return 0;
}

double processAgeSeconds() {
  // Field 22 of /proc/self/stat is the start time in clock ticks since boot;
  // the command name (field 2) is in parentheses and may hold spaces.
  std::ifstream statFile("/proc/self/stat");
  std::string stat((std::istreambuf_iterator<char>(statFile)), std::istreambuf_iterator<char>());
  std::ifstream uptimeFile("/proc/uptime");
  double uptime = 0;
  const std::size_t close = stat.rfind(')');
  if (!(uptimeFile >> uptime) || close == std::string::npos) return 0;
  std::istringstream fields(stat.substr(close + 2));
  std::string field;
  for (int i = 3; i < 22 && fields >> field; ++i) {
  }
  unsigned long long startTicks = 0;
  if (!(fields >> startTicks)) return 0;
  return std::max(0.0, uptime - double(startTicks) / double(sysconf(_SC_CLK_TCK)));
}

}  // namespace volstream::app
