// volstream build INPUT -o out.vbs [--brick N] [--apron N] [--codec NAME [codec options]]
//                                  [--threads N] [--memory-limit MB] [--background V]
#include <memory>
#include <optional>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/importer.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/metrics.h>

#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

struct BuildArgs {
  InputArgs input;
  std::string output;
  std::uint32_t brick = 32, apron = 2;
  std::string codec = "zstd";
  CodecArgs codecArgs;
  int threads = 0;
  std::uint64_t memoryLimitMb = 1024;
  std::optional<double> background;
  bool noErrors = false;
  std::uint32_t formatVersion = brickstore::kStoreVersion;
  std::string apronCoding = "auto";
  bool quiet = false;
};

int runBuild(const BuildArgs& args) {
  const auto importers = brickstore::ImporterRegistry::withBuiltins();
  const auto codecs = codec::CodecRegistry::withBuiltins();
  auto source = importers.open(args.input.input, args.input.options());

  brickstore::BuildOptions o;
  o.brickSize = args.brick;
  o.apron = args.apron;
  o.codec = args.codec;
  o.codecParams = args.codecArgs.params();
  o.threads = args.threads;
  o.memoryLimitBytes = args.memoryLimitMb << 20;
  o.background = args.background;
  o.measureErrors = !args.noErrors;
  o.storeVersion = args.formatVersion;
  if (args.apronCoding == "stored") o.apronCoding = brickstore::ApronCoding::kStored;
  if (args.apronCoding == "rebuilt") o.apronCoding = brickstore::ApronCoding::kRebuilt;
  o.metadataSource = args.input.input;

  std::unique_ptr<ProgressBar> bar;
  std::string stage;
  const double bytesPerVoxel = double(codec::bytesPerVoxel(source->desc().type));
  const auto summary = brickstore::buildStore(
      *source, args.output, o, codecs, [&](const brickstore::BuildProgress& p) {
        if (args.quiet) return;
        if (stage != p.stage) {
          if (bar) bar->finish();
          stage = p.stage;
          bar = std::make_unique<ProgressBar>(fmt::format("{:<6}", stage),
                                              std::uint64_t(double(p.total) * bytesPerVoxel));
        }
        bar->update(std::uint64_t(double(p.done) * bytesPerVoxel));
      });
  if (bar) bar->finish();
  const double inMb = double(summary.inputBytes) / 1e6, outMb = double(summary.fileBytes) / 1e6;
  fmt::print(
      "built {}: {:.1f} MB -> {:.1f} MB (ratio {:.2f}:1), {} levels, {} bricks ({} stored, "
      "{} empty = {:.1f}%), {:.1f} MB/s, {:.1f} s, peak RSS {:.0f} MB\n",
      args.output, inMb, outMb, inMb / std::max(outMb, 1e-9), summary.levels, summary.bricksTotal,
      summary.bricksStored, summary.bricksEmpty,
      100.0 * double(summary.bricksEmpty) / double(summary.bricksTotal),
      inMb / std::max(summary.seconds, 1e-9), summary.seconds, double(peakRssBytes()) / 1e6);
  if (summary.level0MaxError > 0)
    fmt::print("level 0: PSNR {:.2f} dB (peak {:g}, RMS error {:.4g}), max error {:.4g}\n",
               codec::psnrDb(summary.valueMax - summary.valueMin, summary.level0RmsError),
               summary.valueMax - summary.valueMin, summary.level0RmsError, summary.level0MaxError);
  return 0;
}

}  // namespace

Command addBuildCommand(CLI::App& app) {
  auto args = std::make_shared<BuildArgs>();
  CLI::App* cmd = app.add_subcommand(
      "build", "Build a brick store (octree of overlapping compressed bricks) from a volume");
  args->input.addTo(*cmd);
  cmd->add_option("-o,--output", args->output, "Output store (.vbs)")->required();
  cmd->add_option("--brick", args->brick, "Brick interior edge B, a power of two (default 32)");
  cmd->add_option("--apron", args->apron, "Apron voxels per side (default 2)");
  cmd->add_option(
      "--codec", args->codec,
      "Brick codec: " +
          fmt::format("{}", fmt::join(codec::CodecRegistry::withBuiltins().ids(), ", ")) +
          " (default zstd), or auto: with --max-error E, per brick the smallest of wavelet, zfp "
          "and zstd within E (info shows the mix)");
  args->codecArgs.addTo(*cmd);
  cmd->add_option("--threads", args->threads, "Encoder threads (default: all cores)");
  cmd->add_option("--memory-limit", args->memoryLimitMb,
                  "Memory budget of the streaming pipeline in MB (default 1024)");
  cmd->add_option("--background", args->background,
                  "Value of empty space (default: the volume minimum)");
  cmd->add_flag("--no-errors", args->noErrors,
                "Skip measuring per-brick error against level 0 (saves a pass over the input for "
                "f32 volumes and lossy codecs; integer volumes with a lossless codec measure it "
                "during the build)");
  cmd->add_option("--apron-coding", args->apronCoding,
                  "What each brick's payload codes: stored (the whole brick, apron included: one "
                  "read per brick), rebuilt (the interior only; readers rebuild the apron from "
                  "the neighbouring bricks, so no voxel is coded twice) or auto (default: "
                  "rebuilt for wavelet, zfp and auto, stored for raw, zstd and vq)")
      ->check(CLI::IsMember({"auto", "stored", "rebuilt"}));
  cmd->add_option("--format-version", args->formatVersion,
                  fmt::format("Store format version to write: {} (default), 2 (for readers that "
                              "predate version 3; aprons stored) or 1 (dense index, for readers "
                              "that predate version 2); brickstore/FORMAT.md",
                              brickstore::kStoreVersion))
      ->check(CLI::IsMember(std::vector<std::uint32_t>{1u, 2u, brickstore::kStoreVersion}));
  cmd->add_flag("-q,--quiet", args->quiet, "No progress bar");
  return {cmd, [args] { return runBuild(*args); }};
}

}  // namespace volstream::app
