// volstream phantom --kind K --dims X Y Z [--type T] -o out.raw
#include <memory>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/atomic_file.h>
#include <volstream/brickstore/phantom.h>

#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

struct PhantomArgs {
  std::string kind;
  std::vector<std::uint64_t> dims;
  std::string type = "u8";
  std::string output;
  bool quiet = false;
};

int runPhantom(const PhantomArgs& args) {
  const auto spec = brickstore::parsePhantomSpec(fmt::format(
      "phantom:{}:{}x{}x{}:{}", args.kind, args.dims[0], args.dims[1], args.dims[2], args.type));
  auto source = brickstore::makePhantomSource(*spec);
  const brickstore::VolumeDesc& d = source->desc();

  brickstore::AtomicFileWriter out(args.output);
  std::unique_ptr<ProgressBar> bar;
  if (!args.quiet) bar = std::make_unique<ProgressBar>("phantom", d.totalBytes());
  brickstore::forEachSlab(*source, 32u << 20, [&](std::uint64_t, std::uint64_t, auto bytes) {
    out.write(bytes);
    if (bar) bar->update(out.size());
  });
  out.commit();
  if (bar) bar->finish();
  fmt::print(
      "wrote {}: {} {} ({}); read it back with: volstream import-info {} --dims {} {} {} "
      "--type {}\n",
      args.output, d.dims.toString(), codec::toString(d.type), formatBytes(double(d.totalBytes())),
      args.output, d.dims.x, d.dims.y, d.dims.z, codec::toString(d.type));
  return 0;
}

}  // namespace

Command addPhantomCommand(CLI::App& app) {
  auto args = std::make_shared<PhantomArgs>();
  CLI::App* cmd =
      app.add_subcommand("phantom", "Write a built-in phantom as raw voxels (x fastest)");
  cmd->add_option("--kind", args->kind, "shepp-logan | marschner-lobb | cloud")
      ->required()
      ->check(CLI::IsMember({"shepp-logan", "marschner-lobb", "cloud"}));
  cmd->add_option("--dims", args->dims, "Dimensions X Y Z")->required()->expected(3);
  cmd->add_option("--type", args->type, "Voxel type u8|u16|i16|f32 (default u8)")
      ->check(CLI::IsMember({"u8", "u16", "i16", "f32"}));
  cmd->add_option("-o,--output", args->output, "Output raw file")->required();
  cmd->add_flag("-q,--quiet", args->quiet, "No progress bar");
  return {cmd, [args] { return runPhantom(*args); }};
}

}  // namespace volstream::app
