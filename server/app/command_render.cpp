// volstream render STORE [--size W H] [--camera FILE.json | --orbit N] [--tf PRESET|FILE]
//   [--mode dvr|mip|iso] [--iso VALUE] [--shade] [--gpu-budget MB] [--lod-tolerance PX]
//   [--caster fragment|compute] [--preintegration on|off] [--jitter on|off]
//   [--adaptive on|off] [--adaptive-tolerance T]
//   [--accumulate N] [--background R G B A] [--reference] [--stats FILE.json] -o OUT
//
// One frame to OUT (PNG or EXR), or an orbit of N frames into the folder OUT,
// composited over the background (default opaque black, as VTK and ParaView
// show a volume).
// Each frame prints its time, bricks drawn per level, bytes uploaded, cache hit
// rate, completeness and samples per ray; with --reference also the PSNR and
// max pixel error against the CPU reference renderer.
#include <algorithm>
#include <array>
#include <cctype>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <optional>
#include <vector>

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/format_module.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/errc.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/png.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

struct RenderArgs {
  std::string store;
  std::vector<int> size{512, 512};
  std::string camera;
  int orbit = 0;
  std::string tf = "grayscale";
  std::string mode = "dvr";
  double gpuBudgetMb = 256;
  double uploadBudgetMb = 64;
  double lodTolerance = 1.0;
  double errorBudget = -1.0;
  double step = 0.5;
  double ert = 0.998;
  bool noEss = false;
  bool shade = false;
  double iso = std::numeric_limits<double>::quiet_NaN();
  std::string caster = "fragment";
  double cpuCacheMb = 1024;
  int loaders = 2;
  bool noWait = false;
  std::string pbo = "auto";
  std::string gpuVqDecode = "auto";
  bool half = false;
  bool precomputedGradients = false;
  bool reference = false;
  std::string referenceOut;
  double referenceStep = 0.25;
  int maxPasses = 16;
  std::string eglPlatform = "auto";
  std::string stats;
  std::string preintegration = "off";
  int preintegrationSize = 256;
  std::string jitter = "off";
  std::string adaptive = "off";
  double adaptiveTolerance = render::RenderSettings{}.adaptiveTolerance;
  int accumulate = 1;
  std::vector<float> background{0, 0, 0, 1};
  std::string output;
};

nlohmann::json number(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

// PNG through libpng (straight alpha, as PNG holds it); EXR and other formats
// through the formats module's OpenImageIO writer, loaded only for them.
void writeImage(const render::Image& image, const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return char(std::tolower(c)); });
  if (ext == ".png")
    render::writePngFile(path, render::toStraightRgba8(image), image.width, image.height, 4);
  else
    brickstore::formatModule().writeImage(path, image.width, image.height, image.rgba.data());
}

int runRender(const RenderArgs& args) {
  const auto mode = render::parseRenderMode(args.mode);
  const auto platform = render::parseEglPlatform(args.eglPlatform);
  const bool compute = args.caster == "compute";
  if (!mode || !platform || args.size.size() != 2 || args.size[0] <= 0 || args.size[1] <= 0 ||
      args.orbit < 0 || !(args.gpuBudgetMb > 0) || !(args.uploadBudgetMb > 0) ||
      args.maxPasses < 1 || (!compute && args.caster != "fragment") || args.accumulate < 1 ||
      !(args.adaptiveTolerance >= 0) || !std::isfinite(args.adaptiveTolerance) ||
      args.background.size() != 4 ||
      std::any_of(args.background.begin(), args.background.end(),
                  [](float c) { return !(c >= 0 && c <= 1); }))
    throw render::Error(
        render::Errc::kInvalidArgument,
        "bad option: --mode dvr|mip|iso|slice, --egl-platform auto|surfaceless|device, --caster "
        "fragment|compute, --size W H > 0, --orbit >= 0, budgets > 0, --max-passes >= 1, "
        "--accumulate >= 1, --adaptive-tolerance >= 0, --background R G B A in [0, 1]");
  if (!args.camera.empty() && args.orbit > 0)
    throw render::Error(render::Errc::kInvalidArgument, "--camera and --orbit exclude each other");

  // Where the start-up goes, printed last: the process before this point
  // (exec, libraries, their initialisers, options), then each stage.
  const double processS = processAgeSeconds();
  auto stageStart = std::chrono::steady_clock::now();
  auto stageSeconds = [&stageStart] {
    const auto now = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(now - stageStart).count();
    stageStart = now;
    return s;
  };
  const auto store = brickstore::Store::open(args.store);
  const double storeOpenS = stageSeconds();
  const auto codecs = codec::CodecRegistry::withBuiltins();
  const auto presets = render::TransferFunctionPresets::builtin();
  const render::TransferFunction tf = render::loadTransferFunction(args.tf, presets);
  const render::Box3 box = render::worldBox(store->header());

  std::vector<render::Camera> cameras;
  if (!args.camera.empty())
    cameras.push_back(render::loadCameraFile(args.camera));
  else if (args.orbit > 0)
    for (int i = 0; i < args.orbit; ++i) cameras.push_back(render::orbitCamera(box, i, args.orbit));
  else
    cameras.push_back(render::orbitCamera(box, 0, 1));
  const bool orbit = args.orbit > 0;
  if (orbit) std::filesystem::create_directories(args.output);

  spdlog::set_level(spdlog::level::warn);  // the GL renderer line goes to our own output
  stageSeconds();                          // cameras and transfer function: not start-up
  render::GlContext context(render::GlContextOptions{*platform, -1, false});
  const double contextS = stageSeconds();
  fmt::print("GL        {} | {} | EGL {}\n", context.renderer(), context.version(),
             context.platformDescription());
  render::RendererOptions options;
  options.gpuBudgetBytes = std::uint64_t(args.gpuBudgetMb * 1048576.0);
  options.uploadBytesPerFrame = std::uint64_t(args.uploadBudgetMb * 1048576.0);
  options.caster = compute ? render::RayCaster::kCompute : render::RayCaster::kFragment;
  options.cpuCacheBytes = std::uint64_t(std::max(0.0, args.cpuCacheMb) * 1048576.0);
  options.loaderThreads = args.loaders;
  options.waitForBricks = !args.noWait;
  if (args.pbo != "auto") options.pboUploads = args.pbo == "on";
  if (args.gpuVqDecode != "auto") options.gpuVqDecode = args.gpuVqDecode == "on";
  options.halfFloatAtlas = args.half;
  options.precomputedGradients = args.precomputedGradients;
  render::Renderer renderer(context, store, codecs, options);
  const double rendererS = stageSeconds();
  fmt::print("store     {} {} {}, {} levels; GPU cache {} slots ({})\n", args.store,
             store->header().dims.toString(), codec::toString(store->header().type),
             store->layout().levelCount(), renderer.slotCount(),
             formatBytes(double(renderer.atlasBytes())));
  std::unique_ptr<render::ReferenceRenderer> reference;
  if (args.reference || !args.referenceOut.empty())
    reference = std::make_unique<render::ReferenceRenderer>(*store, codecs);

  render::RenderSettings settings;
  settings.width = args.size[0];
  settings.height = args.size[1];
  settings.mode = *mode;
  settings.lodTolerancePx = args.lodTolerance;
  settings.errorBudget = args.errorBudget;
  settings.stepFactor = args.step;
  settings.ertThreshold = args.ert;
  settings.emptySpaceSkipping = !args.noEss;
  settings.shading = args.shade;
  settings.isoValue = args.iso;
  settings.preintegration = args.preintegration == "on";
  settings.preintegrationTableSize = args.preintegrationSize;
  settings.jitter = args.jitter == "on";
  settings.adaptive = args.adaptive == "on";
  settings.adaptiveTolerance = args.adaptiveTolerance;

  // PSNR and max pixel error of `image` against the CPU reference of the same
  // view, appended to the printed line and the stats record.
  render::Image referenceImage;
  auto compareWithReference = [&](const render::Image& image, const render::Camera& camera,
                                  std::string& line, nlohmann::json& r) {
    render::ReferenceSettings rs;
    rs.width = settings.width;
    rs.height = settings.height;
    rs.mode = settings.mode;
    rs.stepVoxels = args.referenceStep;
    rs.shading = settings.shading;
    rs.lighting = settings.lighting;
    rs.isoValue = settings.isoValue;
    referenceImage = reference->render(camera, tf, rs);
    const render::ImageDiff diff = render::compareImages(image, referenceImage);
    line += fmt::format(", vs reference: PSNR {:.2f} dB, max pixel error {:.4f} ({:.1f}/255)",
                        diff.psnr, diff.maxError, diff.maxError * 255.0);
    r["psnr"] = number(diff.psnr);
    r["max_pixel_error"] = diff.maxError;
  };

  nlohmann::json records = nlohmann::json::array();
  double firstImageS = 0;  // from the renderer's creation to the first image written
  stageSeconds();
  for (std::size_t v = 0; v < cameras.size(); ++v) {
    // One frame per orbit view; a single view is refined until every wanted
    // brick is resident (or --max-passes), each pass printed.
    const int passes = orbit ? 1 : args.maxPasses;
    render::Frame frame;
    for (int pass = 0; pass < passes; ++pass) {
      frame = renderer.render(cameras[v], tf, settings);
      const auto& s = frame.stats;
      std::string line = s.toString();
      nlohmann::json r = {{"frame", s.frame},
                          {"view", v},
                          {"ms", s.ms},
                          {"bricks_drawn", s.bricksDrawn},
                          {"bricks_drawn_per_level", s.bricksDrawnPerLevel},
                          {"bricks_wanted", s.bricksWanted},
                          {"bytes_uploaded", s.bytesUploaded},
                          {"uploads", s.uploads},
                          {"evictions", s.evictions},
                          {"cache_hit_rate", s.cacheHitRate},
                          {"completeness", s.completeness},
                          {"samples_per_ray", s.samplesPerRay},
                          {"sub_blocks_by_stride", s.subBlocksByStride},
                          {"load_errors", s.loadErrors},
                          {"upload_ms", s.uploadMs},
                          {"preintegration_ms", s.preintegrationMs},
                          {"requested", s.requested},
                          {"bricks_read", s.bricksRead},
                          {"gpu_decodes", s.gpuDecodes},
                          {"gpu_decodes_from_pool", s.poolHits},
                          {"gpu_decode_dispatches", s.gpuDecodeDispatches},
                          {"pool_uploads", s.poolUploads},
                          {"gpu_decode_ms", s.gpuDecodeMs},
                          {"vq_cpu_fallbacks", s.vqCpuFallbacks},
                          {"pool_bytes", renderer.cache().counters().poolBytes}};
      for (std::size_t i = 0; const double stageMs : s.stages())
        r["stages_ms"][render::FrameStats::kStageNames[i++]] = stageMs;
      const bool last = orbit || s.completeness >= 1.0 || pass + 1 == passes;
      if (reference && last) compareWithReference(frame.image, cameras[v], line, r);
      fmt::print("{}\n", line);
      records.push_back(std::move(r));
      if (last) break;
    }
    if (settings.jitter && args.accumulate > 1) {
      // A still camera: the mean of frames jittered with different offsets
      // (ch. 20), the first one included.
      render::FrameAccumulator acc;
      acc.add(frame.image);
      double ms = frame.stats.ms;
      for (int i = 1; i < args.accumulate; ++i) {
        render::RenderSettings s = settings;
        s.jitterFrame = std::uint32_t(i);
        const render::Frame f = renderer.render(cameras[v], tf, s);
        ms += f.stats.ms;
        acc.add(f.image);
      }
      frame.image = acc.mean();
      std::string line =
          fmt::format("accumulated {} jittered frames: {:.1f} ms in all", args.accumulate, ms);
      nlohmann::json r = {{"view", v}, {"accumulated", args.accumulate}, {"ms", ms}};
      if (reference) compareWithReference(frame.image, cameras[v], line, r);
      fmt::print("{}\n", line);
      records.push_back(std::move(r));
    }
    const std::string path =
        orbit ? (std::filesystem::path(args.output) / fmt::format("frame_{:04}.png", v)).string()
              : args.output;
    const std::array<float, 4> background{args.background[0], args.background[1],
                                          args.background[2], args.background[3]};
    writeImage(render::compositeOver(frame.image, background), path);
    if (v == 0) firstImageS = stageSeconds();
    if (!args.referenceOut.empty() && v + 1 == cameras.size())
      writeImage(render::compositeOver(referenceImage, background), args.referenceOut);
  }
  if (!args.stats.empty()) {
    std::ofstream out(args.stats);
    out << records.dump(2) << "\n";
    if (!out)
      throw brickstore::Error(brickstore::Errc::kIo,
                              fmt::format("{}: cannot write stats", args.stats));
  }
  fmt::print("wrote {}{}\n", args.output,
             orbit ? fmt::format(" ({} frames)", cameras.size()) : std::string());
  fmt::print(
      "start-up  {:.0f} ms to the first image: process {:.0f} (exec, libraries, options), store "
      "open {:.0f}, EGL context {:.0f}, renderer {:.0f}, first image {:.0f} (frames{} and writing "
      "it)\n",
      1e3 * (processS + storeOpenS + contextS + rendererS + firstImageS), 1e3 * processS,
      1e3 * storeOpenS, 1e3 * contextS, 1e3 * rendererS, 1e3 * firstImageS,
      reference ? ", reference" : "");
  return 0;
}

}  // namespace

Command addRenderCommand(CLI::App& app) {
  auto args = std::make_shared<RenderArgs>();
  CLI::App* cmd = app.add_subcommand(
      "render", "Render a store on the GPU (headless EGL) to PNG/EXR: one frame or an orbit");
  cmd->add_option("STORE", args->store, "Store file (.vbs) or http(s):// URL")->required();
  cmd->add_option("--size", args->size, "Image width and height (default 512 512)")->expected(2);
  cmd->add_option("--camera", args->camera,
                  "Camera JSON file (eye, target, up, projection, fov_y_deg, ortho_height)");
  cmd->add_option("--orbit", args->orbit, "Render N views around the volume into the folder OUT");
  cmd->add_option("--tf", args->tf, "Transfer-function preset or JSON file (default grayscale)");
  cmd->add_option("--mode", args->mode,
                  "dvr | mip | iso | slice (default dvr; iso: first hit of --iso, shaded; slice: "
                  "the plane through the camera target, across the view direction)");
  cmd->add_option("--iso", args->iso,
                  "Iso value in store units (default: the lowest value the TF makes visible)");
  cmd->add_flag("--shade", args->shade,
                "DVR: Blinn-Phong shading with on-the-fly gradients (VTK's ambient 0.2, "
                "diffuse 0.7, specular 0.2, power 10)");
  cmd->add_option("--caster", args->caster,
                  "Ray caster entry point: fragment | compute (default fragment)");
  cmd->add_option("--gpu-budget", args->gpuBudgetMb, "GPU brick cache in MB (default 256)");
  cmd->add_option("--upload-budget", args->uploadBudgetMb,
                  "Bricks uploaded per frame, in MB (default 64)");
  cmd->add_option(
      "--cpu-cache", args->cpuCacheMb,
      "CPU cache of decoded bricks in MB, fed by loader threads (default 1024; 0: none)");
  cmd->add_option("--loaders", args->loaders, "Loader threads of the CPU cache (default 2)");
  cmd->add_flag("--no-wait", args->noWait,
                "Never wait for the disk: draw ancestors until the loaders deliver (needs "
                "--cpu-cache)");
  cmd->add_option("--pbo", args->pbo,
                  "Upload through a PBO ring: on | off | auto (default auto: off on llvmpipe)")
      ->check(CLI::IsMember({"on", "off", "auto"}));
  cmd->add_option("--gpu-vq-decode", args->gpuVqDecode,
                  "VQ bricks stay compressed on the GPU and are decoded there (deferred "
                  "filtering): on | off | auto (default auto: on for u8/u16/i16 vq stores whose "
                  "payloads hold their aprons)")
      ->check(CLI::IsMember({"on", "off", "auto"}));
  cmd->add_flag("--half", args->half, "f32 stores: R16F atlas texels instead of R32F");
  cmd->add_flag("--precomputed-gradients", args->precomputedGradients,
                "Shading: gradients computed once per brick on upload (RGBA8 atlas, 4 more "
                "GPU bytes per voxel) instead of six extra samples per shaded sample");
  cmd->add_option(
      "--lod-tolerance", args->lodTolerance,
      "Refine while a voxel projects to more than PX pixels (default 1; 0 = full resolution)");
  cmd->add_option(
      "--error-budget", args->errorBudget,
      "Also refine bricks whose stored max error (store units) exceeds this, whatever their "
      "footprint (default -1: ignore stored errors)");
  cmd->add_option("--step", args->step,
                  "Ray step as a fraction of the sampled level's voxel (default 0.5)");
  cmd->add_option("--ert", args->ert,
                  "Early ray termination opacity (default 0.998; the rest of the ray then takes "
                  "the colour of its last sample; 1 = off)");
  cmd->add_flag("--no-ess", args->noEss, "Disable empty-space culling and skipping");
  cmd->add_flag("--reference", args->reference,
                "Also render the CPU reference and print PSNR / max error");
  cmd->add_option("--reference-out", args->referenceOut,
                  "Write the CPU reference image of the (last) view here (PNG); implies "
                  "--reference");
  cmd->add_option("--reference-step", args->referenceStep,
                  "Reference step in voxels (default 0.25)");
  cmd->add_option("--max-passes", args->maxPasses,
                  "Single frame: render until complete or this many passes (default 16)");
  cmd->add_option("--egl-platform", args->eglPlatform,
                  "auto | surfaceless | device (default auto)");
  cmd->add_option("--preintegration", args->preintegration,
                  "DVR: pre-integrated classification, a 2D table per level's step: on | off "
                  "(default off)")
      ->check(CLI::IsMember({"on", "off"}));
  cmd->add_option("--preintegration-size", args->preintegrationSize,
                  "Entries per axis of the pre-integration table (default 256)");
  cmd->add_option("--jitter", args->jitter,
                  "Jittered ray starts (per-pixel hashed offset of the first sample): on | off "
                  "(default off)")
      ->check(CLI::IsMember({"on", "off"}));
  cmd->add_option("--adaptive", args->adaptive,
                  "DVR: adaptive sampling, a stride of 1, 2, 4 or 8 steps per brick sub-block "
                  "from the data's variation there and the transfer function's over its value "
                  "range, each sample opacity-corrected to its stride: on | off (default off)")
      ->check(CLI::IsMember({"on", "off"}));
  cmd->add_option("--adaptive-tolerance", args->adaptiveTolerance,
                  fmt::format("With --adaptive on: the most a classified sample (premultiplied "
                              "colour or opacity of one step) may change between the samples of "
                              "a longer stride (default {:g}; 0 = the fixed step)",
                              args->adaptiveTolerance));
  cmd->add_option("--accumulate", args->accumulate,
                  "With --jitter on: average N frames with different offsets (default 1)");
  cmd->add_option("--background", args->background,
                  "Background colour and opacity under the image, R G B A in [0, 1] (default "
                  "0 0 0 1: opaque black)")
      ->expected(4);
  cmd->add_option("--stats", args->stats, "Write per-frame statistics as JSON");
  cmd->add_option("-o,--output", args->output, "Output image (PNG/EXR), or folder with --orbit")
      ->required();
  return {cmd, [args] { return runRender(*args); }};
}

}  // namespace volstream::app
