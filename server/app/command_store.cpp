// volstream info | verify | extract: looking into a built store.
#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <volstream/brickstore/atomic_file.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/store_access.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/metrics.h>

#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

using brickstore::Store;

// JSON has no NaN: "not measured" errors become null.
nlohmann::json number(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

struct InfoArgs {
  std::string store;
  bool json = false;
};

int runInfo(const InfoArgs& args) {
  const auto store = Store::open(args.store);
  const auto codecs = codec::CodecRegistry::withBuiltins();
  const auto& h = store->header();
  const auto& layout = store->layout();
  const std::uint64_t inputBytes = h.dims.voxelCount() * codec::bytesPerVoxel(h.type);

  std::map<std::string, std::uint64_t> codecMix;
  std::uint64_t stored = 0, empty = 0, payload = 0;
  for (std::uint64_t n = 0; n < layout.totalBricks(); ++n) {
    const auto& e = store->info(n);
    if (e.empty()) {
      ++empty;
      ++codecMix["(empty)"];
      continue;
    }
    ++stored;
    payload += e.payloadSize;
    const auto* entry = codecs.findNumeric(e.codecId);
    ++codecMix[entry ? entry->id : fmt::format("id {}", e.codecId)];
  }
  const double ratio = double(inputBytes) / double(store->fileSize());

  if (args.json) {
    nlohmann::json j;
    j["path"] = args.store;
    j["version"] = h.version;
    j["dims"] = {h.dims.x, h.dims.y, h.dims.z};
    j["type"] = std::string(codec::toString(h.type));
    j["spacing"] = {h.spacing[0], h.spacing[1], h.spacing[2]};
    j["brick"] = h.brickSize;
    j["apron"] = h.apron;
    j["apron_coding"] = h.apronCoding == brickstore::ApronCoding::kRebuilt ? "rebuilt" : "stored";
    j["background"] = h.background;
    j["value_min"] = h.valueMin;
    j["value_max"] = h.valueMax;
    j["nan_count"] = h.nanCount;
    j["inf_count"] = h.infCount;
    j["levels"] = nlohmann::json::array();
    for (int L = 0; L < layout.levelCount(); ++L) {
      const auto& l = store->level(L);
      j["levels"].push_back(
          {{"level", L},
           {"dims", {l.dims.x, l.dims.y, l.dims.z}},
           {"bricks", {l.bricks[0], l.bricks[1], l.bricks[2]}},
           {"bricks_total", layout.brickCount(L)},
           {"bricks_stored", l.storedBricks},
           {"stored_bytes", l.storedBytes},
           {"max_error", number(l.maxError)},
           {"rms_error", number(l.rmsError)},
           {"psnr_db", number(codec::psnrDb(h.valueMax - h.valueMin, l.rmsError))}});
    }
    j["level_count"] = layout.levelCount();
    j["bricks_total"] = layout.totalBricks();
    j["bricks_stored"] = stored;
    j["bricks_empty"] = empty;
    j["empty_fraction"] = double(empty) / double(layout.totalBricks());
    j["input_bytes"] = inputBytes;
    j["payload_bytes"] = payload;
    j["stored_bytes"] = store->fileSize();
    j["ratio"] = ratio;
    j["index_entries"] = store->indexEntries();
    j["index_bytes"] = store->indexFileBytes();
    j["index_memory_bytes"] = store->indexMemoryBytes();
    j["codecs"] = codecMix;
    j["metadata"] = nlohmann::json::parse(store->metadata(), nullptr, false);
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  fmt::print("store      {} (format version {})\n", args.store, h.version);
  fmt::print("volume     {} {}  spacing {} x {} x {}  range {:g} .. {:g}  NaN {}  Inf {}\n",
             h.dims.toString(), codec::toString(h.type), h.spacing[0], h.spacing[1], h.spacing[2],
             h.valueMin, h.valueMax, h.nanCount, h.infCount);
  fmt::print("bricks     {}^3 interior + apron {} (stored {}^3; {}), background {:g}\n",
             h.brickSize, h.apron, layout.storedEdge(),
             h.apronCoding == brickstore::ApronCoding::kRebuilt
                 ? "payloads code the interior, the apron is rebuilt from the neighbours"
                 : "payloads code the whole brick",
             h.background);
  fmt::print("size       input {}  store {}  ratio {:.2f}:1\n", formatBytes(double(inputBytes)),
             formatBytes(double(store->fileSize())), ratio);
  fmt::print("bricks     {} total, {} stored, {} empty ({:.1f}%)\n", layout.totalBricks(), stored,
             empty, 100.0 * double(empty) / double(layout.totalBricks()));
  fmt::print("index      {} entries, {} in the file, {} in memory\n", store->indexEntries(),
             formatBytes(double(store->indexFileBytes())),
             formatBytes(double(store->indexMemoryBytes())));
  std::string mix;
  for (const auto& [name, count] : codecMix)
    mix += fmt::format("{}{} {}", mix.empty() ? "" : ", ", name, count);
  fmt::print("codecs     {}\n", mix);
  fmt::print("\n{:>5} {:>16} {:>12} {:>8} {:>8} {:>12} {:>12} {:>12} {:>9}\n", "level", "dims",
             "bricks", "stored", "empty%", "bytes", "max error", "rms error", "PSNR dB");
  for (int L = 0; L < layout.levelCount(); ++L) {
    const auto& l = store->level(L);
    const std::uint64_t count = layout.brickCount(L);
    fmt::print("{:>5} {:>16} {:>12} {:>8} {:>7.1f}% {:>12} {:>12.4g} {:>12.4g} {:>9.2f}\n", L,
               l.dims.toString(), fmt::format("{}x{}x{}", l.bricks[0], l.bricks[1], l.bricks[2]),
               l.storedBricks, 100.0 * double(count - l.storedBricks) / double(count),
               formatBytes(double(l.storedBytes)), l.maxError, l.rmsError,
               codec::psnrDb(h.valueMax - h.valueMin, l.rmsError));
  }
  fmt::print(
      "errors: level 0 against the source, level L >= 1 against the level-0 voxels it "
      "covers; RMS over every voxel of level 0; PSNR 20 log10(({:g} - {:g}) / RMS)\n",
      h.valueMax, h.valueMin);
  return 0;
}

struct VerifyArgs {
  std::string store;
  bool quiet = false;
};

int runVerify(const VerifyArgs& args) {
  const auto store = Store::open(args.store);  // structural checks throw here
  const auto codecs = codec::CodecRegistry::withBuiltins();
  std::unique_ptr<ProgressBar> bar;
  if (!args.quiet)
    bar = std::make_unique<ProgressBar>("verify", store->layout().totalBricks(), "bricks", 1.0);
  const auto report =
      brickstore::verifyStore(*store, codecs, [&](std::uint64_t done, std::uint64_t) {
        if (bar) bar->update(done);
      });
  if (bar) bar->finish();
  if (report.firstFailure) {
    std::fprintf(stderr, "error: %s: %llu of %llu stored bricks failed; first: %s\n",
                 args.store.c_str(), (unsigned long long)report.failures,
                 (unsigned long long)report.bricksChecked, report.firstFailure->c_str());
    return 1;
  }
  fmt::print("verified {}: {} stored bricks, {} of payload, every checksum and decode ok\n",
             args.store, report.bricksChecked, formatBytes(double(report.bytesChecked)));
  return 0;
}

struct ExtractArgs {
  std::string store;
  int level = 0;
  std::vector<std::uint64_t> box;
  std::string output;
};

int runExtract(const ExtractArgs& args) {
  const auto store = Store::open(args.store);
  const auto codecs = codec::CodecRegistry::withBuiltins();
  if (args.level < 0 || args.level >= store->layout().levelCount())
    throw brickstore::Error(brickstore::Errc::kInvalidArgument,
                            fmt::format("--level {} does not exist in {} (0..{})", args.level,
                                        args.store, store->layout().levelCount() - 1));
  const auto& d = store->layout().levelDims(args.level);
  brickstore::VoxelBox box{{0, 0, 0}, {d.x, d.y, d.z}};
  if (!args.box.empty())
    box = {{args.box[0], args.box[1], args.box[2]}, {args.box[3], args.box[4], args.box[5]}};
  brickstore::AtomicFileWriter out(args.output);
  brickstore::readRegion(
      *store, codecs, args.level, box,
      [&](std::uint64_t, std::uint64_t, std::span<const std::byte> bytes) { out.write(bytes); });
  out.commit();
  fmt::print("wrote {}: level {} box [{},{},{})..[{},{},{}) = {}x{}x{} {} ({})\n", args.output,
             args.level, box.lo[0], box.lo[1], box.lo[2], box.hi[0], box.hi[1], box.hi[2],
             box.hi[0] - box.lo[0], box.hi[1] - box.lo[1], box.hi[2] - box.lo[2],
             codec::toString(store->header().type), formatBytes(double(out.size())));
  return 0;
}

}  // namespace

Command addInfoCommand(CLI::App& app) {
  auto args = std::make_shared<InfoArgs>();
  CLI::App* cmd =
      app.add_subcommand("info", "Describe a brick store: levels, bricks, sizes, codecs, errors");
  cmd->add_option("STORE", args->store, "Store file (.vbs) or http(s):// URL")->required();
  cmd->add_flag("--json", args->json, "Print JSON");
  return {cmd, [args] { return runInfo(*args); }};
}

Command addVerifyCommand(CLI::App& app) {
  auto args = std::make_shared<VerifyArgs>();
  CLI::App* cmd = app.add_subcommand(
      "verify", "Check every checksum and index entry of a store and decode every brick");
  cmd->add_option("STORE", args->store, "Store file (.vbs) or http(s):// URL")->required();
  cmd->add_flag("-q,--quiet", args->quiet, "No progress bar");
  return {cmd, [args] { return runVerify(*args); }};
}

Command addExtractCommand(CLI::App& app) {
  auto args = std::make_shared<ExtractArgs>();
  CLI::App* cmd = app.add_subcommand(
      "extract", "Reassemble a region of one level from the bricks, as raw voxels (x fastest)");
  cmd->add_option("STORE", args->store, "Store file (.vbs) or http(s):// URL")->required();
  cmd->add_option("--level", args->level, "Level (0 = full resolution)");
  cmd->add_option("--box", args->box, "Half-open box X0 Y0 Z0 X1 Y1 Z1 in that level's voxels")
      ->expected(6);
  cmd->add_option("-o,--output", args->output, "Output raw file")->required();
  return {cmd, [args] { return runExtract(*args); }};
}

}  // namespace volstream::app
