// render_bench: the out-of-core GPU ray caster on the VTK peer scene
// (../shared/peers/README.md) and on a sparse phantom. For each configuration:
// ms per frame (median over an orbit, then the median over repetitions),
// samples per ray, bricks drawn, bytes uploaded per frame, completeness and the
// PSNR of view 0 against the CPU reference renderer; with the VTK peer's JSON
// and view-0 arrays it adds VTK's times, their PSNR against the same reference
// and the time ratios. Not a test; scripts/render-bench drives it.
//
//   render_bench --mri MRI.vbs --cloud C.vbs [--cloud8 C8.vbs] [--cloud64 C64.vbs]
//       [--size 512] [--views 12] [--reps 3] [--ref-step 0.25] [--ref-max-mb 1024]
//       [--cloud-budget-mb MB] [--out DIR] [--json FILE]
//       [--vtk-gpu a.json,b.json] [--vtk-fixed a.json,b.json]
//       [--vtk-gpu-view0 v.npy] [--vtk-fixed-view0 v.npy] [--before-rep CMD]
//       [--vq VQ.vbs]   (the MRI as a vq store: GPU against CPU decoding of its bricks)
//       [--only SUBSTRING[,...]]   (only the configurations whose label contains one)
//
// --before-rep runs CMD (through /bin/sh, with RENDER_BENCH_REP=1, 2, ...)
// before each repetition: scripts/render-bench runs VTK's repetitions there, so
// that both renderers are timed under the same load from other processes.
//
// PSNR is computed the way ../shared/peers/psnr.py does it, so that VTK's
// numbers and ours are comparable: 8-bit RGB of the image composited over black
// (premultiplied colour), peak 255, over the whole frame and over the
// foreground (pixels non-black in either image).
//
// Camera (the peer's scene): VTK places voxel i at i * spacing, volstream at
// (i + 0.5) * spacing, so VTK's bounds are our box shrunk by half a voxel on
// each side. vtkRenderer::ResetCamera puts the eye at radius / sin(fov / 2) from
// the bounds' centre (radius: half the bounds' diagonal, fov 30 degrees), Zoom(1.3)
// divides the field of view, and Azimuth(a) turns the eye by +a about +z.
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <numbers>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/png.h>
#include <volstream/render/preintegration.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

#include "bench_support.h"

namespace bs = volstream::brickstore;
namespace vr = volstream::render;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

using volstream::testing::CpuSnapshot;
using volstream::testing::cpuSnapshot;
using volstream::testing::mean;
using volstream::testing::median;
using volstream::testing::peakRssBytes;
double since(Clock::time_point t) {
  return volstream::testing::secondsSince(t);
}

std::vector<std::string> splitList(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');)
    if (!item.empty()) out.push_back(item);
  return out;
}

// ---- CPU accounting: how many cores other processes kept busy meanwhile ----

// ---- Images: 8-bit RGB over black, .npy (numpy's format 1.0) and PNG ----

struct Rgb8 {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgb;  // row 0 at the top
};

Rgb8 toRgb8(const vr::Image& image) {
  Rgb8 out{image.width, image.height, {}};
  const std::vector<std::uint8_t> rgba = image.toRgba8();  // premultiplied = composited over black
  out.rgb.reserve(rgba.size() / 4 * 3);
  for (std::size_t i = 0; i < rgba.size(); i += 4)
    out.rgb.insert(out.rgb.end(), {rgba[i], rgba[i + 1], rgba[i + 2]});
  return out;
}

void writeNpy(const Rgb8& img, const fs::path& path) {
  std::string header = fmt::format(
      "{{'descr': '|u1', 'fortran_order': False, 'shape': ({}, {}, 3), }}", img.height, img.width);
  const std::size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header.push_back('\n');
  std::ofstream out(path, std::ios::binary);
  out.write("\x93NUMPY\x01\x00", 8);
  const std::uint16_t len = std::uint16_t(header.size());
  const char lenBytes[2] = {char(len & 0xff), char(len >> 8)};
  out.write(lenBytes, 2);
  out.write(header.data(), std::streamsize(header.size()));
  out.write(reinterpret_cast<const char*>(img.rgb.data()), std::streamsize(img.rgb.size()));
  if (!out) throw std::runtime_error(path.string() + ": cannot write");
}

// Reads the (H, W, 3) uint8 C-order arrays vtk_bench.py --raw-view0 writes.
std::optional<Rgb8> readNpy(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  char magic[8];
  if (!in.read(magic, 8) || std::memcmp(magic, "\x93NUMPY", 6) != 0) return std::nullopt;
  std::uint32_t len = 0;
  if (magic[6] == 1) {
    unsigned char b[2];
    in.read(reinterpret_cast<char*>(b), 2);
    len = b[0] | (b[1] << 8);
  } else {
    unsigned char b[4];
    in.read(reinterpret_cast<char*>(b), 4);
    len = b[0] | (b[1] << 8) | (b[2] << 16) | (std::uint32_t(b[3]) << 24);
  }
  if (!in || len > 65536) return std::nullopt;
  std::string header(len, '\0');
  in.read(header.data(), len);
  int h = 0, w = 0, c = 0;
  const auto shape = header.find("'shape': (");
  if (header.find("'|u1'") == std::string::npos ||
      header.find("'fortran_order': False") == std::string::npos || shape == std::string::npos ||
      std::sscanf(header.c_str() + shape + 10, "%d, %d, %d", &h, &w, &c) != 3 || c != 3 || h <= 0 ||
      w <= 0 || h > 16384 || w > 16384)
    return std::nullopt;
  Rgb8 img{w, h, std::vector<std::uint8_t>(std::size_t(w) * std::size_t(h) * 3)};
  if (!in.read(reinterpret_cast<char*>(img.rgb.data()), std::streamsize(img.rgb.size())))
    return std::nullopt;
  return img;
}

void writePng(const Rgb8& img, const fs::path& path) {
  vr::writePngFile(path.string(), img.rgb, img.width, img.height, 3);
}

struct Psnr {
  double full = std::numeric_limits<double>::quiet_NaN();
  double foreground = std::numeric_limits<double>::quiet_NaN();
  int maxAbs = 0;
};

// psnr.py's definition: 8-bit RGB, peak 255; the foreground is every pixel that
// is non-black in either image.
Psnr psnrRgb8(const Rgb8& a, const Rgb8& ref) {
  Psnr p;
  if (a.width != ref.width || a.height != ref.height) return p;
  double sum = 0, sumFg = 0;
  std::size_t fg = 0;
  const std::size_t n = std::size_t(a.width) * std::size_t(a.height);
  for (std::size_t i = 0; i < n; ++i) {
    double px = 0;
    bool lit = false;
    for (int c = 0; c < 3; ++c) {
      const int x = a.rgb[i * 3 + c], y = ref.rgb[i * 3 + c];
      px += double(x - y) * double(x - y);
      p.maxAbs = std::max(p.maxAbs, std::abs(x - y));
      lit = lit || x > 0 || y > 0;
    }
    sum += px;
    if (lit) {
      sumFg += px;
      ++fg;
    }
  }
  auto db = [](double mse) {
    return mse > 0 ? 10.0 * std::log10(255.0 * 255.0 / mse)
                   : std::numeric_limits<double>::infinity();
  };
  p.full = db(sum / double(3 * n));
  if (fg > 0) p.foreground = db(sumFg / double(3 * fg));
  return p;
}

// ---- The peer's camera ----

/// View `index` of `count` of the VTK peer scene: start on -y looking at the
/// centre, +z up, fit (ResetCamera) then Zoom(1.3), Azimuth(360/count) per view.
vr::Camera peerCamera(const bs::StoreHeader& h, int index, int count) {
  const vr::Vec3 s{h.spacing[0], h.spacing[1], h.spacing[2]};
  const vr::Vec3 lo = s * 0.5;  // VTK's bounds: the voxel centres
  const vr::Vec3 hi =
      vr::Vec3{double(h.dims.x) - 0.5, double(h.dims.y) - 0.5, double(h.dims.z) - 0.5} * s;
  const vr::Vec3 centre = (lo + hi) * 0.5;
  const double radius = 0.5 * vr::length(hi - lo);
  constexpr double kVtkViewAngle = 30.0, kZoom = 1.3;
  const double distance = radius / std::sin(kVtkViewAngle * std::numbers::pi / 360.0);
  const double azimuth =
      -0.5 * std::numbers::pi + 2.0 * std::numbers::pi * double(index) / double(count);
  vr::Camera c;
  c.projection = vr::Projection::kPerspective;
  c.fovYDegrees = kVtkViewAngle / kZoom;
  c.target = centre;
  c.up = {0, 0, 1};
  c.eye = centre + vr::Vec3{std::cos(azimuth), std::sin(azimuth), 0.0} * distance;
  return c;
}

// ---- Configurations ----

struct Dataset {
  std::string name;  // "mri", "cloud"
  std::shared_ptr<const bs::Store> store;
  vr::TransferFunction tf;
  std::optional<Rgb8> reference;  // view 0
  double referenceSeconds = 0;
  bool shaded = false;  // rows and reference with Blinn-Phong shading
};

struct Config {
  Dataset* data = nullptr;
  std::string label;
  std::uint64_t budgetBytes = 0;
  double lodTolerance = 0;
  bool ess = true, ert = true;  // empty-space skipping, early ray termination (--ert)
  double step = 0.5;            // ray step in voxels of the sampled level
  double ertThreshold = 0;      // 0: --ert
  vr::RayCaster caster = vr::RayCaster::kFragment;
  bool halfFloat = false;  // f32 as R16F
  bool gradients = false;  // pre-computed gradients (shaded rows)
  std::string scaleTag;    // "1x", "8x", "64x" for the budget series
  double volumeOverBudget = 0;
  bool preintegration = false;      // pre-integrated classification (ch. 22)
  bool jitter = false;              // jittered ray starts (ch. 20)
  int accumulate = 1;               // view 0: the mean of this many jittered frames
  double errorBudget = -1;          // LOD: also refine while the stored error exceeds it
  double adaptiveTolerance = -1;    // >= 0: adaptive sampling at this tolerance (ch. 20)
  std::optional<bool> gpuVqDecode;  // vq bricks decoded on the GPU (deferred filtering)

  std::unique_ptr<vr::Renderer> renderer;
  Psnr psnr;
  int convergePasses = 0;
  double convergedCompleteness = 0;
  std::vector<double> repMedianMs;
  std::vector<double> ms, samplesPerRay, bricks, bricksL0, completeness, uploadFirst, uploadLater;
  std::array<std::vector<double>, 5> stageMs;  // per frame, in FrameStats::stages() order
  int budgetLimited = 0, frames = 0;
  std::uint64_t loadErrors = 0, holes = 0;
  double ownCpu = 0, otherCpu = 0, wall = 0;
};

std::uint64_t levelZeroBytes(const bs::Store& store) {
  return store.header().dims.voxelCount() * volstream::codec::bytesPerVoxel(store.header().type);
}

// A budget that holds every brick of the store, all levels (plus one slot: the
// renderer keeps one free of the wanted set).
std::uint64_t wholeStoreBudget(const bs::Store& store) {
  return (store.layout().totalBricks() + 1) * store.brickShape().byteSize();
}

std::string mib(double bytes) {
  return fmt::format("{:.2f}", bytes / 1048576.0);
}

std::string fmtDb(double v) {
  if (std::isnan(v)) return "-";
  if (std::isinf(v)) return "inf";
  return fmt::format("{:.2f}", v);
}

struct VtkRun {
  double renderMs = 0, readbackMs = 0, otherCores = 0, ownCores = 0, firstMs = 0;
  int frames = 0;
  std::string mapper, gl;
};

std::vector<VtkRun> readVtkRuns(const std::string& list) {
  std::vector<VtkRun> runs;
  for (const std::string& path : splitList(list)) {
    std::ifstream in(path);
    if (!in) {
      fmt::print(stderr, "warning: {}: cannot open VTK result\n", path);
      continue;
    }
    const auto j = nlohmann::json::parse(in, nullptr, false);
    if (j.is_discarded() || !j.contains("render_ms")) {
      fmt::print(stderr, "warning: {}: not a vtk_bench.py JSON\n", path);
      continue;
    }
    VtkRun r;
    r.renderMs = j["render_ms"]["median"].get<double>();
    r.readbackMs = j["render_readback_ms"]["median"].get<double>();
    r.otherCores = j.value("other_cpu_cores", 0.0);
    r.ownCores = j.value("own_cpu_cores", 0.0);
    r.firstMs = j.value("first_frame_ms", 0.0);
    r.frames = j.value("frames", 0);
    r.mapper = j.value("mapper", "");
    if (j.contains("gl") && j["gl"].is_array() && !j["gl"].empty())
      r.gl = j["gl"][0].get<std::string>();
    runs.push_back(r);
  }
  return runs;
}

}  // namespace

// Pre-integration tables (ch. 22): build time per preset at 256^2 and 1024^2,
// and the error of the alternative to a table per level (the level-0 table,
// opacity-corrected to the longer step) against the exact longer table.
void preintegrationTables() {
  fmt::print("\npre-integration tables (CPU, {} threads)\n", std::thread::hardware_concurrency());
  fmt::print("  {:<12} {:>5} {:>6} {:>10} {:>11}  {}\n", "preset", "kinks", "size", "step",
             "build ms", "level-0 table corrected to 2x / 4x the step: max abs error vs exact");
  const auto presets = vr::TransferFunctionPresets::builtin();
  for (const std::string& name : presets.names()) {
    const vr::SegmentIntegrator integrator(*presets.find(name));
    for (int size : {256, 1024})
      for (double step : {0.5, 0.75, 1.0, 2.0}) {
        if (size == 1024 && step != 1.0) continue;
        const auto t0 = Clock::now();
        const auto table = vr::PreintegrationTable::build(integrator, step, size);
        const double ms = since(t0) * 1e3;
        std::string corrected;
        if (size == 256 && step == 0.5)
          for (int f : {2, 4}) {
            const auto exact = vr::PreintegrationTable::build(integrator, step * f, size);
            double err = 0;
            for (std::size_t i = 0; i < table.entries().size(); ++i) {
              const auto& e = table.entries()[i];
              const double a = 1 - std::pow(1 - std::min(double(e[3]), 1.0), f);
              const double k = e[3] > 0 ? a / e[3] : 0;
              for (int c = 0; c < 4; ++c)
                err = std::max(err, std::abs((c < 3 ? e[c] * k : a) - exact.entries()[i][c]));
            }
            corrected += fmt::format(" {}x {:.4f}", f, err);
          }
        fmt::print("  {:<12} {:>5} {:>6} {:>10g} {:>11.1f} {}\n", name, integrator.kinkCount(),
                   size, step, ms, corrected);
      }
  }
}

static int run(int argc, char** argv) {
  std::string mriPath, cloudPath, cloud8Path, cloud64Path, outDir = "render-bench-out", jsonPath;
  std::string vtkGpu, vtkFixed, vtkGpuView0, vtkFixedView0, beforeRep, vtkGpuShaded, vtkFixedShaded,
      vtkGpuShadedView0, vtkFixedShadedView0, only, caster = "fragment";
  std::string floatPath, hugePath, vqPath;
  int size = 512, views = 12, reps = 3;
  double refStep = 0.25, refMaxMb = 1024, cloudBudgetMb = 0, ertOn = 0.998, stepFactor = 0.5;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
      return argv[++i];
    };
    if (a == "--mri")
      mriPath = next();
    else if (a == "--cloud")
      cloudPath = next();
    else if (a == "--cloud8")
      cloud8Path = next();
    else if (a == "--cloud64")
      cloud64Path = next();
    else if (a == "--vq")
      vqPath = next();
    else if (a == "--size")
      size = std::stoi(next());
    else if (a == "--views")
      views = std::stoi(next());
    else if (a == "--reps")
      reps = std::stoi(next());
    else if (a == "--ref-step")
      refStep = std::stod(next());
    else if (a == "--ref-max-mb")
      refMaxMb = std::stod(next());
    else if (a == "--cloud-budget-mb")
      cloudBudgetMb = std::stod(next());
    else if (a == "--out")
      outDir = next();
    else if (a == "--json")
      jsonPath = next();
    else if (a == "--vtk-gpu")
      vtkGpu = next();
    else if (a == "--vtk-fixed")
      vtkFixed = next();
    else if (a == "--vtk-gpu-view0")
      vtkGpuView0 = next();
    else if (a == "--vtk-fixed-view0")
      vtkFixedView0 = next();
    else if (a == "--vtk-gpu-shaded")
      vtkGpuShaded = next();
    else if (a == "--vtk-fixed-shaded")
      vtkFixedShaded = next();
    else if (a == "--vtk-gpu-shaded-view0")
      vtkGpuShadedView0 = next();
    else if (a == "--vtk-fixed-shaded-view0")
      vtkFixedShadedView0 = next();
    else if (a == "--before-rep")
      beforeRep = next();
    else if (a == "--float")
      floatPath = next();
    else if (a == "--huge")
      hugePath = next();
    else if (a == "--caster")
      caster = next();
    else if (a == "--step")
      stepFactor = std::stod(next());
    else if (a == "--ert")
      ertOn = std::stod(next());
    else if (a == "--only")
      only = next();
    else {
      fmt::print(
          stderr,
          "usage: render_bench [--mri S.vbs] [--cloud S.vbs [--cloud8 S.vbs] [--cloud64 S.vbs]]\n"
          "  [--size 512] [--views 12] [--reps 3] [--ref-step 0.25] [--ref-max-mb 1024]\n"
          "  [--cloud-budget-mb MB] [--out DIR] [--json FILE] [--vtk-gpu a.json,...]\n"
          "  [--vtk-fixed a.json,...] [--vtk-gpu-view0 v.npy] [--vtk-fixed-view0 v.npy]\n"
          "  [--before-rep CMD] [--vq S.vbs] [--only LABEL-SUBSTRING]\n");
      return 2;
    }
  }
  if (size <= 0 || views <= 0 || reps <= 0 || !(refStep > 0)) {
    fmt::print(stderr, "error: --size, --views, --reps and --ref-step must be positive\n");
    return 2;
  }
  fs::create_directories(outDir);
  const fs::path out(outDir);
  const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  const auto presets = vr::TransferFunctionPresets::builtin();

  spdlog::set_level(spdlog::level::warn);
  vr::GlContext context;
  fmt::print(
      "render_bench: GL {} | {} | EGL {}; {} threads; {}x{}, {} views per orbit, {} reps, "
      "step {} voxel (rows may differ), reference step {} voxel, ERT {}\n",
      context.renderer(), context.version(), context.platformDescription(),
      ::sysconf(_SC_NPROCESSORS_ONLN), size, size, views, reps, stepFactor, refStep, ertOn);

  preintegrationTables();

  // ---- Datasets and their references (view 0) ----
  std::vector<std::unique_ptr<Dataset>> datasets;
  auto addDataset = [&](const std::string& name, const std::string& path, const std::string& tf) {
    auto d = std::make_unique<Dataset>(
        Dataset{name, bs::Store::open(path), vr::loadTransferFunction(tf, presets), {}, 0});
    datasets.push_back(std::move(d));
    return datasets.back().get();
  };
  auto makeReference = [&](Dataset& d, const std::string& tag) -> std::optional<Rgb8> {
    const auto& h = d.store->header();
    const double mb = double(h.dims.voxelCount()) * 4.0 / 1048576.0;
    if (mb > refMaxMb) {
      fmt::print("  {}: no CPU reference ({:.0f} MB of floats > --ref-max-mb {:.0f})\n", tag, mb,
                 refMaxMb);
      return std::nullopt;
    }
    const auto t = Clock::now();
    vr::ReferenceRenderer ref(*d.store, codecs);
    vr::ReferenceSettings rs;
    rs.width = size;
    rs.height = size;
    rs.stepVoxels = refStep;
    rs.shading = d.shaded;
    const Rgb8 img = toRgb8(ref.render(peerCamera(h, 0, views), d.tf, rs));
    d.referenceSeconds = since(t);
    writeNpy(img, out / (tag + "_reference_view0.npy"));
    writePng(img, out / (tag + "_reference_view0.png"));
    fmt::print("  {}: CPU reference of view 0 in {:.1f} s\n", tag, d.referenceSeconds);
    return img;
  };

  std::vector<std::unique_ptr<Config>> configs;
  auto addConfig = [&](Dataset* d, std::string label, std::uint64_t budget, double lod, bool ess,
                       bool ert, std::string scaleTag = {}, double volumeOverBudget = 0) {
    if (!only.empty()) {
      bool wanted = false;
      for (const std::string& o : splitList(only))
        wanted = wanted || label.find(o) != std::string::npos;
      if (!wanted) return static_cast<Config*>(nullptr);
    }
    auto c = std::make_unique<Config>();
    c->data = d;
    c->label = std::move(label);
    c->budgetBytes = budget;
    c->lodTolerance = lod;
    c->ess = ess;
    c->ert = ert;
    c->scaleTag = std::move(scaleTag);
    c->volumeOverBudget = volumeOverBudget;
    c->step = stepFactor;
    c->caster = caster == "compute" ? vr::RayCaster::kCompute : vr::RayCaster::kFragment;
    configs.push_back(std::move(c));
    return configs.back().get();
  };
  // The rows every dataset gets: everything resident, one knob at a time.
  auto addStandardRows = [&](Dataset* d) {
    const std::uint64_t all = wholeStoreBudget(*d->store);
    addConfig(d, "full res (LOD 0), ESS+ERT on", all, 0, true, true);
    addConfig(d, "full res (LOD 0), ESS+ERT off", all, 0, false, false);
    // ERT at 0.99 drops up to 1% of each pixel's colour: this row separates
    // its error from the (exact) empty-space skipping.
    if (d->name == "mri") addConfig(d, "full res (LOD 0), ESS on, ERT off", all, 0, true, false);
    addConfig(d, "LOD 1 px", all, 1, true, true);
    addConfig(d, "LOD 2 px", all, 2, true, true);
    addConfig(d, "LOD 4 px", all, 4, true, true);
  };

  fmt::print("\nstores and references\n");
  Dataset* mri = nullptr;
  if (!mriPath.empty()) {
    mri = addDataset("mri", mriPath, "vtk-mri");
    const auto& h = mri->store->header();
    fmt::print("  mri: {} {} spacing {:g} mm, {} levels, {} bricks, level 0 {} MiB, store {} MiB\n",
               mriPath, h.dims.toString(), h.spacing[0], mri->store->layout().levelCount(),
               mri->store->layout().totalBricks(), mib(double(levelZeroBytes(*mri->store))),
               mib(double(mri->store->fileSize())));
    mri->reference = makeReference(*mri, "mri");
    addStandardRows(mri);
    const std::uint64_t all = wholeStoreBudget(*mri->store);
    // Trade-offs at full resolution: the step (speed against error), the ERT
    // threshold, and the compute entry point.
    for (double step : {0.75, 1.0, 1.25, 1.5})
      if (Config* c =
              addConfig(mri, fmt::format("full res, {:g} voxel step", step), all, 0, true, true))
        c->step = step;
    // Pre-integrated classification against post-classification at steps
    // 0.5, 0.75, 1 and 2 (issue 10's target: pre at 1 >= post at 0.5).
    for (double step : {0.5, 0.75, 1.0, 2.0}) {
      if (Config* c = addConfig(mri, fmt::format("full res, pre-int, {:g} voxel step", step), all,
                                0, true, true))
        c->step = step, c->preintegration = true;
    }
    if (Config* c = addConfig(mri, "full res, 2 voxel step", all, 0, true, true)) c->step = 2.0;
    // Adaptive sampling (per-sub-block strides) at three tolerances, post- and
    // pre-integrated, beside the fixed 0.5 step of the first row.
    for (double tolerance : {0.01, 0.05, 0.2}) {
      if (Config* c =
              addConfig(mri, fmt::format("full res, adaptive {:g}", tolerance), all, 0, true, true))
        c->adaptiveTolerance = tolerance;
      if (Config* c = addConfig(mri, fmt::format("full res, pre-int, adaptive {:g}", tolerance),
                                all, 0, true, true))
        c->adaptiveTolerance = tolerance, c->preintegration = true;
    }
    // Jittered ray starts: one frame, and the mean of 8 (a still camera).
    for (double step : {1.0, 2.0})
      for (int n : {1, 8}) {
        if (Config* c = addConfig(mri,
                                  fmt::format("full res, {:g} step, jitter{}", step,
                                              n > 1 ? fmt::format(" mean of {}", n) : ""),
                                  all, 0, true, true))
          c->step = step, c->jitter = true, c->accumulate = n;
        if (Config* c = addConfig(mri,
                                  fmt::format("full res, {:g} step, pre-int, jitter{}", step,
                                              n > 1 ? fmt::format(" mean of {}", n) : ""),
                                  all, 0, true, true))
          c->step = step, c->jitter = true, c->accumulate = n, c->preintegration = true;
      }
    // The LOD rule's second half: refine while the stored error exceeds the
    // budget (store units), whatever the footprint.
    for (double budget : {100.0, 60.0, 30.0})
      if (Config* c = addConfig(mri, fmt::format("LOD 4 px, error budget {:g}", budget), all, 4,
                                true, true))
        c->errorBudget = budget;
    for (double ert : {0.99, 0.995, 0.999})
      if (Config* c = addConfig(mri, fmt::format("full res, ERT {:g}", ert), all, 0, true, true))
        c->ertThreshold = ert;
    for (double step : {0.75, 1.0})
      if (Config* c = addConfig(mri, fmt::format("full res, {:g} voxel step, ERT 0.999", step), all,
                                0, true, true)) {
        c->step = step;
        c->ertThreshold = 0.999;
      }
    if (Config* c = addConfig(mri, "full res, compute shader", all, 0, true, true))
      c->caster = vr::RayCaster::kCompute;
    // Same data, the GPU budget shrunk to 1/1, 1/8 and 1/64 of level 0, LOD 1 px.
    for (int f : {1, 8, 64})
      addConfig(mri, fmt::format("volume {}x GPU budget, LOD 1", f),
                levelZeroBytes(*mri->store) / std::uint64_t(f), 1, true, true,
                fmt::format("{}x", f), double(f));
    // Shaded (Blinn-Phong, on-the-fly gradients), against a shaded reference.
    Dataset* shaded = addDataset("mri-sh", mriPath, "vtk-mri");
    shaded->shaded = true;
    shaded->reference = makeReference(*shaded, "mri-sh");
    addConfig(shaded, "shaded full res", all, 0, true, true);
    if (Config* c = addConfig(shaded, "shaded full res, 1.0 voxel step", all, 0, true, true))
      c->step = 1.0;
    addConfig(shaded, "shaded LOD 1 px", all, 1, true, true);
    // Gradients computed once per brick on upload (RGBA8_SNORM atlas).
    if (Config* c = addConfig(shaded, "shaded, pre-computed gradients", 5 * all, 0, true, true))
      c->gradients = true;
    if (Config* c =
            addConfig(shaded, "shaded, pre-computed gradients, 1.0 step", 5 * all, 0, true, true)) {
      c->gradients = true;
      c->step = 1.0;
    }
  }
  if (!vqPath.empty()) {
    // Deferred filtering (issue 10, item 4): the vq store's bricks kept
    // compressed on the GPU and decoded there, against decoded on the CPU and
    // uploaded decoded; everything resident, then a budget of 1/4 of level 0
    // (decoded), where the pool keeps more bricks resident. The reference is
    // the vq store's own: the rows measure the renderer, not the codec.
    Dataset* vq = addDataset("vq", vqPath, "vtk-mri");
    const auto& h = vq->store->header();
    fmt::print("  vq: {} {}, store {} MiB\n", vqPath, h.dims.toString(),
               mib(double(vq->store->fileSize())));
    vq->reference = makeReference(*vq, "vq");
    const std::uint64_t all = wholeStoreBudget(*vq->store);
    for (const bool gpu : {true, false}) {
      const char* where = gpu ? "GPU" : "CPU";
      if (Config* c = addConfig(vq, fmt::format("vq decoded on the {}, full res", where), all, 0,
                                true, true))
        c->gpuVqDecode = gpu;
      if (Config* c =
              addConfig(vq, fmt::format("vq decoded on the {}, volume 4x GPU budget, LOD 1", where),
                        levelZeroBytes(*vq->store) / 4, 1, true, true))
        c->gpuVqDecode = gpu;
    }
  }
  if (!floatPath.empty()) {
    // f32 data in the atlas as R32F and as R16F (half the GPU memory).
    Dataset* f32 = addDataset("float", floatPath, "grayscale");
    const auto& h = f32->store->header();
    fmt::print("  float: {} {} {}, level 0 {} MiB\n", floatPath, h.dims.toString(),
               volstream::codec::toString(h.type), mib(double(levelZeroBytes(*f32->store))));
    f32->reference = makeReference(*f32, "float");
    const std::uint64_t all = wholeStoreBudget(*f32->store);
    addConfig(f32, "f32 as R32F, full res", all, 0, true, true);
    if (Config* c = addConfig(f32, "f32 as R16F, full res", all, 0, true, true))
      c->halfFloat = true;
    for (double tolerance : {0.01, 0.05, 0.2})
      if (Config* c = addConfig(f32, fmt::format("f32 as R32F, full res, adaptive {:g}", tolerance),
                                all, 0, true, true))
        c->adaptiveTolerance = tolerance;
  }
  if (!cloudPath.empty()) {
    Dataset* cloud = addDataset("cloud", cloudPath, "cloud");
    const auto& h = cloud->store->header();
    fmt::print(
        "  cloud: {} {}, {} bricks ({} non-empty), level 0 {} MiB, store {} MiB\n", cloudPath,
        h.dims.toString(), cloud->store->layout().totalBricks(),
        [&] {
          std::uint64_t n = 0;
          for (std::uint64_t b = 0; b < cloud->store->layout().totalBricks(); ++b)
            n += cloud->store->info(b).empty() ? 0 : 1;
          return n;
        }(),
        mib(double(levelZeroBytes(*cloud->store))), mib(double(cloud->store->fileSize())));
    cloud->reference = makeReference(*cloud, "cloud");
    addStandardRows(cloud);
    // The volume grows at a fixed GPU budget (the 1x store's level 0), LOD 1 px.
    const std::uint64_t budget = cloudBudgetMb > 0 ? std::uint64_t(cloudBudgetMb * 1048576.0)
                                                   : levelZeroBytes(*cloud->store);
    addConfig(cloud, "volume 1x GPU budget, LOD 1", budget, 1, true, true, "1x",
              double(levelZeroBytes(*cloud->store)) / double(budget));
    int tagIndex = 0;
    for (const std::string& p : {cloud8Path, cloud64Path}) {
      ++tagIndex;
      if (p.empty()) continue;
      Dataset* big = addDataset(fmt::format("cloud{}", tagIndex == 1 ? 8 : 64), p, "cloud");
      const auto& bh = big->store->header();
      const double ratio = double(levelZeroBytes(*big->store)) / double(budget);
      fmt::print("  {}: {} {}, level 0 {} MiB = {:.1f}x the {} MiB GPU budget, store {} MiB\n",
                 big->name, p, bh.dims.toString(), mib(double(levelZeroBytes(*big->store))), ratio,
                 mib(double(budget)), mib(double(big->store->fileSize())));
      big->reference = makeReference(*big, big->name);
      addConfig(big, fmt::format("volume {:.0f}x GPU budget, LOD 1", ratio), budget, 1, true, true,
                fmt::format("{:.0f}x", ratio), ratio);
    }
  }
  if (configs.empty() && hugePath.empty()) {
    fmt::print(stderr, "error: give --mri, --cloud, --float and/or --huge\n");
    return 2;
  }

  auto settingsFor = [&](const Config& c) {
    vr::RenderSettings rs;
    rs.width = size;
    rs.height = size;
    rs.lodTolerancePx = c.lodTolerance;
    rs.ertThreshold = !c.ert ? 1.0 : c.ertThreshold > 0 ? c.ertThreshold : ertOn;
    rs.emptySpaceSkipping = c.ess;
    rs.stepFactor = c.step;
    rs.shading = c.data->shaded;
    rs.preintegration = c.preintegration;
    rs.jitter = c.jitter;
    rs.errorBudget = c.errorBudget;
    rs.adaptive = c.adaptiveTolerance >= 0;
    if (rs.adaptive) rs.adaptiveTolerance = c.adaptiveTolerance;
    return rs;
  };

  // ---- Renderers; view 0 refined until complete, compared with the reference ----
  fmt::print("\nview 0, refined until complete (at most 16 frames), against the reference\n");
  for (auto& c : configs) {
    vr::RendererOptions ro;
    ro.gpuBudgetBytes = c->budgetBytes;
    ro.caster = c->caster;
    ro.halfFloatAtlas = c->halfFloat;
    ro.precomputedGradients = c->gradients;
    ro.gpuVqDecode = c->gpuVqDecode;
    // The GPU-budget series runs out of core as a server would: bricks come
    // through a 256 MiB CPU cache with 2 loader threads (frames still wait).
    if (!c->scaleTag.empty()) ro.cpuCacheBytes = std::uint64_t{256} << 20;
    c->renderer = std::make_unique<vr::Renderer>(context, c->data->store, codecs, ro);
    const vr::RenderSettings rs = settingsFor(*c);
    vr::Frame f;
    for (int pass = 0; pass < 16; ++pass) {
      f = c->renderer->render(peerCamera(c->data->store->header(), 0, views), c->data->tf, rs);
      c->convergePasses = pass + 1;
      if (f.stats.completeness >= 1.0) break;
    }
    c->convergedCompleteness = f.stats.completeness;
    if (c->jitter && c->accumulate > 1) {
      // A still camera: the mean of jittered frames (frame indices 0..N-1).
      vr::FrameAccumulator acc;
      acc.add(f.image);
      for (int i = 1; i < c->accumulate; ++i) {
        vr::RenderSettings js = rs;
        js.jitterFrame = std::uint32_t(i);
        acc.add(c->renderer->render(peerCamera(c->data->store->header(), 0, views), c->data->tf, js)
                    .image);
      }
      f.image = acc.mean();
    }
    const Rgb8 img = toRgb8(f.image);
    const std::size_t index = std::size_t(&c - &configs[0]);
    const std::string tag = fmt::format("{}_{:02}", c->data->name, index);
    writePng(img, out / (tag + "_view0.png"));
    if (index == 0) writeNpy(img, out / (tag + "_view0.npy"));  // for psnr.py beside VTK's
    if (c->data->reference) c->psnr = psnrRgb8(img, *c->data->reference);
    fmt::print(
        "  {:<7} {:<34} {} slots, {} passes, completeness {:.3f}, PSNR {} dB (foreground {}), max "
        "{} "
        "-> {}\n",
        c->data->name, c->label, c->renderer->slotCount(), c->convergePasses,
        c->convergedCompleteness, fmtDb(c->psnr.full), fmtDb(c->psnr.foreground),
        c->data->reference ? fmt::format("{}/255", c->psnr.maxAbs) : std::string("-"),
        (out / (tag + "_view0.png")).string());
  }

  // ---- Timed orbits: repetitions interleaved over the configurations ----
  fmt::print("\ntimed orbits ({} views x {} reps per configuration, interleaved)\n", views, reps);
  for (int rep = 0; rep < reps; ++rep) {
    if (!beforeRep.empty()) {
      ::setenv("RENDER_BENCH_REP", std::to_string(rep + 1).c_str(), 1);
      std::fflush(stdout);
      if (const int rc = std::system(beforeRep.c_str()); rc != 0)
        fmt::print(stderr, "warning: --before-rep command exited with status {}\n", rc);
    }
    for (auto& c : configs) {
      const vr::RenderSettings rs = settingsFor(*c);
      std::vector<double> ms;
      const CpuSnapshot c0 = cpuSnapshot();
      const auto t0 = Clock::now();
      for (int v = 0; v < views; ++v) {
        const vr::Frame f =
            c->renderer->render(peerCamera(c->data->store->header(), v, views), c->data->tf, rs);
        const auto& s = f.stats;
        ms.push_back(s.ms);
        c->ms.push_back(s.ms);
        c->samplesPerRay.push_back(s.samplesPerRay);
        for (std::size_t i = 0; const double stageMs : s.stages())
          c->stageMs[i++].push_back(stageMs);
        c->bricks.push_back(double(s.bricksDrawn));
        c->bricksL0.push_back(s.bricksDrawnPerLevel.empty() ? 0.0
                                                            : double(s.bricksDrawnPerLevel[0]));
        c->completeness.push_back(s.completeness);
        (rep == 0 ? c->uploadFirst : c->uploadLater).push_back(double(s.bytesUploaded));
        c->budgetLimited += s.budgetLimited ? 1 : 0;
        c->loadErrors += s.loadErrors;
        c->holes += s.holes;
        ++c->frames;
      }
      const double wall = since(t0);
      const CpuSnapshot c1 = cpuSnapshot();
      c->wall += wall;
      c->ownCpu += c1.own - c0.own;
      c->otherCpu += (c1.machineBusy - c0.machineBusy) - (c1.own - c0.own);
      c->repMedianMs.push_back(median(ms));
      fmt::print("  rep {} {:<7} {:<34} median {:8.1f} ms  (other processes {:.2f} cores)\n",
                 rep + 1, c->data->name, c->label, median(ms),
                 ((c1.machineBusy - c0.machineBusy) - (c1.own - c0.own)) / wall);
      std::fflush(stdout);
    }
  }

  // ---- VTK ----
  const std::vector<VtkRun> gpuRuns = readVtkRuns(vtkGpu), fixedRuns = readVtkRuns(vtkFixed);
  const std::vector<VtkRun> gpuShadedRuns = readVtkRuns(vtkGpuShaded),
                            fixedShadedRuns = readVtkRuns(vtkFixedShaded);
  const Dataset* mriShaded = nullptr;
  for (const auto& d : datasets)
    if (d->name == "mri-sh") mriShaded = d.get();
  auto vtkPsnr = [&](const std::string& path, const Dataset* ref = nullptr) -> Psnr {
    if (!ref) ref = mri;
    if (path.empty() || !ref || !ref->reference) return {};
    const auto img = readNpy(path);
    if (!img) {
      fmt::print(stderr, "warning: {}: not an (H, W, 3) uint8 .npy\n", path);
      return {};
    }
    writePng(*img, out / (fs::path(path).stem().string() + ".png"));
    return psnrRgb8(*img, *ref->reference);
  };
  const Psnr gpuPsnr = vtkPsnr(vtkGpuView0), fixedPsnr = vtkPsnr(vtkFixedView0);
  const Psnr gpuShadedPsnr = vtkPsnr(vtkGpuShadedView0, mriShaded),
             fixedShadedPsnr = vtkPsnr(vtkFixedShadedView0, mriShaded);

  // ---- The table ----
  fmt::print(
      "\nRESULTS  {}x{}, {} ({}), orbit of {} views at 0 deg elevation, {} reps; ms: median over "
      "the "
      "orbit, median of the reps [min-max of rep medians]; samples/ray, bricks, completeness: mean "
      "per "
      "frame; MiB up/frame: mean, first orbit / later orbits; PSNR of view 0 vs the CPU reference "
      "({} voxel steps), 8-bit RGB, full frame (foreground); other = cores other processes kept "
      "busy\n",
      size, size, context.renderer(), context.platformDescription(), views, reps, refStep);
  fmt::print("{:<7} {:<34} {:>8} {:>17} {:>8} {:>13} {:>11} {:>6} {:>16} {:>6}\n", "data",
             "configuration", "ms", "[rep range]", "smp/ray", "bricks(L0)", "MiB up", "compl",
             "PSNR dB (fg)", "other");
  nlohmann::json summary = nlohmann::json::array();
  for (const auto& c : configs) {
    const double ms = median(c->repMedianMs);
    const auto [lo, hi] = std::minmax_element(c->repMedianMs.begin(), c->repMedianMs.end());
    const std::string bricks = fmt::format("{:.0f}({:.0f})", mean(c->bricks), mean(c->bricksL0));
    const std::string up =
        fmt::format("{:.2f}/{:.2f}", mean(c->uploadFirst) / 1048576.0,
                    c->uploadLater.empty() ? 0.0 : mean(c->uploadLater) / 1048576.0);
    fmt::print("{:<7} {:<34} {:>8.1f} {:>17} {:>8.1f} {:>13} {:>11} {:>6.3f} {:>16} {:>6.2f}{}\n",
               c->data->name, c->label, ms, fmt::format("[{:.1f}-{:.1f}]", *lo, *hi),
               mean(c->samplesPerRay), bricks, up, mean(c->completeness),
               fmt::format("{} ({})", fmtDb(c->psnr.full), fmtDb(c->psnr.foreground)),
               c->otherCpu / c->wall,
               c->budgetLimited ? fmt::format("  capped by GPU cache in {}/{} frames",
                                              c->budgetLimited, c->frames)
                                : std::string());
    summary.push_back(
        {{"data", c->data->name},
         {"config", c->label},
         {"budget_bytes", c->budgetBytes},
         {"slots", c->renderer->slotCount()},
         {"lod_tolerance", c->lodTolerance},
         {"ess", c->ess},
         {"ert", c->ert},
         {"ms_median", ms},
         {"ms_rep_medians", c->repMedianMs},
         {"samples_per_ray", mean(c->samplesPerRay)},
         {"bricks_drawn", mean(c->bricks)},
         {"bricks_drawn_l0", mean(c->bricksL0)},
         {"bytes_uploaded_first_orbit", mean(c->uploadFirst)},
         {"bytes_uploaded_later_orbits", c->uploadLater.empty() ? 0.0 : mean(c->uploadLater)},
         {"completeness", mean(c->completeness)},
         {"budget_limited_frames", c->budgetLimited},
         {"load_errors", c->loadErrors},
         {"holes", c->holes},
         {"psnr_view0",
          std::isfinite(c->psnr.full) ? nlohmann::json(c->psnr.full) : nlohmann::json()},
         {"psnr_view0_fg", std::isfinite(c->psnr.foreground) ? nlohmann::json(c->psnr.foreground)
                                                             : nlohmann::json()},
         {"other_cores", c->otherCpu / c->wall}});
    for (std::size_t i = 0; const char* stage : vr::FrameStats::kStageNames)
      summary.back()["stages_ms_median"][stage] = median(c->stageMs[i++]);
  }

  double vtkGpuBestMs = std::numeric_limits<double>::quiet_NaN(), vtkFixedBestMs = vtkGpuBestMs;
  auto vtkRow = [&](const char* name, const std::vector<VtkRun>& runs, const Psnr& p,
                    const char* data = "mri") {
    if (runs.empty()) return std::numeric_limits<double>::quiet_NaN();
    std::vector<double> r, rb, other;
    for (const auto& x : runs) {
      r.push_back(x.renderMs);
      rb.push_back(x.readbackMs);
      other.push_back(x.otherCores);
    }
    const auto [lo, hi] = std::minmax_element(r.begin(), r.end());
    if (runs.data() == gpuRuns.data()) vtkGpuBestMs = *lo;
    if (runs.data() == fixedRuns.data()) vtkFixedBestMs = *lo;
    fmt::print(
        "{:<7} {:<34} {:>8.1f} {:>17} {:>8} {:>13} {:>11} {:>6} {:>16} {:>6.2f}  +readback {:.1f} "
        "ms, {} "
        "runs of {} views\n",
        data, name, median(r), fmt::format("[{:.1f}-{:.1f}]", *lo, *hi), "-", "-", "-", "-",
        fmt::format("{} ({})", fmtDb(p.full), fmtDb(p.foreground)), median(other), median(rb),
        runs.size(), runs[0].frames);
    summary.push_back(
        {{"data", data},
         {"config", name},
         {"ms_median", median(r)},
         {"ms_readback_median", median(rb)},
         {"ms_rep_medians", r},
         {"psnr_view0", std::isfinite(p.full) ? nlohmann::json(p.full) : nlohmann::json()},
         {"psnr_view0_fg",
          std::isfinite(p.foreground) ? nlohmann::json(p.foreground) : nlohmann::json()},
         {"other_cores", median(other)}});
    return median(r);
  };
  const double vtkGpuMs = vtkRow("VTK vtkGPUVolumeRayCastMapper", gpuRuns, gpuPsnr);
  const double vtkFixedMs = vtkRow("VTK vtkFixedPointVolumeRayCast", fixedRuns, fixedPsnr);
  const double vtkGpuShadedMs =
      vtkRow("VTK vtkGPUVolumeRayCastMapper", gpuShadedRuns, gpuShadedPsnr, "mri-sh");
  const double vtkFixedShadedMs =
      vtkRow("VTK vtkFixedPointVolumeRayCast", fixedShadedRuns, fixedShadedPsnr, "mri-sh");
  if (!gpuRuns.empty()) fmt::print("  (VTK GL: {})\n", gpuRuns[0].gl);

  // Where each configuration's frame goes: median CPU wall time per stage (a
  // GL driver may defer the draw: llvmpipe rasterises during the read-back).
  fmt::print(
      "\nstages (median ms per frame: select, page, classify, cast = issuing the draw, "
      "read-back = waiting for it and reading the image)\n");
  for (const auto& c : configs) {
    std::string stages;
    for (std::size_t i = 0; const char* stage : vr::FrameStats::kStageNames)
      stages += fmt::format(" {} {:.2f}", stage, median(c->stageMs[i++]));
    fmt::print("  {:<7} {:<34}{}\n", c->data->name, c->label, stages);
  }

  // ---- Ratios and targets ----
  auto find = [&](const std::string& data, const std::string& label) -> const Config* {
    for (const auto& c : configs)
      if (c->data->name == data && c->label == label) return c.get();
    return nullptr;
  };
  fmt::print("\nratios and targets (issue 5)\n");
  if (const Config* full = find("mri", "full res (LOD 0), ESS+ERT on")) {
    const double ms = median(full->repMedianMs);
    // Issue 5's target: <= 130 ms per frame at full resolution with a PSNR no
    // worse than VTK's OpenGL mapper, judged for each full-resolution row.
    for (const char* label :
         {"full res (LOD 0), ESS+ERT on", "full res (LOD 0), ESS on, ERT off",
          "full res, 1 voxel step", "full res, 1.25 voxel step", "full res, compute shader"}) {
      const Config* c = find("mri", label);
      if (!c) continue;
      const double t = median(c->repMedianMs);
      if (std::isfinite(vtkGpuMs) && std::isfinite(vtkFixedMs))
        fmt::print(
            "  [{}] / VTK: {:.1f} ms / OpenGL mapper {:.1f} ms = {:.2f}x, / CPU mapper {:.1f} ms = "
            "{:.2f}x\n",
            label, t, vtkGpuMs, t / vtkGpuMs, vtkFixedMs, t / vtkFixedMs);
      // Other processes take whole cores for minutes at a time: the fastest
      // repetition of each is the least disturbed comparison.
      const double best = *std::min_element(c->repMedianMs.begin(), c->repMedianMs.end());
      if (std::isfinite(vtkGpuBestMs) && std::isfinite(vtkFixedBestMs))
        fmt::print(
            "  [{}] / VTK, fastest repetitions: {:.1f} / {:.1f} ms = {:.2f}x, / {:.1f} ms = "
            "{:.2f}x\n",
            label, best, vtkGpuBestMs, best / vtkGpuBestMs, vtkFixedBestMs, best / vtkFixedBestMs);
      const bool fast = t <= 130,
                 accurate = std::isfinite(gpuPsnr.full) && c->psnr.full >= gpuPsnr.full;
      fmt::print(
          "  target [{}]: {:.1f} ms vs 130 ms -> {} ({:.2f}x the target); PSNR {} dB vs VTK OpenGL "
          "{} dB "
          "-> {} ({:+.2f} dB)\n",
          label, t, fast ? "MET" : "NOT MET", t / 130.0, fmtDb(c->psnr.full), fmtDb(gpuPsnr.full),
          std::isfinite(gpuPsnr.full) ? (accurate ? "MET" : "NOT MET") : "not measured",
          c->psnr.full - gpuPsnr.full);
    }
    if (std::isfinite(fixedPsnr.full))
      fmt::print("  VTK CPU mapper PSNR {} dB, OpenGL mapper {} dB (same reference)\n",
                 fmtDb(fixedPsnr.full), fmtDb(gpuPsnr.full));
    if (const Config* lod1 = find("mri", "LOD 1 px"))
      fmt::print("  LOD 1 px: {:.1f} ms ({:.2f}x of full res), PSNR {} dB ({:+.2f} dB)\n",
                 median(lod1->repMedianMs), median(lod1->repMedianMs) / ms, fmtDb(lod1->psnr.full),
                 lod1->psnr.full - full->psnr.full);
  }
  for (const char* label :
       {"shaded full res", "shaded full res, 1.0 voxel step", "shaded LOD 1 px",
        "shaded, pre-computed gradients", "shaded, pre-computed gradients, 1.0 step"})
    if (const Config* c = find("mri-sh", label)) {
      const double t = median(c->repMedianMs);
      fmt::print(
          "  target [{}]: {:.1f} ms vs 250 ms -> {} ({:.2f}x the target); PSNR {} dB vs the "
          "shaded reference",
          label, t, t <= 250 ? "MET" : "NOT MET", t / 250.0, fmtDb(c->psnr.full));
      if (std::isfinite(vtkGpuShadedMs) && std::isfinite(vtkFixedShadedMs))
        fmt::print(
            "; / VTK shaded OpenGL {:.1f} ms = {:.2f}x ({} dB), CPU {:.1f} ms = {:.2f}x ({} dB)",
            vtkGpuShadedMs, t / vtkGpuShadedMs, fmtDb(gpuShadedPsnr.full), vtkFixedShadedMs,
            t / vtkFixedShadedMs, fmtDb(fixedShadedPsnr.full));
      fmt::print("\n");
    }
  if (const Config* r32 = find("float", "f32 as R32F, full res"))
    if (const Config* r16 = find("float", "f32 as R16F, full res"))
      fmt::print(
          "  float: R16F / R32F frame time {:.2f}, PSNR {} vs {} dB, GPU bytes per brick 1/2\n",
          median(r16->repMedianMs) / median(r32->repMedianMs), fmtDb(r16->psnr.full),
          fmtDb(r32->psnr.full));
  for (const std::string data : {"mri", "cloud"}) {
    const Config* on = find(data, "full res (LOD 0), ESS+ERT on");
    const Config* off = find(data, "full res (LOD 0), ESS+ERT off");
    if (on && off)
      fmt::print(
          "  {}: ESS+ERT take {:.2f}x fewer samples per ray and are {:.2f}x faster; PSNR {} vs {} "
          "dB\n",
          data, mean(off->samplesPerRay) / mean(on->samplesPerRay),
          median(off->repMedianMs) / median(on->repMedianMs), fmtDb(on->psnr.full),
          fmtDb(off->psnr.full));
  }
  for (const std::string data : {"mri", "cloud"}) {
    const Config *one = nullptr, *last = nullptr;
    for (const auto& c : configs)
      if (!c->scaleTag.empty() && (c->data->name.rfind(data, 0) == 0)) {
        if (!one) one = c.get();
        last = c.get();
      }
    for (const auto& c : configs)
      if (one && c.get() != one && c.get() != last && !c->scaleTag.empty() &&
          c->data->name.rfind(data, 0) == 0)
        fmt::print("  {}: frame time at {:.0f}x / at {:.0f}x the GPU budget = {:.2f}\n", data,
                   c->volumeOverBudget, one->volumeOverBudget,
                   median(c->repMedianMs) / median(one->repMedianMs));
    if (one && last && one != last) {
      const double r = median(last->repMedianMs) / median(one->repMedianMs);
      fmt::print(
          "  {}: frame time at {:.0f}x / at {:.0f}x the GPU budget = {:.1f} / {:.1f} ms = {:.2f} "
          "(target "
          "<= 1.5) -> {}\n",
          data, last->volumeOverBudget, one->volumeOverBudget, median(last->repMedianMs),
          median(one->repMedianMs), r, r <= 1.5 ? "MET" : "NOT MET");
    }
  }
  // ---- Issue 10's frame-time targets, judged for every full-resolution row ----
  // Unshaded: <= 100 ms at >= 57.5 dB; shaded (either gradient path): <= 150
  // ms at >= 40 dB against the shaded reference. PSNR: view 0, 8-bit RGB.
  struct FrameTarget {
    const char* data;
    const char* what;
    double ms, db;
  };
  fmt::print("\ntargets (issue 10)\n");
  for (const FrameTarget& target :
       {FrameTarget{"mri", "unshaded", 100, 57.5}, FrameTarget{"mri-sh", "shaded", 150, 40}}) {
    const Config* fastest = nullptr;
    for (const auto& c : configs) {
      if (c->data->name != target.data || c->lodTolerance != 0 || c->accumulate > 1 ||
          c->budgetLimited > 0 || !std::isfinite(c->psnr.full) || c->repMedianMs.empty())
        continue;
      const double t = median(c->repMedianMs);
      const bool met = t <= target.ms && c->psnr.full >= target.db;
      fmt::print("  {} [{}]: {:.1f} ms ({:.2f}x of {:g}), {} dB (>= {:g}) -> {}\n", target.what,
                 c->label, t, t / target.ms, target.ms, fmtDb(c->psnr.full), target.db,
                 met ? "MET" : "not met");
      if (c->psnr.full >= target.db && (!fastest || t < median(fastest->repMedianMs)))
        fastest = c.get();
    }
    if (fastest)
      fmt::print("  {}: the fastest row at >= {:g} dB is [{}], {:.1f} ms -> {}\n", target.what,
                 target.db, fastest->label, median(fastest->repMedianMs),
                 median(fastest->repMedianMs) <= target.ms ? "MET" : "NOT MET");
  }

  // ---- Uploads: the PBO ring against uploads from client memory ----
  if (mri) {
    fmt::print("\nuploads (view 0 of the MRI from an empty GPU cache; upload time only)\n");
    for (bool pbo : {true, false}) {
      std::vector<double> mbps;
      for (int r = 0; r < 3; ++r) {
        vr::RendererOptions ro;
        ro.gpuBudgetBytes = wholeStoreBudget(*mri->store);
        ro.uploadBytesPerFrame = ro.gpuBudgetBytes;
        ro.pboUploads = pbo;
        vr::Renderer renderer(context, mri->store, codecs, ro);
        vr::RenderSettings rs;
        rs.width = rs.height = 64;
        const vr::Frame f =
            renderer.render(peerCamera(mri->store->header(), 0, views), mri->tf, rs);
        mbps.push_back(double(f.stats.bytesUploaded) / 1048576.0 / (f.stats.uploadMs / 1000.0));
      }
      fmt::print("  {:<28} {:8.0f} MiB/s (median of 3)\n",
                 pbo ? "PBO ring (persistent map)" : "from client memory", median(mbps));
    }
  }

  // ---- Larger than RAM: time to the first frame and to a complete frame ----
  nlohmann::json huge = nlohmann::json::array();
  if (!hugePath.empty()) {
    configs.clear();  // the other renderers' atlases go first
    const auto tOpen = Clock::now();
    const auto store = bs::Store::open(hugePath);
    const double openSeconds = since(tOpen);
    const auto& h = store->header();
    const vr::TransferFunction tf = vr::loadTransferFunction("cloud", presets);
    const vr::Camera camera = vr::orbitCamera(vr::worldBox(h), 0, 1);
    fmt::print(
        "\nlarger than RAM: {} {} {}, level 0 {:.1f} GiB, store {} MiB (opened in {:.2f} s); GPU "
        "budget 256 MiB, CPU cache 1 GiB, 2 loader threads, {}x{}, LOD 1 px, default view\n",
        hugePath, h.dims.toString(), volstream::codec::toString(h.type),
        double(levelZeroBytes(*store)) / 1073741824.0, mib(double(store->fileSize())), openSeconds,
        size, size);
    for (bool wait : {false, true}) {
      vr::RendererOptions ro;
      ro.gpuBudgetBytes = std::uint64_t{256} << 20;
      ro.cpuCacheBytes = std::uint64_t{1} << 30;
      ro.loaderThreads = 2;
      ro.waitForBricks = wait;
      vr::RenderSettings rs;
      rs.width = rs.height = size;
      const auto t0 = Clock::now();
      vr::Renderer renderer(context, store, codecs, ro);
      double firstMs = 0, completeMs = std::numeric_limits<double>::quiet_NaN(), firstCompl = 0;
      int frames = 0;
      std::uint64_t uploaded = 0;
      vr::FrameStats last;
      while (since(t0) < 120.0) {
        const vr::Frame f = renderer.render(camera, tf, rs);
        ++frames;
        uploaded += f.stats.bytesUploaded;
        last = f.stats;
        if (frames == 1) {
          firstMs = since(t0) * 1000.0;
          firstCompl = f.stats.completeness;
        }
        if (f.stats.completeness >= 1.0) {
          completeMs = since(t0) * 1000.0;
          break;
        }
      }
      fmt::print(
          "  {:<34} first frame {:8.1f} ms (completeness {:.3f}), complete after {} frames at "
          "{:8.1f} ms; last frame {:.1f} ms, {} bricks drawn, {} MiB uploaded in all, peak RSS {} "
          "MiB\n",
          wait ? "waiting for reads (sync)" : "never waiting (async loaders)", firstMs, firstCompl,
          frames, completeMs, last.ms, last.bricksDrawn, mib(double(uploaded)),
          mib(double(peakRssBytes())));
      huge.push_back({{"mode", wait ? "sync" : "async"},
                      {"first_frame_ms", firstMs},
                      {"first_frame_completeness", firstCompl},
                      {"complete_ms",
                       std::isfinite(completeMs) ? nlohmann::json(completeMs) : nlohmann::json()},
                      {"frames", frames},
                      {"bricks_drawn", last.bricksDrawn},
                      {"bytes_uploaded", uploaded}});
    }
  }

  if (!jsonPath.empty()) {
    std::ofstream j(jsonPath);
    j << nlohmann::json({{"gl_renderer", context.renderer()},
                         {"size", size},
                         {"views", views},
                         {"reps", reps},
                         {"reference_step", refStep},
                         {"rows", summary},
                         {"larger_than_ram", huge}})
             .dump(1)
      << "\n";
  }
  fmt::print("render_bench: done; images in {}\n", out.string());
  return 0;
}

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    fmt::print(stderr, "render_bench: error: {}\n", e.what());
    return 1;
  }
}
