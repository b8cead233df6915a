// codec_rd: rate against distortion of every brick codec on bricked volumes
// (issue 4, "Benchmark: rate against distortion"). Each volume is cut into
// bricks of B^3 interior voxels plus an apron of A voxels on each side (voxels
// outside the volume are clamped copies of the border, as the store builds
// them); every brick is coded on its own and its whole payload counted. For each
// codec setting it prints bits per volume voxel, ratio against the source type,
// PSNR (20 log10(range / RMSE) over the interior voxels inside the volume, range
// = the volume's max - min), max abs error, encode and decode speed (one
// thread, CPU time; MB/s of source-type brick bytes, apron included, and
// Mvoxel/s), and
// whether each max-error bound held on every voxel of every brick. It writes a
// PNG of PSNR against bits per voxel per volume and brick size. Not a test.
//
//   codec_rd [--quick] [--brick 32,64] [--apron 2] [--family NAME]... [--png-dir DIR]
//            [VOLUME ...]
//
// VOLUME is anything the importers open (a NIfTI path, "phantom:KIND:XxYxZ:TYPE");
// the default is ch2better (u8), inia19-t1-brain (f32) and a Marschner-Lobb
// phantom (u16). --quick: ch2better only, B = 32, fewer settings (a few minutes).
// --family NAME (repeatable): only the settings of that family ("wavelet step").
// The wavelet families measure the levers of issue 11 one each: "wavelet psnr"
// (per-brick PSNR bisection, octree + range coder: kind 4) against "wavelet
// psnr zstd" (the run-length + zstd layout, kind 2); "wavelet step" (one
// quantiser step for the whole volume) against "wavelet step zstd"; and
// "wavelet step no apron" (the same bricks coded without their apron, as a
// store with rebuilt aprons codes them: `volstream build --apron-coding
// rebuilt`, the default for wavelet; FORMAT.md "Apron coding"). The families
// without "zstd" in their name pass entropy=octree (the codec's default is
// the zstd layout).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <OpenImageIO/imagebuf.h>
#include <OpenImageIO/imagebufalgo.h>
#include <fmt/format.h>

#include <volstream/brickstore/importer.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/metrics.h>

#include "bench_support.h"

namespace bs = volstream::brickstore;
namespace vc = volstream::codec;
using Clock = std::chrono::steady_clock;

namespace {

using volstream::testing::secondsSince;

/// CPU time of the calling thread: codec speeds are single-thread figures, and
/// CPU time keeps them meaningful on a machine that other jobs share.
double threadSeconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + double(ts.tv_nsec) * 1e-9;
}

/// A whole volume in memory (the benchmark's inputs are small).
struct Volume {
  std::string name;
  bs::Dims dims;
  vc::VoxelType type = vc::VoxelType::kU8;
  std::vector<std::byte> voxels;
  double min = 0, max = 0;

  std::size_t w() const { return vc::bytesPerVoxel(type); }
  double value(std::uint64_t x, std::uint64_t y, std::uint64_t z) const {
    const std::size_t i = std::size_t((z * dims.y + y) * dims.x + x);
    return vc::visitVoxelType(type, [&]<typename T>() {
      T v;
      std::memcpy(&v, voxels.data() + i * sizeof(T), sizeof(T));
      return double(v);
    });
  }
};

Volume loadVolume(const std::string& spec) {
  auto source = bs::ImporterRegistry::withBuiltins().open(spec);
  const bs::VolumeDesc& desc = source->desc();
  Volume v;
  v.name = std::filesystem::path(spec).filename().string();
  if (spec.rfind("phantom:", 0) == 0) v.name = spec.substr(8);
  for (char& c : v.name)
    if (c == ':' || c == '/') c = '_';
  v.dims = desc.dims;
  v.type = desc.type;
  v.voxels.resize(desc.totalBytes());
  source->readSlab(0, desc.dims.z, v.voxels);
  const vc::BrickShape whole{v.type, std::uint32_t(v.dims.x), std::uint32_t(v.dims.y),
                             std::uint32_t(v.dims.z)};
  const vc::BrickStats stats = vc::brickStats(whole, v.voxels);
  v.min = stats.min;
  v.max = stats.max;
  return v;
}

/// Brick (i, j, k) with apron A: voxel (x, y, z) of the brick is the volume's
/// voxel (iB + x - A, ...) clamped into the volume.
void cutBrick(const Volume& v, std::uint32_t b, std::uint32_t a, std::uint64_t i, std::uint64_t j,
              std::uint64_t k, std::vector<std::byte>& out) {
  const std::uint32_t e = b + 2 * a;
  const std::size_t w = v.w();
  out.resize(std::size_t(e) * e * e * w);
  auto clampAxis = [](std::int64_t c, std::uint64_t n) {
    return std::uint64_t(std::clamp<std::int64_t>(c, 0, std::int64_t(n) - 1));
  };
  std::size_t o = 0;
  for (std::uint32_t z = 0; z < e; ++z) {
    const std::uint64_t gz = clampAxis(std::int64_t(k * b + z) - a, v.dims.z);
    for (std::uint32_t y = 0; y < e; ++y) {
      const std::uint64_t gy = clampAxis(std::int64_t(j * b + y) - a, v.dims.y);
      for (std::uint32_t x = 0; x < e; ++x, o += w) {
        const std::uint64_t gx = clampAxis(std::int64_t(i * b + x) - a, v.dims.x);
        std::memcpy(out.data() + o, v.voxels.data() + ((gz * v.dims.y + gy) * v.dims.x + gx) * w,
                    w);
      }
    }
  }
}

struct Setting {
  std::string family;  ///< one curve in the plot, e.g. "wavelet max_error"
  std::string codec;
  vc::CodecParams params;
  std::optional<double> bound;  ///< a max abs error every voxel must meet
  /// Apron coded for this setting when not the run's: 0 measures the lever
  /// "code the interior only, rebuild the apron from the neighbours on load".
  std::optional<std::uint32_t> apron;
};

struct Row {
  Setting setting;
  double bpv = 0, ratio = 0, psnr = 0, maxAbs = 0;
  double encodeMBs = 0, decodeMBs = 0, decodeMvox = 0;
  std::size_t boundViolations = 0;
};

std::string paramsText(const vc::CodecParams& params) {
  std::string s;
  for (const auto& [k, v] : params) s += (s.empty() ? "" : ",") + k + "=" + v;
  return s.empty() ? "-" : s;
}

std::string number(double v) {
  std::string s = fmt::format("{:.6g}", v);
  return s;
}

Row runSetting(const vc::CodecRegistry& registry, const Volume& v, std::uint32_t b,
               std::uint32_t runApron, const Setting& setting) {
  const std::uint32_t a = setting.apron.value_or(runApron);
  const auto codec = registry.create(setting.codec, setting.params);
  const std::uint32_t e = b + 2 * a;
  const vc::BrickShape shape{v.type, e, e, e};
  const std::uint64_t bx = (v.dims.x + b - 1) / b, by = (v.dims.y + b - 1) / b,
                      bz = (v.dims.z + b - 1) / b;
  std::vector<std::vector<std::byte>> payloads;
  payloads.reserve(std::size_t(bx * by * bz));
  std::vector<std::byte> brick, decoded(shape.byteSize());
  double encodeSeconds = 0;
  std::size_t payloadBytes = 0;
  for (std::uint64_t k = 0; k < bz; ++k)
    for (std::uint64_t j = 0; j < by; ++j)
      for (std::uint64_t i = 0; i < bx; ++i) {
        cutBrick(v, b, a, i, j, k, brick);
        const double t = threadSeconds();
        payloads.push_back(codec->encode(shape, brick));
        encodeSeconds += threadSeconds() - t;
        payloadBytes += payloads.back().size();
      }
  // Decode speed: every payload into one buffer, repeated to at least 0.3 s.
  double decodeSeconds = 0;
  std::size_t decodedBricks = 0;
  while (decodeSeconds < 0.3) {
    const double t = threadSeconds();
    for (const auto& p : payloads)
      if (codec->decode(shape, p, decoded))
        throw std::runtime_error(setting.codec + ": decode failed");
    decodeSeconds += threadSeconds() - t;
    decodedBricks += payloads.size();
  }
  // Errors: interior voxels inside the volume for PSNR and max abs; every voxel
  // of every brick for the bound.
  Row row{setting};
  double squared = 0;
  std::size_t counted = 0;
  std::size_t index = 0;
  for (std::uint64_t k = 0; k < bz; ++k)
    for (std::uint64_t j = 0; j < by; ++j)
      for (std::uint64_t i = 0; i < bx; ++i, ++index) {
        cutBrick(v, b, a, i, j, k, brick);
        if (codec->decode(shape, payloads[index], decoded))
          throw std::runtime_error(setting.codec + ": decode failed");
        if (setting.bound) {
          const vc::BrickError all = vc::measureError(shape, brick, decoded);
          if (all.maxAbsError > *setting.bound || all.nanMismatches || all.infMismatches)
            ++row.boundViolations;
        }
        vc::BrickRegion region{a, a, a, 0, 0, 0};
        region.nx = std::uint32_t(std::min<std::uint64_t>(b, v.dims.x - i * b));
        region.ny = std::uint32_t(std::min<std::uint64_t>(b, v.dims.y - j * b));
        region.nz = std::uint32_t(std::min<std::uint64_t>(b, v.dims.z - k * b));
        const vc::BrickError err = vc::measureError(shape, brick, decoded, region);
        squared += err.rmsError * err.rmsError * double(err.finiteVoxels);
        counted += err.finiteVoxels;
        row.maxAbs = std::max(row.maxAbs, err.maxAbsError);
      }
  const double volumeVoxels = double(v.dims.voxelCount());
  const double rmse = counted ? std::sqrt(squared / double(counted)) : 0;
  row.psnr =
      rmse > 0 ? 20 * std::log10((v.max - v.min) / rmse) : std::numeric_limits<double>::infinity();
  row.bpv = double(payloadBytes) * 8 / volumeVoxels;
  row.ratio = volumeVoxels * double(v.w()) / double(payloadBytes);
  const double brickBytes = double(shape.byteSize());
  row.encodeMBs = brickBytes * double(payloads.size()) / encodeSeconds / 1e6;
  row.decodeMBs = brickBytes * double(decodedBricks) / decodeSeconds / 1e6;
  row.decodeMvox = double(shape.voxelCount()) * double(decodedBricks) / decodeSeconds / 1e6;
  return row;
}

std::vector<Setting> settingsFor(const Volume& v, bool quick) {
  const bool integer = v.type != vc::VoxelType::kF32;
  const double range = v.max - v.min;
  std::vector<Setting> s;
  auto add = [&](std::string family, std::string codec, vc::CodecParams params,
                 std::optional<double> bound = std::nullopt,
                 std::optional<std::uint32_t> apron = std::nullopt) {
    s.push_back({std::move(family), std::move(codec), std::move(params), bound, apron});
  };
  // --quick keeps what brackets 40 and 50 dB on ch2better for both lossy
  // codecs, and the cheap lossless references.
  using List = std::vector<double>;
  add("raw", "raw", {});
  for (int level : quick ? std::vector<int>{1} : std::vector<int>{1, 9, 19})
    add("zstd", "zstd", {{"level", std::to_string(level)}});
  if (!quick) add("wavelet lossless", "wavelet", {{"mode", "lossless"}}, 0.0);
  // Bounds in the voxels' unit: integers step by whole values (scaled for
  // types with a larger range), floats by fractions of the range.
  List errors, tolerances;
  if (integer) {
    const double unit = std::max(1.0, std::round(range / 130));
    for (double e : quick ? List{1, 6} : List{1, 2, 3, 4, 6, 8, 12, 16}) errors.push_back(e * unit);
    for (double t : quick ? List{16, 64, 128, 256} : List{4, 8, 16, 32, 64, 128, 256, 512})
      tolerances.push_back(t * unit);
  } else {
    for (double f : quick ? List{0.01, 0.04} : List{0.002, 0.005, 0.01, 0.02, 0.04, 0.08})
      errors.push_back(f * range);
    for (double f :
         quick ? List{0.1, 0.4, 0.8, 1.6} : List{0.025, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2})
      tolerances.push_back(f * range);
  }
  // A bound is checked against the value the codec parses from its text.
  for (double e : errors)
    add("wavelet max_error", "wavelet", {{"max_error", number(e)}, {"entropy", "octree"}},
        std::stod(number(e)));
  // The levers of issue 11, one family each: the coefficient coder (octree set
  // partitioning + range coder, the default, against the run-length + zstd
  // layout), one quantiser step for the whole volume instead of a per-brick
  // PSNR bisection, and the apron not coded at all (its cost).
  const List psnrs = quick ? List{32, 36, 42, 48} : List{32, 35, 38, 41, 44, 47, 50, 53, 56};
  for (double p : psnrs)
    add("wavelet psnr", "wavelet",
        {{"psnr", number(p)}, {"range", number(range)}, {"entropy", "octree"}});
  for (double p : psnrs)
    add("wavelet psnr zstd", "wavelet",
        {{"psnr", number(p)}, {"range", number(range)}, {"entropy", "zstd"}});
  const List steps =
      quick ? List{0.008, 0.011, 0.016, 0.032, 0.045, 0.064, 0.09, 0.13, 0.18}
            : List{0.004, 0.006, 0.008, 0.011, 0.016, 0.023, 0.032, 0.045, 0.064, 0.09, 0.13, 0.18};
  for (double f : steps)
    add("wavelet step", "wavelet", {{"step", number(f * range)}, {"entropy", "octree"}});
  for (double f : steps)
    add("wavelet step zstd", "wavelet", {{"step", number(f * range)}, {"entropy", "zstd"}});
  for (double f : steps)
    add("wavelet step no apron", "wavelet", {{"step", number(f * range)}, {"entropy", "octree"}},
        {}, 0);
  for (double f : steps)
    add("wavelet step zstd no apron", "wavelet", {{"step", number(f * range)}, {"entropy", "zstd"}},
        {}, 0);
  for (double t : tolerances)
    add("zfp tolerance", "zfp", {{"tolerance", number(t)}}, std::stod(number(t)));
  // ZFP coded as a store with rebuilt aprons codes it (the default for zfp
  // too): the fair comparison for "wavelet step no apron".
  for (double t : tolerances)
    add("zfp tolerance no apron", "zfp", {{"tolerance", number(t)}}, std::stod(number(t)), 0);
  for (double r : quick ? List{1} : List{0.5, 1, 2, 4, 8})
    add("zfp rate", "zfp", {{"rate", number(r)}});
  return s;
}

// ---------------------------------------------------------------------------
// The plot: PSNR (y) against bits per voxel (x, log scale), one polyline per
// family, axes with ticks, a legend with coloured boxes; text where a font is found.

void writePlot(const std::string& path, const std::string& title, const std::vector<Row>& rows) {
  constexpr int kW = 960, kH = 640, kLeft = 80, kRight = 220, kTop = 50, kBottom = 60;
  OIIO::ImageBuf img(OIIO::ImageSpec(kW, kH, 3, OIIO::TypeDesc::UINT8));
  OIIO::ImageBufAlgo::fill(img, {1.0f, 1.0f, 1.0f});
  std::map<std::string, std::vector<std::pair<double, double>>> curves;
  double xmin = 1e9, xmax = 0, ymin = 1e9, ymax = 0;
  for (const Row& r : rows) {
    if (!std::isfinite(r.psnr) || r.bpv <= 0) continue;
    curves[r.setting.family].push_back({r.bpv, r.psnr});
    xmin = std::min(xmin, r.bpv);
    xmax = std::max(xmax, r.bpv);
    ymin = std::min(ymin, r.psnr);
    ymax = std::max(ymax, r.psnr);
  }
  if (curves.empty()) return;
  const double lx0 = std::floor(std::log2(xmin)), lx1 = std::ceil(std::log2(xmax));
  const double y0 = std::floor(ymin / 5) * 5, y1 = std::ceil(ymax / 5) * 5 + (ymax == ymin ? 5 : 0);
  const int pw = kW - kLeft - kRight, ph = kH - kTop - kBottom;
  auto px = [&](double bpv) { return kLeft + int((std::log2(bpv) - lx0) / (lx1 - lx0) * pw); };
  auto py = [&](double db) { return kTop + ph - int((db - y0) / (y1 - y0) * ph); };
  const float black[] = {0, 0, 0}, grey[] = {0.85f, 0.85f, 0.85f};
  namespace iba = OIIO::ImageBufAlgo;
  bool text = true;
  auto label = [&](int x, int y, const std::string& s, iba::TextAlignX ax, iba::TextAlignY ay) {
    if (text) text = iba::render_text(img, x, y, s, 14, "DejaVuSans", black, ax, ay);
  };
  for (double l = lx0; l <= lx1; ++l) {
    const int x = px(std::exp2(l));
    iba::render_line(img, x, kTop, x, kTop + ph, grey);
    iba::render_line(img, x, kTop + ph, x, kTop + ph + 6, black);
    label(x, kTop + ph + 10, number(std::exp2(l)), iba::TextAlignX::Center, iba::TextAlignY::Top);
  }
  for (double db = y0; db <= y1; db += 5) {
    const int y = py(db);
    iba::render_line(img, kLeft, y, kLeft + pw, y, grey);
    iba::render_line(img, kLeft - 6, y, kLeft, y, black);
    label(kLeft - 10, y, number(db), iba::TextAlignX::Right, iba::TextAlignY::Center);
  }
  iba::render_box(img, kLeft, kTop, kLeft + pw, kTop + ph, black);
  label(kLeft + pw / 2, kH - 15, "bits per voxel (log scale)", iba::TextAlignX::Center,
        iba::TextAlignY::Baseline);
  label(10, kTop - 15, "PSNR (dB)", iba::TextAlignX::Left, iba::TextAlignY::Baseline);
  label(kLeft + pw / 2, 25, title, iba::TextAlignX::Center, iba::TextAlignY::Baseline);
  const float palette[][3] = {{0.85f, 0.1f, 0.1f}, {0.1f, 0.4f, 0.85f},  {0.1f, 0.65f, 0.2f},
                              {0.9f, 0.55f, 0.0f}, {0.55f, 0.2f, 0.75f}, {0.4f, 0.4f, 0.4f},
                              {0.0f, 0.7f, 0.7f},  {0.7f, 0.5f, 0.3f}};
  int c = 0;
  for (auto& [family, points] : curves) {
    const float* color = palette[c % 8];
    std::sort(points.begin(), points.end());
    for (std::size_t i = 0; i < points.size(); ++i) {
      const int x = px(points[i].first), y = py(points[i].second);
      iba::render_box(img, x - 3, y - 3, x + 3, y + 3, {color, 3}, true);
      if (i > 0)  // two pixels wide
        for (int d : {0, 1})
          iba::render_line(img, px(points[i - 1].first), py(points[i - 1].second) + d, x, y + d,
                           {color, 3});
    }
    const int ly = kTop + 10 + 24 * c;
    iba::render_box(img, kLeft + pw + 20, ly, kLeft + pw + 36, ly + 16, {color, 3}, true);
    label(kLeft + pw + 44, ly + 8, family, iba::TextAlignX::Left, iba::TextAlignY::Center);
    ++c;
  }
  if (!img.write(path)) fmt::print("cannot write {}: {}\n", path, img.geterror());
}

void printRows(const std::vector<Row>& rows) {
  fmt::print("{:<22} {:<30} {:>7} {:>7} {:>7} {:>9} {:>8} {:>8} {:>8} {:>6}\n", "codec", "params",
             "bpv", "ratio", "PSNR", "max abs", "enc MB/s", "dec MB/s", "dec Mv/s", "bound");
  for (const Row& r : rows) {
    const std::string bound = !r.setting.bound         ? "-"
                              : r.boundViolations == 0 ? "ok"
                                                       : fmt::format("FAIL {}", r.boundViolations);
    fmt::print(
        "{:<22} {:<30} {:>7.3f} {:>7.2f} {:>7.2f} {:>9.4g} {:>8.1f} {:>8.1f} {:>8.1f} {:>6}\n",
        r.setting.family, paramsText(r.setting.params), r.bpv, r.ratio, r.psnr, r.maxAbs,
        r.encodeMBs, r.decodeMBs, r.decodeMvox, bound);
  }
}

/// Bits per voxel and decode speed a family needs for `db` dB, interpolated
/// (linearly in log bpv) between its two settings around it; nullopt outside.
std::optional<std::pair<double, double>> atPsnr(const std::vector<Row>& rows,
                                                const std::string& family, double db) {
  std::vector<const Row*> points;
  for (const Row& r : rows)
    if (r.setting.family == family && std::isfinite(r.psnr)) points.push_back(&r);
  std::sort(points.begin(), points.end(),
            [](const Row* a, const Row* b) { return a->bpv < b->bpv; });
  for (std::size_t i = 0; i + 1 < points.size(); ++i) {
    const Row& a = *points[i];
    const Row& b = *points[i + 1];
    if ((a.psnr - db) * (b.psnr - db) > 0 || a.psnr == b.psnr) continue;
    const double t = (db - a.psnr) / (b.psnr - a.psnr);
    return std::pair{std::exp(std::log(a.bpv) + t * (std::log(b.bpv) - std::log(a.bpv))),
                     a.decodeMvox + t * (b.decodeMvox - a.decodeMvox)};
  }
  return std::nullopt;
}

/// The rate comparison the targets are stated in: each lossy family's bits per
/// voxel at 40 and 50 dB, and the wavelet families against ZFP fixed accuracy.
void printSummary(const std::vector<Row>& rows) {
  std::vector<std::string> families;
  for (const Row& r : rows)
    if (std::find(families.begin(), families.end(), r.setting.family) == families.end())
      families.push_back(r.setting.family);
  for (double db : {40.0, 50.0}) {
    const auto zfp = atPsnr(rows, "zfp tolerance", db);
    for (const std::string& f : families) {
      const auto at = atPsnr(rows, f, db);
      if (!at) continue;
      std::string versus;
      if (zfp && f.rfind("wavelet", 0) == 0)
        versus = fmt::format("  {:.2f}x fewer bits than zfp tolerance, {:.2f}x its decode speed",
                             zfp->first / at->first, at->second / zfp->second);
      // Without the apron, also against ZFP without it.
      const auto zfpBare = atPsnr(rows, "zfp tolerance no apron", db);
      if (zfpBare && f.rfind("wavelet", 0) == 0 && f.ends_with("no apron"))
        versus +=
            fmt::format("; {:.2f}x fewer than zfp tolerance no apron", zfpBare->first / at->first);
      fmt::print("at {:.0f} dB: {:<22} {:6.3f} bpv, decode {:6.1f} Mvox/s{}\n", db, f, at->first,
                 at->second, versus);
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  std::vector<std::uint32_t> bricks = {32, 64};
  std::uint32_t apron = 2;
  std::string pngDir = ".";
  std::vector<std::string> volumes;
  std::vector<std::string> families;
  try {
    for (int i = 1; i < argc; ++i) {
      const std::string arg = argv[i];
      auto next = [&]() -> std::string {
        if (i + 1 >= argc) throw std::invalid_argument(arg + " needs a value");
        return argv[++i];
      };
      if (arg == "--quick") {
        quick = true;
      } else if (arg == "--brick") {
        bricks.clear();
        std::string list = next();
        for (std::size_t p = 0; p < list.size();) {
          const std::size_t comma = std::min(list.find(',', p), list.size());
          bricks.push_back(std::uint32_t(std::stoul(list.substr(p, comma - p))));
          p = comma + 1;
        }
      } else if (arg == "--apron") {
        apron = std::uint32_t(std::stoul(next()));
      } else if (arg == "--family") {
        families.push_back(next());
      } else if (arg == "--png-dir") {
        pngDir = next();
      } else if (arg == "--help" || arg == "-h") {
        fmt::print(
            "usage: codec_rd [--quick] [--brick 32,64] [--apron 2] [--family NAME]... "
            "[--png-dir DIR] [VOLUME ...]\n");
        return 0;
      } else if (arg.rfind("--", 0) == 0) {
        throw std::invalid_argument("unknown option " + arg);
      } else {
        volumes.push_back(arg);
      }
    }
    if (volumes.empty()) {
      volumes.push_back("/usr/share/mricron/templates/ch2better.nii.gz");
      if (!quick) {
        volumes.push_back("/usr/share/mricron/templates/inia19-t1-brain.nii.gz");
        volumes.push_back("phantom:marschner-lobb:160x160x160:u16");
      }
    }
    if (quick && std::find(bricks.begin(), bricks.end(), 32u) != bricks.end()) bricks = {32};

    const vc::CodecRegistry registry = vc::CodecRegistry::withBuiltins();
    const auto start = Clock::now();
    std::size_t runs = 0;
    for (const std::string& spec : volumes) {
      const Volume v = loadVolume(spec);
      for (std::uint32_t b : bricks) {
        fmt::print("\n== {} ({}x{}x{} {}, range {} .. {}), bricks {}^3 + apron {}\n", v.name,
                   v.dims.x, v.dims.y, v.dims.z, vc::toString(v.type), v.min, v.max, b, apron);
        std::vector<Row> rows;
        for (const Setting& s : settingsFor(v, quick)) {
          if (!families.empty() &&
              std::find(families.begin(), families.end(), s.family) == families.end())
            continue;
          rows.push_back(runSetting(registry, v, b, apron, s));
          ++runs;
          std::fflush(stdout);
        }
        printRows(rows);
        printSummary(rows);
        const std::string png =
            (std::filesystem::path(pngDir) / fmt::format("codec_rd_{}_B{}.png", v.name, b))
                .string();
        writePlot(png, fmt::format("{}, bricks {}^3 + apron {}", v.name, b, apron), rows);
        fmt::print("plot: {}\n", png);
      }
    }
    fmt::print("\ncodec_rd: {} settings on {} volume(s) in {:.1f} s\n", runs, volumes.size(),
               secondsSince(start));
  } catch (const std::exception& e) {
    fmt::print(stderr, "codec_rd: {}\n", e.what());
    return 1;
  }
  return 0;
}
