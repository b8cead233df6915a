// volstream bench report STORE... -o DIR [--views N] [--size N] [--reps N] [--quick]
//   [--tf PRESET|FILE] [--reference-step S] [--gpu-budget MB] [--codecs]
//
// Speed against error (issue 10 item 5): renders an orbit of N views of each
// store for a grid of settings, one knob changed per row from full resolution
// at a 0.5-voxel step (LOD tolerance, step, pre-integration, jitter with
// accumulation, shading, error budget, adaptive sampling; with --codecs the
// store's level 0 rebuilt with each codec), measures each against the CPU
// reference renderer at full resolution, and writes DIR/report.md (a table per
// store), a plot of frame time against PSNR with the Pareto front per store,
// and each row's worst view beside its reference.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <optional>
#include <thread>
#include <vector>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/store_access.h>
#include <volstream/brickstore/volume_source.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/errc.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

#include "bench_plot.h"
#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

namespace fs = std::filesystem;

struct BenchArgs {
  std::vector<std::string> stores;
  std::string output;
  int views = 4;
  int size = 256;
  int reps = 3;
  bool quick = false;
  bool codecs = false;
  std::string tf = "grayscale";
  double referenceStep = 0.25;
  double gpuBudgetMb = 0;  // 0: every brick of the store fits
  std::string eglPlatform = "auto";
};

/// Level 0 of an open store as a VolumeSource, decoded brick by brick
/// (brickstore::readRegion), so that --codecs can rebuild a store without its
/// original input.
class StoreLevelZeroSource final : public brickstore::VolumeSource {
 public:
  StoreLevelZeroSource(const brickstore::Store& store, const codec::CodecRegistry& codecs)
      : store_(store), codecs_(codecs) {
    const auto& h = store.header();
    desc_.dims = h.dims;
    desc_.type = h.type;
    desc_.spacing = h.spacing;
    desc_.source = store.path();
    desc_.format = "store";
    desc_.background = h.background;
  }
  const brickstore::VolumeDesc& desc() const override { return desc_; }
  void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) override {
    const brickstore::VoxelBox box{{0, 0, z0}, {desc_.dims.x, desc_.dims.y, z0 + count}};
    const std::uint64_t slice = desc_.sliceBytes();
    brickstore::readRegion(store_, codecs_, 0, box,
                           [&](std::uint64_t rz0, std::uint64_t, std::span<const std::byte> v) {
                             std::memcpy(out.data() + rz0 * slice, v.data(), v.size());
                           });
  }

 private:
  const brickstore::Store& store_;
  const codec::CodecRegistry& codecs_;
  brickstore::VolumeDesc desc_;
};

/// One row of a store's table: the settings, and what they measured.
struct BenchRow {
  std::string label;
  render::RenderSettings settings;
  int accumulate = 1;  ///< the image is the mean of this many jittered frames
  std::shared_ptr<const brickstore::Store> store;  ///< rendered (a rebuilt one for codec rows)
  /// vq bricks decoded on the GPU (deferred filtering) or on the CPU; unset:
  /// the renderer's default.
  std::optional<bool> gpuVqDecode;

  std::vector<double> ms, samplesPerRay;  ///< timed frames, all views and repetitions
  std::uint64_t bytesUploaded = 0;        ///< from an empty GPU cache, all views
  std::vector<render::ImageDiff> diffs;   ///< per view, against the reference
  double psnr = 0;                        ///< over all views' pixels (pooled squared error)
  double maxError = 0;                    ///< over all views, in [0, 1] units
  int worstView = 0;
  std::string worstImage;  ///< relative to the report

  double medianMs() const {
    std::vector<double> v = ms;
    std::sort(v.begin(), v.end());
    return v.empty()      ? 0
           : v.size() % 2 ? v[v.size() / 2]
                          : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
  }
  double meanSamplesPerRay() const {
    double s = 0;
    for (double x : samplesPerRay) s += x;
    return samplesPerRay.empty() ? 0 : s / double(samplesPerRay.size());
  }
};

/// The settings grid: the baseline row first (full resolution, `base`'s step:
/// the finest setting), then one knob changed per row, so that each row's
/// error is that knob's. Error budgets are fractions of the store's value
/// range (its stored errors are in store units).
std::vector<BenchRow> settingsGrid(const render::RenderSettings& base, double valueRange,
                                   bool quick) {
  std::vector<BenchRow> rows;
  auto add = [&](std::string label, auto&& change) {
    BenchRow r;
    r.label = std::move(label);
    r.settings = base;
    change(r);
    rows.push_back(std::move(r));
  };
  add(fmt::format("full resolution (LOD 0), step {:g}", base.stepFactor), [](BenchRow&) {});
  const double renderDefault = render::RenderSettings{}.lodTolerancePx;
  for (double lod : quick ? std::vector<double>{1} : std::vector<double>{1, 2, 4})
    add(fmt::format("LOD {:g} px{}", lod, lod == renderDefault ? " (render's default)" : ""),
        [&](BenchRow& r) { r.settings.lodTolerancePx = lod; });
  for (double step : {1.0, 2.0})
    add(fmt::format("step {:g}", step), [&](BenchRow& r) { r.settings.stepFactor = step; });
  for (double step : quick ? std::vector<double>{0.5} : std::vector<double>{0.5, 1, 2})
    add(fmt::format("pre-integration, step {:g}", step), [&](BenchRow& r) {
      r.settings.preintegration = true;
      r.settings.stepFactor = step;
    });
  struct Jitter {
    double step;
    int frames;
  };
  for (const Jitter j :
       quick ? std::vector<Jitter>{{1, 4}} : std::vector<Jitter>{{1, 1}, {1, 8}, {2, 8}})
    add(fmt::format("jitter, step {:g}{}", j.step,
                    j.frames > 1 ? fmt::format(", mean of {} frames", j.frames) : ""),
        [&](BenchRow& r) {
          r.settings.jitter = true;
          r.settings.stepFactor = j.step;
          r.accumulate = j.frames;
        });
  for (double step : quick ? std::vector<double>{0.5} : std::vector<double>{0.5, 1})
    add(fmt::format("shading, step {:g} (vs shaded reference)", step), [&](BenchRow& r) {
      r.settings.shading = true;
      r.settings.stepFactor = step;
    });
  if (valueRange > 0)
    for (double f : quick ? std::vector<double>{0.02} : std::vector<double>{0.05, 0.02})
      add(fmt::format("LOD 4 px, error budget {:.3g} ({:g}% of range)", f * valueRange, f * 100),
          [&](BenchRow& r) {
            r.settings.lodTolerancePx = 4;
            r.settings.errorBudget = f * valueRange;
          });
  for (double t : quick ? std::vector<double>{0.05} : std::vector<double>{0.01, 0.05})
    add(fmt::format("adaptive sampling, tolerance {:g}", t), [&](BenchRow& r) {
      r.settings.adaptive = true;
      r.settings.adaptiveTolerance = t;
    });
  return rows;
}

struct CodecVariant {
  std::string label, id;
  codec::CodecParams params;
};

/// raw, zstd, wavelet at three error bounds, vq and zfp; bounds are fractions
/// of the store's value range.
std::vector<CodecVariant> codecVariants(double valueRange) {
  const double r = valueRange > 0 ? valueRange : 1.0;
  std::vector<CodecVariant> v = {{"raw", "raw", {}}, {"zstd", "zstd", {}}};
  for (double f : {0.002, 0.01, 0.04}) {
    const std::string e = fmt::format("{:.4g}", f * r);
    v.push_back({fmt::format("wavelet max_error {}", e), "wavelet", {{"max_error", e}}});
  }
  v.push_back({"vq codebook 256", "vq", {{"codebook", "256"}}});
  const std::string t = fmt::format("{:.4g}", 0.01 * r);
  v.push_back({fmt::format("zfp tolerance {}", t), "zfp", {{"tolerance", t}}});
  return v;
}

/// CPU reference images of the orbit views, unshaded and shaded, made on first use.
class References {
 public:
  References(const brickstore::Store& store, const codec::CodecRegistry& codecs,
             const std::vector<render::Camera>& cameras, const render::TransferFunction& tf,
             int size, double step)
      : renderer_(store, codecs),
        cameras_(cameras),
        tf_(tf),
        size_(size),
        step_(step),
        plain_(cameras.size()),
        shaded_(cameras.size()) {}

  const render::Image& get(std::size_t view, bool shading) {
    auto& slot = (shading ? shaded_ : plain_)[view];
    if (!slot) {
      render::ReferenceSettings rs;
      rs.width = rs.height = size_;
      rs.stepVoxels = step_;
      rs.shading = shading;
      slot = renderer_.render(cameras_[view], tf_, rs);
    }
    return *slot;
  }

 private:
  render::ReferenceRenderer renderer_;
  const std::vector<render::Camera>& cameras_;
  const render::TransferFunction& tf_;
  int size_;
  double step_;
  std::vector<std::optional<render::Image>> plain_, shaded_;
};

Canvas opaqueCanvas(const render::Image& image) {
  const std::vector<std::uint8_t> rgba = render::compositeOver(image, {0, 0, 0, 1}).toRgba8();
  Canvas c(image.width, image.height, {0, 0, 0, 255});
  c.rgba = rgba;
  return c;
}

/// The frame, the reference and their difference (largest channel, x8), side by side.
Canvas sideBySide(const render::Image& image, const render::Image& reference,
                  const std::string& caption) {
  const int w = image.width, h = image.height, gap = 4;
  const int scale = w >= 200 ? 2 : 1, header = 10 * scale + 4;
  Canvas diff(w, h, {0, 0, 0, 255});
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float d = 0;
      for (int ch = 0; ch < 4; ++ch)
        d = std::max(d, std::abs(image.pixel(x, y)[ch] - reference.pixel(x, y)[ch]));
      const auto g = std::uint8_t(std::lround(std::min(1.0f, 8.0f * d) * 255.0f));
      diff.set(x, y, {g, g, g, 255});
    }
  Canvas c(3 * w + 2 * gap, h + header, {255, 255, 255, 255});
  const std::string titles[3] = {caption, "REFERENCE", "DIFF X8"};
  for (int i = 0; i < 3; ++i) {
    // Cut to the panel's width (a 64-pixel panel holds 10 characters).
    std::string t = titles[i];
    while (!t.empty() && textWidth(t, scale) > w - 2) t.pop_back();
    c.text(i * (w + gap) + 2, 2, t, {0, 0, 0, 255}, scale);
  }
  c.paste(opaqueCanvas(image), 0, header);
  c.paste(opaqueCanvas(reference), w + gap, header);
  c.paste(diff, 2 * (w + gap), header);
  return c;
}

/// A GPU cache that holds every brick of `row`'s store (or `gpuBudget` bytes).
render::RendererOptions rendererOptions(const BenchRow& row, std::uint64_t gpuBudget) {
  const brickstore::Store& store = *row.store;
  render::RendererOptions ro;
  ro.gpuVqDecode = row.gpuVqDecode;
  // The atlas lays its slots out as a 3D grid that fits the budget, so a
  // budget of exactly one slot per brick can hold fewer (8 of a 10-brick
  // store): room for the cube above the brick count.
  const auto edge =
      std::uint64_t(std::ceil(std::cbrt(double(store.layout().totalBricks() + 1)))) + 1;
  ro.gpuBudgetBytes =
      gpuBudget > 0 ? gpuBudget : edge * edge * edge * store.brickShape().byteSize();
  // Every view converges in one pass when its bricks fit the cache.
  ro.uploadBytesPerFrame = std::max(ro.uploadBytesPerFrame, ro.gpuBudgetBytes);
  return ro;
}

/// Renders every view of `row` from an empty GPU cache (each refined until
/// complete, at most 16 passes) and compares it with the reference. Returns
/// the worst view's image.
render::Image measureAccuracy(BenchRow& row, render::GlContext& context,
                              const codec::CodecRegistry& codecs,
                              const std::vector<render::Camera>& cameras,
                              const render::TransferFunction& tf, References& references,
                              std::uint64_t gpuBudget, ProgressBar& bar, std::uint64_t& viewsDone) {
  render::Renderer renderer(context, row.store, codecs, rendererOptions(row, gpuBudget));
  double squaredError = 0;
  render::Image worst;
  for (std::size_t v = 0; v < cameras.size(); ++v) {
    render::Frame f;
    for (int pass = 0; pass < 16; ++pass) {
      f = renderer.render(cameras[v], tf, row.settings);
      row.bytesUploaded += f.stats.bytesUploaded;
      if (f.stats.completeness >= 1.0) break;
    }
    if (row.accumulate > 1) {
      // A still camera: the mean of frames jittered with different offsets (ch. 20).
      render::FrameAccumulator acc;
      acc.add(f.image);
      for (int i = 1; i < row.accumulate; ++i) {
        render::RenderSettings s = row.settings;
        s.jitterFrame = std::uint32_t(i);
        acc.add(renderer.render(cameras[v], tf, s).image);
      }
      f.image = acc.mean();
    }
    row.diffs.push_back(render::compareImages(f.image, references.get(v, row.settings.shading)));
    const render::ImageDiff& d = row.diffs.back();
    squaredError += d.rmse * d.rmse;
    row.maxError = std::max(row.maxError, d.maxError);
    if (v == 0 || d.psnr < row.diffs[std::size_t(row.worstView)].psnr) {
      row.worstView = int(v);
      worst = std::move(f.image);
    }
    bar.update(++viewsDone);
  }
  // PSNR of all views' pixels together: the mean of the views' squared errors.
  row.psnr = squaredError > 0 ? 10.0 * std::log10(double(cameras.size()) / squaredError)
                              : std::numeric_limits<double>::infinity();
  return worst;
}

/// Times `reps` orbits of every row with its bricks resident. The repetitions
/// go round the rows (rep 1 of every row, then rep 2, ...), so that load from
/// other processes spreads over all rows instead of spoiling a few; one
/// renderer per store (and vq decoder), and an untimed frame after each change of settings
/// (tables and masks are rebuilt then).
void measureSpeed(std::vector<BenchRow>& rows, render::GlContext& context,
                  const codec::CodecRegistry& codecs, const std::vector<render::Camera>& cameras,
                  const render::TransferFunction& tf, int reps, std::uint64_t gpuBudget,
                  ProgressBar& bar, std::uint64_t& viewsDone) {
  // One renderer per store and vq decoder (a renderer's options are fixed).
  struct Keyed {
    const brickstore::Store* store;
    std::optional<bool> gpuVqDecode;
    std::unique_ptr<render::Renderer> renderer;
  };
  std::vector<Keyed> renderers;
  auto rendererFor = [&](const BenchRow& row) -> render::Renderer& {
    for (Keyed& k : renderers)
      if (k.store == row.store.get() && k.gpuVqDecode == row.gpuVqDecode) return *k.renderer;
    renderers.push_back({row.store.get(), row.gpuVqDecode,
                         std::make_unique<render::Renderer>(context, row.store, codecs,
                                                            rendererOptions(row, gpuBudget))});
    return *renderers.back().renderer;
  };
  for (int r = 0; r < reps; ++r)
    for (BenchRow& row : rows) {
      render::Renderer& renderer = rendererFor(row);
      renderer.render(cameras.back(), tf, row.settings);
      for (const auto& camera : cameras) {
        // The time to the row's image: an accumulated image costs all its frames.
        double ms = 0;
        for (int i = 0; i < row.accumulate; ++i) {
          render::RenderSettings s = row.settings;
          if (row.accumulate > 1) s.jitterFrame = std::uint32_t(i);
          const render::Frame f = renderer.render(camera, tf, s);
          ms += f.stats.ms;
          if (i == 0) row.samplesPerRay.push_back(f.stats.samplesPerRay);
        }
        row.ms.push_back(ms);
      }
      bar.update(viewsDone += cameras.size());
    }
}

std::string formatDb(double v) {
  return std::isinf(v) ? "inf" : fmt::format("{:.2f}", v);
}

/// The markdown table of one store's rows; rows on the Pareto front are marked.
std::string markdownTable(const std::vector<BenchRow>& rows, const std::vector<bool>& onFront) {
  std::string md =
      "| # | setting | frame ms | samples/ray | MiB uploaded | PSNR dB | worst view dB | "
      "max px err /255 | Pareto | worst view |\n"
      "|--:|---|--:|--:|--:|--:|--:|--:|:-:|---|\n";
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const BenchRow& r = rows[i];
    md += fmt::format(
        "| {} | {} | {:.1f} | {:.1f} | {:.3f} | {} | {} | {:.1f} | {} | [view {}]({}) |\n", i + 1,
        r.label, r.medianMs(), r.meanSamplesPerRay(), double(r.bytesUploaded) / 1048576.0,
        formatDb(r.psnr), formatDb(r.diffs[std::size_t(r.worstView)].psnr), r.maxError * 255.0,
        onFront[i] ? "*" : "", r.worstView, r.worstImage);
  }
  return md;
}

void writeText(const fs::path& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
  if (!out)
    throw brickstore::Error(brickstore::Errc::kIo, fmt::format("{}: cannot write", path.string()));
}

/// The 1-minute load average (/proc/loadavg); NaN where there is none.
double loadAverage() {
  std::ifstream in("/proc/loadavg");
  double load = std::numeric_limits<double>::quiet_NaN();
  in >> load;
  return load;
}

int runBench(const BenchArgs& args) {
  const auto platform = render::parseEglPlatform(args.eglPlatform);
  if (!platform || args.views < 1 || args.size < 8 || args.size > 4096 || args.reps < 1 ||
      !(args.referenceStep > 0) || !(args.gpuBudgetMb >= 0))
    throw render::Error(render::Errc::kInvalidArgument,
                        "bad option: --views >= 1, --size in [8, 4096], --reps >= 1, "
                        "--reference-step > 0, --gpu-budget >= 0, --egl-platform "
                        "auto|surfaceless|device");
  const auto t0 = std::chrono::steady_clock::now();
  // Every store opens before anything is rendered: a bad path fails at once.
  std::vector<std::shared_ptr<const brickstore::Store>> stores;
  for (const std::string& path : args.stores) stores.push_back(brickstore::Store::open(path));
  const auto codecs = codec::CodecRegistry::withBuiltins();
  const auto presets = render::TransferFunctionPresets::builtin();
  const render::TransferFunction tf = render::loadTransferFunction(args.tf, presets);
  const fs::path out(args.output);
  fs::create_directories(out);

  spdlog::set_level(spdlog::level::warn);
  render::GlContext context(render::GlContextOptions{*platform, -1, false});
  render::RenderSettings base;
  base.width = base.height = args.size;
  base.lodTolerancePx = 0;
  const int reps = args.quick ? std::min(args.reps, 2) : args.reps;

  std::string report = fmt::format(
      "# volstream bench report\n\n"
      "{} orbit views of {}x{} pixels per setting (orbitCamera, 20 degrees elevation), TF `{}`, "
      "GL {} ({}). Each row changes one setting of the first (full resolution, step {:g}). "
      "**frame ms**: median of {} "
      "timed orbit(s) with the bricks resident, taken in turn with the other rows; "
      "**samples/ray**: their mean; **MiB uploaded**: "
      "from an empty GPU cache, all views; **PSNR** (all views' pixels together) and **max px "
      "err** against the CPU reference renderer (full resolution, step {:g} voxel, double "
      "precision) on premultiplied RGBA, peak 1. Rows marked * are on the Pareto front of frame "
      "time against PSNR. Worst view: the frame, the reference and their difference x8. Rows "
      "with a mean of N jittered frames: the image is the mean, and frame ms is the time of all "
      "N frames (the time to that image). Codec "
      "rows: the store's level 0 rebuilt with that codec (ratio: level-0 bytes to store file "
      "bytes), against the same reference.\n",
      args.views, args.size, args.size, args.tf, context.renderer(), context.version(),
      base.stepFactor, reps, args.referenceStep);
  const double loadBefore = loadAverage();

  std::size_t rowCount = 0;
  double bestPsnr = -std::numeric_limits<double>::infinity(), bestMs = 0;
  std::string bestLabel;
  std::vector<std::string> usedNames;
  for (std::size_t s = 0; s < stores.size(); ++s) {
    const auto& store = stores[s];
    const auto& h = store->header();
    std::string name = fs::path(args.stores[s]).stem().string();
    if (std::count(usedNames.begin(), usedNames.end(), name)) name += fmt::format("-{}", s + 1);
    usedNames.push_back(name);
    const double range = h.valueMax - h.valueMin;

    std::vector<BenchRow> rows = settingsGrid(base, range, args.quick);
    for (auto& r : rows) r.store = store;
    if (args.codecs) {
      // The store's level 0 rebuilt with each codec, rendered with the first
      // row's settings against the same reference (the original store's level 0).
      fs::create_directories(out / "stores");
      StoreLevelZeroSource source(*store, codecs);
      for (const CodecVariant& c : codecVariants(range)) {
        const fs::path path =
            out / "stores" / fmt::format("{}-{:02}-{}.vbs", name, rows.size() + 1, c.id);
        brickstore::BuildOptions o;
        o.brickSize = h.brickSize;
        o.apron = h.apron;
        o.codec = c.id;
        o.codecParams = c.params;
        o.background = h.background;
        o.metadataSource = store->path();
        const auto built = brickstore::buildStore(source, path.string(), o, codecs, {});
        const auto rebuilt = brickstore::Store::open(path.string());
        // vq twice: its bricks decoded on the GPU (deferred filtering, the
        // default for integer voxels) and on the CPU.
        const std::vector<std::optional<bool>> decoders =
            c.id == "vq" ? std::vector<std::optional<bool>>{true, false}
                         : std::vector<std::optional<bool>>{std::nullopt};
        for (const std::optional<bool>& gpu : decoders) {
          BenchRow r;
          r.label = fmt::format(
              "codec {} ({:.2f}:1){}", c.label,
              double(built.inputBytes) / double(std::max<std::uint64_t>(built.fileBytes, 1)),
              !gpu   ? ""
              : *gpu ? ", decoded on the GPU"
                     : ", decoded on the CPU");
          r.settings = base;
          r.store = rebuilt;
          r.gpuVqDecode = gpu;
          rows.push_back(std::move(r));
        }
      }
    }

    const render::Box3 box = render::worldBox(h);
    std::vector<render::Camera> cameras;
    for (int v = 0; v < args.views; ++v) cameras.push_back(render::orbitCamera(box, v, args.views));
    References references(*store, codecs, cameras, tf, args.size, args.referenceStep);
    fs::create_directories(out / name);

    ProgressBar bar(fmt::format("{:<12}", name),
                    std::uint64_t(reps + 1) * rows.size() * cameras.size(), "views", 1.0);
    std::uint64_t viewsDone = 0;
    const std::uint64_t gpuBudget = std::uint64_t(args.gpuBudgetMb * 1048576.0);
    for (std::size_t i = 0; i < rows.size(); ++i) {
      BenchRow& row = rows[i];
      const render::Image worst =
          measureAccuracy(row, context, codecs, cameras, tf, references, gpuBudget, bar, viewsDone);
      row.worstImage = fmt::format("{}/worst-{:02}.png", name, i + 1);
      writePng(sideBySide(
                   worst, references.get(std::size_t(row.worstView), row.settings.shading),
                   fmt::format("#{} {:.1f} DB", i + 1, row.diffs[std::size_t(row.worstView)].psnr)),
               (out / row.worstImage).string());
    }
    measureSpeed(rows, context, codecs, cameras, tf, reps, gpuBudget, bar, viewsDone);
    for (const BenchRow& row : rows)
      if (row.psnr > bestPsnr) bestPsnr = row.psnr, bestMs = row.medianMs(), bestLabel = row.label;
    bar.finish();

    std::vector<PlotPoint> points;
    for (std::size_t i = 0; i < rows.size(); ++i)
      points.push_back({rows[i].medianMs(), rows[i].psnr, fmt::format("{}", i + 1)});
    std::vector<bool> onFront(rows.size(), false);
    for (std::size_t i : paretoFront(points)) onFront[i] = true;
    const std::string plot = name + "-plot.png";
    writePng(scatterPlot(points, {fmt::format("{}: FRAME TIME AGAINST PSNR", name),
                                  "FRAME MS (MEDIAN)", "PSNR DB"}),
             (out / plot).string());
    report += fmt::format(
        "\n## {}\n\n`{}`: {} {}, {} levels, {} bricks of {}+2x{}, value range [{:g}, {:g}], "
        "store {}.\n\n{}\n![frame time against PSNR, Pareto front in red]({})\n",
        name, store->path(), h.dims.toString(), codec::toString(h.type), h.levelCount,
        store->layout().totalBricks(), h.brickSize, h.apron, h.valueMin, h.valueMax,
        formatBytes(double(store->fileSize())), markdownTable(rows, onFront), plot);
    rowCount += rows.size();
  }
  report += fmt::format(
      "\nLoad average (1 min) of the machine, {} cores: {:.2f} before, {:.2f} after; frame times "
      "measured while other processes ran are noisy.\n",
      std::thread::hardware_concurrency(), loadBefore, loadAverage());
  writeText(out / "report.md", report);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  fmt::print(
      "bench report: {} store(s), {} rows, {} views of {}x{} each, {:.1f} s; most accurate: {} "
      "({} dB, {:.1f} ms); wrote {}\n",
      stores.size(), rowCount, args.views, args.size, args.size, seconds, bestLabel,
      formatDb(bestPsnr), bestMs, (out / "report.md").string());
  return 0;
}

}  // namespace

Command addBenchCommand(CLI::App& app) {
  auto args = std::make_shared<BenchArgs>();
  CLI::App* bench = app.add_subcommand("bench", "Benchmarks of the renderer against its reference");
  bench->require_subcommand(1);
  CLI::App* cmd = bench->add_subcommand(
      "report",
      "Speed against error: render an orbit of each store for a grid of settings (LOD tolerance, "
      "step, pre-integration, jitter, shading, error budget, adaptive sampling; --codecs: "
      "codecs) and write DIR/report.md with a table per store (frame ms, samples per ray, bytes "
      "uploaded, PSNR and max pixel error against the CPU reference), a plot of frame time "
      "against PSNR with the Pareto front (800x560 PNG) and each row's worst view beside the "
      "reference");
  cmd->add_option("STORE", args->stores, "Store files (.vbs)")->required();
  cmd->add_option("-o,--output", args->output, "Output folder")->required();
  cmd->add_option("--views", args->views, "Orbit views per setting (default 4)");
  cmd->add_option("--size", args->size, "Image width and height in pixels (default 256)");
  cmd->add_option("--reps", args->reps,
                  "Timed orbits per setting after the first, measured one (default 3; 2 with "
                  "--quick)");
  cmd->add_flag("--quick", args->quick,
                "A small grid (about 9 rows instead of 18) for a quick look or a test");
  cmd->add_flag("--codecs", args->codecs,
                "Also rebuild each store's level 0 with raw, zstd, wavelet at 3 error bounds "
                "(0.2%, 1%, 4% of the value range), vq and zfp into DIR/stores/ and add a row "
                "per codec with the first row's settings (full resolution, step 0.5)");
  cmd->add_option("--tf", args->tf, "Transfer-function preset or JSON file (default grayscale)");
  cmd->add_option("--reference-step", args->referenceStep,
                  "CPU reference step in voxels (default 0.25)");
  cmd->add_option("--gpu-budget", args->gpuBudgetMb,
                  "GPU brick cache in MB (default 0: every brick of the store fits)");
  cmd->add_option("--egl-platform", args->eglPlatform,
                  "auto | surfaceless | device (default auto)");
  return {bench, [args, cmd] {
            if (!cmd->parsed()) return 0;
            return runBench(*args);
          }};
}

}  // namespace volstream::app
