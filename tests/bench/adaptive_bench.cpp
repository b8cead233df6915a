// adaptive_bench: adaptive sampling (issue 10 item 2) against the fixed step,
// paired per frame: for each view of an orbit (the VTK peer scene's cameras,
// as render_bench) and each round, every configuration in turn on one warm
// renderer, so that load from other processes hits them alike. Prints per
// configuration the mean samples per ray, the median frame ms, the median of
// the per-frame ratio to the fixed step (post- or pre-integrated) and the PSNR
// (peak 1, float RGBA) and max pixel error of view 0 against the CPU reference
// at 0.25 voxel. Not a test.
//
//   adaptive_bench SIZE VIEWS ROUNDS STORE TF [STORE TF ...]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

namespace bs = volstream::brickstore;
namespace vr = volstream::render;

vr::Camera peerCamera(const bs::StoreHeader& h, int index, int count) {
  const vr::Vec3 s{h.spacing[0], h.spacing[1], h.spacing[2]};
  const vr::Vec3 lo = s * 0.5;
  const vr::Vec3 hi =
      vr::Vec3{double(h.dims.x) - 0.5, double(h.dims.y) - 0.5, double(h.dims.z) - 0.5} * s;
  const vr::Vec3 centre = (lo + hi) * 0.5;
  const double radius = 0.5 * vr::length(hi - lo);
  const double distance = radius / std::sin(30.0 * std::numbers::pi / 360.0);
  const double azimuth =
      -0.5 * std::numbers::pi + 2.0 * std::numbers::pi * double(index) / double(count);
  vr::Camera c;
  c.fovYDegrees = 30.0 / 1.3;
  c.target = centre;
  c.up = {0, 0, 1};
  c.eye = centre + vr::Vec3{std::cos(azimuth), std::sin(azimuth), 0.0} * distance;
  return c;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

int main(int argc, char** argv) {
  if (argc < 6 || argc % 2 != 0) {
    fmt::print(stderr, "usage: adaptive_bench SIZE VIEWS ROUNDS STORE TF [STORE TF ...]\n");
    return 2;
  }
  const int size = std::stoi(argv[1]), views = std::stoi(argv[2]), rounds = std::stoi(argv[3]);
  const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  const auto presets = vr::TransferFunctionPresets::builtin();
  vr::GlContext context;
  for (int a = 4; a + 1 < argc; a += 2) {
    const std::string path = argv[a], tfName = argv[a + 1];
    auto store = bs::Store::open(path);
    const vr::TransferFunction tf = vr::loadTransferFunction(tfName, presets);
    vr::RendererOptions ro;
    ro.gpuBudgetBytes = std::uint64_t{1} << 30;
    vr::Renderer renderer(context, store, codecs, ro);
    vr::ReferenceRenderer reference(*store, codecs);
    vr::ReferenceSettings rs;
    rs.width = rs.height = size;
    rs.stepVoxels = 0.25;
    const vr::Image truth = reference.render(peerCamera(store->header(), 0, views), tf, rs);
    struct Row {
      std::string label;
      bool adaptive, pre;
      double tolerance;
      std::vector<double> ms, ratio, spr;
      vr::ImageDiff diff;
    };
    std::vector<Row> rows;
    for (bool pre : {false, true})
      for (double t : {-1.0, 0.01, 0.05, 0.2})
        rows.push_back(
            {fmt::format("{}{}", pre ? "pre-int, " : "",
                         t < 0 ? std::string("fixed 0.5") : fmt::format("adaptive {:g}", t)),
             t >= 0,
             pre,
             t,
             {},
             {},
             {},
             {}});
    auto settings = [&](const Row& r) {
      vr::RenderSettings s;
      s.width = s.height = size;
      s.lodTolerancePx = 0;
      s.stepFactor = 0.5;
      s.preintegration = r.pre;
      s.adaptive = r.adaptive;
      if (r.adaptive) s.adaptiveTolerance = r.tolerance;
      return s;
    };
    for (auto& r : rows) {  // warm-up, view 0 against the reference
      vr::Frame f;
      for (int i = 0; i < 16; ++i) {
        f = renderer.render(peerCamera(store->header(), 0, views), tf, settings(r));
        if (f.stats.completeness >= 1) break;
      }
      r.diff = vr::compareImages(f.image, truth);
    }
    for (int round = 0; round < rounds; ++round)
      for (int v = 0; v < views; ++v) {
        const vr::Camera cam = peerCamera(store->header(), v, views);
        double base[2] = {0, 0};
        for (auto& r : rows) {
          const vr::Frame f = renderer.render(cam, tf, settings(r));
          r.ms.push_back(f.stats.ms);
          r.spr.push_back(f.stats.samplesPerRay);
          if (!r.adaptive) base[r.pre] = f.stats.ms;
          r.ratio.push_back(f.stats.ms / base[r.pre]);
        }
      }
    fmt::print("\n{} ({}), {}x{}, {} views x {} rounds, paired\n", path, tfName, size, size, views,
               rounds);
    fmt::print("  {:<26} {:>9} {:>10} {:>9} {:>9} {:>10}\n", "configuration", "smp/ray",
               "median ms", "ms ratio", "PSNR dB", "max err");
    for (auto& r : rows) {
      double spr = 0;
      for (double x : r.spr) spr += x;
      fmt::print("  {:<26} {:>9.1f} {:>10.1f} {:>9.3f} {:>9.2f} {:>7.1f}/255\n", r.label,
                 spr / double(r.spr.size()), median(r.ms), median(r.ratio), r.diff.psnr,
                 r.diff.maxError * 255);
    }
  }
  return 0;
}
