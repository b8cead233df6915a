// volstream import-info INPUT [--json]: what a volume is, without building anything.
#include <cmath>
#include <cstdio>
#include <memory>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <volstream/brickstore/importer.h>
#include <volstream/brickstore/volume_stats.h>

#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

std::string sparkline(const std::vector<std::uint64_t>& histogram) {
  // Log-scaled so that a dominant background bin does not flatten the rest.
  static const char* kBars[] = {" ", "▁", "▂", "▃", "▄", "▅", "▆", "▇", "█"};
  double top = 0;
  for (auto c : histogram) top = std::max(top, std::log1p(double(c)));
  std::string out;
  for (auto c : histogram)
    out += kBars[top > 0 ? int(std::round(8 * std::log1p(double(c)) / top)) : 0];
  return out;
}

struct ImportInfoArgs {
  InputArgs input;
  bool json = false;
  bool quiet = false;
};

int runImportInfo(const ImportInfoArgs& args) {
  const auto registry = brickstore::ImporterRegistry::withBuiltins();
  std::unique_ptr<brickstore::VolumeSource> source =
      registry.open(args.input.input, args.input.options());
  const brickstore::VolumeDesc& d = source->desc();

  std::unique_ptr<ProgressBar> bar;
  if (!args.quiet && !args.json)
    bar = std::make_unique<ProgressBar>(
        "scanning", d.totalBytes() * (d.type == codec::VoxelType::kF32 ? 2 : 1));
  const double bytesPerVoxel = double(codec::bytesPerVoxel(d.type));
  const brickstore::VolumeStats s =
      brickstore::computeVolumeStats(*source, 64u << 20, [&](std::uint64_t done, std::uint64_t) {
        if (bar) bar->update(std::uint64_t(double(done) * bytesPerVoxel));
      });
  if (bar) bar->finish();

  if (args.json) {
    nlohmann::json j;
    j["input"] = args.input.input;
    j["format"] = d.format;
    j["dims"] = {d.dims.x, d.dims.y, d.dims.z};
    j["type"] = std::string(codec::toString(d.type));
    j["spacing"] = {d.spacing[0], d.spacing[1], d.spacing[2]};
    j["bytes"] = d.totalBytes();
    j["min"] = s.min;
    j["max"] = s.max;
    j["mean"] = s.mean;
    j["finite_count"] = s.finiteCount;
    j["nan_count"] = s.nanCount;
    j["inf_count"] = s.infCount;
    j["quantiles"] = {
        {"p01", s.quantile(0.01)}, {"p50", s.quantile(0.5)}, {"p99", s.quantile(0.99)}};
    j["histogram"] = s.histogram;
    if (d.background) j["background"] = *d.background;
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  fmt::print("input      {} ({})\n", d.source, d.format);
  fmt::print("dims       {} x {} x {}  ({:.1f} M voxels, {})\n", d.dims.x, d.dims.y, d.dims.z,
             double(d.dims.voxelCount()) / 1e6, formatBytes(double(d.totalBytes())));
  fmt::print("type       {}\n", codec::toString(d.type));
  fmt::print("spacing    {} x {} x {}\n", d.spacing[0], d.spacing[1], d.spacing[2]);
  fmt::print("range      {:g} .. {:g}   mean {:.4g}\n", s.min, s.max, s.mean);
  fmt::print("quantiles  p1 {:.4g}   p50 {:.4g}   p99 {:.4g}\n", s.quantile(0.01), s.quantile(0.5),
             s.quantile(0.99));
  fmt::print("nan/inf    {} / {}\n", s.nanCount, s.infCount);
  if (d.background) fmt::print("background {:g}\n", *d.background);
  fmt::print("histogram  |{}|  ({} bins, log scale, {:g} .. {:g})\n", sparkline(s.histogram),
             s.histogram.size(), s.min, s.max);
  return 0;
}

}  // namespace

Command addImportInfoCommand(CLI::App& app) {
  auto args = std::make_shared<ImportInfoArgs>();
  CLI::App* cmd = app.add_subcommand(
      "import-info", "Print a volume's dims, type, spacing, value range, histogram, NaN/Inf count");
  args->input.addTo(*cmd);
  cmd->add_flag("--json", args->json, "Print JSON (dims, type, spacing, min, max, nan_count, ...)");
  cmd->add_flag("-q,--quiet", args->quiet, "No progress bar");
  return {cmd, [args] { return runImportInfo(*args); }};
}

}  // namespace volstream::app
