// Built-in phantoms. Each is an analytic function on [-1,1]^3 (phantomValue);
// the source samples it at voxel centres (Shepp-Logan: blurred by a scanner's
// point-spread function, see kSheppPsfSigma), culling per row so that empty
// space costs a memset and a 4096^3 phantom streams without ever being held.
#include <volstream/brickstore/phantom.h>

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstring>
#include <limits>
#include <numbers>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>
#include <volstream/codec/check.h>

namespace volstream::brickstore {
namespace {

using std::numbers::pi;
constexpr std::array<double, 3> kUnitSpacing{1.0, 1.0, 1.0};

// ---------------------------------------------------------------------------
// Shepp-Logan 3D: Kak & Slaney, "Principles of Computerized Tomographic
// Imaging", table 3.1, with Toft's "modified" intensities so that values span
// [0,1] with visible soft-tissue contrast. Each ellipsoid is rotated by phi
// about the z axis.
struct Ellipsoid {
  double a, b, c, x0, y0, z0, phiDeg, rho;
};
constexpr Ellipsoid kShepp[] = {
    {0.69, 0.92, 0.90, 0.0, 0.0, 0.0, 0.0, 1.0},
    {0.6624, 0.874, 0.88, 0.0, -0.0184, 0.0, 0.0, -0.8},
    {0.41, 0.16, 0.21, -0.22, 0.0, -0.25, 108.0, -0.2},
    {0.31, 0.11, 0.22, 0.22, 0.0, -0.25, 72.0, -0.2},
    {0.21, 0.25, 0.5, 0.0, 0.35, -0.25, 0.0, 0.1},
    {0.046, 0.046, 0.046, 0.0, 0.1, -0.25, 0.0, 0.1},
    {0.046, 0.023, 0.02, -0.08, -0.605, -0.25, 0.0, 0.1},
    {0.046, 0.023, 0.02, 0.06, -0.605, -0.25, 90.0, 0.1},
    {0.056, 0.04, 0.1, 0.06, -0.105, 0.625, 90.0, 0.1},
    {0.056, 0.056, 0.1, 0.0, 0.1, 0.625, 0.0, 0.2},
};

// An ellipsoid with its rotation and inverse squared semi-axes precomputed.
struct PreparedEllipsoid {
  Ellipsoid e;
  double cosPhi, sinPhi, invA2, invB2, invC2;
  double minAxis;  // the smallest semi-axis
};

const std::vector<PreparedEllipsoid>& sheppEllipsoids() {
  static const std::vector<PreparedEllipsoid> prepared = [] {
    std::vector<PreparedEllipsoid> out;
    for (const Ellipsoid& e : kShepp) {
      const double phi = e.phiDeg * pi / 180.0;
      out.push_back({e, std::cos(phi), std::sin(phi), 1.0 / (e.a * e.a), 1.0 / (e.b * e.b),
                     1.0 / (e.c * e.c), std::min({e.a, e.b, e.c})});
    }
    return out;
  }();
  return prepared;
}

bool insideEllipsoid(const PreparedEllipsoid& p, double x, double y, double z) {
  const double dx = x - p.e.x0, dy = y - p.e.y0, dz = z - p.e.z0;
  const double u = dx * p.cosPhi + dy * p.sinPhi;
  const double v = -dx * p.sinPhi + dy * p.cosPhi;
  return u * u * p.invA2 + v * v * p.invB2 + dz * dz * p.invC2 <= 1.0;
}

double sheppLogan(double x, double y, double z) {
  double v = 0;
  for (const PreparedEllipsoid& p : sheppEllipsoids())
    if (insideEllipsoid(p, x, y, z)) v += p.e.rho;
  return std::clamp(v, 0.0, 1.0);
}

// A Shepp-Logan voxel is the phantom seen through a scanner's point-spread
// function: a Gaussian of kSheppPsfSigma voxels on every axis. Each ellipsoid
// contributes rho * Phi(-d / sigma), Phi the standard normal CDF and d its
// first-order signed distance (r - 1) / |grad r| in voxel units, r the
// ellipsoid's scaled radius: the exact blur of a locally flat surface.
// Sampled at the centre alone, each surface is a staircase of voxel terraces;
// averaged over points in the voxel (a box filter, not band-limited), it still
// aliases; either way every renderer shows concentric rings around the
// ellipsoid's axis. At sigma 0.7 the blur leaves 9% of the amplitude at the
// grid's Nyquist frequency, and the rings are gone to the eye.
constexpr double kSheppPsfSigma = 0.7;
// Phi(-4.5) < 4e-6: beyond 4.5 sigma from a surface a voxel is 0 or 1 exactly
// (below half an 8- or 16-bit step).
constexpr double kSheppPsfReach = 4.5 * kSheppPsfSigma;

// A volume's voxel size in normalised coordinates, 2 / n per axis, and how
// far the blur reaches beyond a surface on each axis (kSheppPsfReach voxels).
struct SheppVoxel {
  std::array<double, 3> size{};
  std::array<double, 3> blurReach{};
  double largest = 0;

  explicit SheppVoxel(const Dims& d) {
    const std::array<std::uint64_t, 3> n{d.x, d.y, d.z};
    for (std::size_t a = 0; a < 3; ++a) {
      size[a] = 2.0 / double(n[a]);
      blurReach[a] = kSheppPsfReach * size[a];
      largest = std::max(largest, size[a]);
    }
  }
};

// Ellipsoid `p`'s blurred indicator at (x, y, z), in [0, 1]. Within the band
// of kSheppPsfReach voxels around the surface the scaled radius r moves by at
// most reach * voxel / minAxis, so outside that band of r the value is 0 or 1.
double blurredInside(const PreparedEllipsoid& p, double x, double y, double z,
                     const SheppVoxel& voxel) {
  const double dx = x - p.e.x0, dy = y - p.e.y0, dz = z - p.e.z0;
  const double u = dx * p.cosPhi + dy * p.sinPhi;
  const double v = -dx * p.sinPhi + dy * p.cosPhi;
  const double r = std::sqrt(u * u * p.invA2 + v * v * p.invB2 + dz * dz * p.invC2);
  const double band = kSheppPsfReach * voxel.largest / p.minAxis;
  if (r + band < 1.0) return 1.0;
  if (r - band > 1.0) return 0.0;
  // At the very centre (a band this wide: an ellipsoid a few voxels across)
  // grad r has no direction; the nearest surface is the smallest semi-axis away.
  if (r < 1e-9)
    return 0.5 * std::erfc(-p.minAxis / voxel.largest / (kSheppPsfSigma * std::numbers::sqrt2));
  // grad r in voxel units: d r / d(voxel index) = d r / d x * voxel size.
  const double gu = u * p.invA2 / r, gv = v * p.invB2 / r, gw = dz * p.invC2 / r;
  const double gx = (gu * p.cosPhi - gv * p.sinPhi) * voxel.size[0];
  const double gy = (gu * p.sinPhi + gv * p.cosPhi) * voxel.size[1];
  const double gz = gw * voxel.size[2];
  const double d = (r - 1.0) / std::sqrt(gx * gx + gy * gy + gz * gz);
  return 0.5 * std::erfc(d / (kSheppPsfSigma * std::numbers::sqrt2));
}

// ---------------------------------------------------------------------------
// Marschner & Lobb, "An evaluation of reconstruction filters for volume
// rendering" (1994), eq. 1-2, f_M = 6, alpha = 0.25.
constexpr double kMlFm = 6.0, kMlAlpha = 0.25;

double marschnerLobbRadial(double x, double y) {
  const double r = std::sqrt(x * x + y * y);
  return std::cos(2.0 * pi * kMlFm * std::cos(pi * r / 2.0));
}

double marschnerLobbFromRadial(double radial, double z) {
  return (1.0 - std::sin(pi * z / 2.0) + kMlAlpha * (1.0 + radial)) / (2.0 * (1.0 + kMlAlpha));
}

// ---------------------------------------------------------------------------
// Cloud: kCloudBlobs blobs at hashed positions; inside a blob the density is a
// smooth radial falloff times three octaves of value noise, minus a threshold,
// so blobs are ragged and the space between them is exactly zero.
constexpr int kCloudBlobs = 24;
constexpr double kCloudThreshold = 0.2;

std::uint64_t mix64(std::uint64_t v) {  // splitmix64 finaliser
  v += 0x9E3779B97F4A7C15ull;
  v = (v ^ (v >> 30)) * 0xBF58476D1CE4E5B9ull;
  v = (v ^ (v >> 27)) * 0x94D049BB133111EBull;
  return v ^ (v >> 31);
}

double unitHash(std::uint64_t v) {
  return double(mix64(v) >> 11) * (1.0 / 9007199254740992.0);
}

struct Blob {
  double x, y, z, r;
};

const std::vector<Blob>& cloudBlobs() {
  static const std::vector<Blob> blobs = [] {
    std::vector<Blob> b;
    for (int i = 0; i < kCloudBlobs; ++i) {
      const double r = 0.06 + 0.16 * unitHash(4 * i + 3);
      auto coord = [&](int k) { return (2.0 * unitHash(4 * i + k) - 1.0) * (1.0 - r); };
      b.push_back({coord(0), coord(1), coord(2), r});
    }
    return b;
  }();
  return blobs;
}

double latticeValue(std::int64_t i, std::int64_t j, std::int64_t k) {
  return unitHash(std::uint64_t(i) * 0x8CB92BA72F3D8DD7ull ^
                  std::uint64_t(j) * 0xD6E8FEB86659FD93ull ^
                  std::uint64_t(k) * 0xA0761D6478BD642Full);
}

// The 8 lattice values around a cell, remembered so that consecutive voxels of
// a row in the same cell (most of them, at high resolution) skip the hashing.
struct NoiseCell {
  std::int64_t i = std::numeric_limits<std::int64_t>::min(), j = 0, k = 0;
  double v[2][2][2] = {};
};

double valueNoise(double x, double y, double z, NoiseCell& cell) {
  const double fx = std::floor(x), fy = std::floor(y), fz = std::floor(z);
  const auto i = std::int64_t(fx), j = std::int64_t(fy), k = std::int64_t(fz);
  if (i != cell.i || j != cell.j || k != cell.k) {
    cell.i = i, cell.j = j, cell.k = k;
    for (int dz = 0; dz < 2; ++dz)
      for (int dy = 0; dy < 2; ++dy)
        for (int dx = 0; dx < 2; ++dx) cell.v[dz][dy][dx] = latticeValue(i + dx, j + dy, k + dz);
  }
  auto smooth = [](double t) { return t * t * (3.0 - 2.0 * t); };
  const double tx = smooth(x - fx), ty = smooth(y - fy), tz = smooth(z - fz);
  auto lerp = [](double a, double b, double t) { return a + (b - a) * t; };
  double c[2][2];
  for (int dz = 0; dz < 2; ++dz)
    for (int dy = 0; dy < 2; ++dy) c[dz][dy] = lerp(cell.v[dz][dy][0], cell.v[dz][dy][1], tx);
  return lerp(lerp(c[0][0], c[0][1], ty), lerp(c[1][0], c[1][1], ty), tz);
}

/// Per-octave caches for one row of cloud samples.
struct CloudNoiseCache {
  NoiseCell octave[3];
};

double cloudBlobDensity(const Blob& b, double x, double y, double z, CloudNoiseCache& cache) {
  const double d2 =
      ((x - b.x) * (x - b.x) + (y - b.y) * (y - b.y) + (z - b.z) * (z - b.z)) / (b.r * b.r);
  if (d2 >= 1.0) return 0.0;
  const double falloff = (1.0 - d2) * (1.0 - d2);
  const double n = 0.5 * valueNoise(8 * x, 8 * y, 8 * z, cache.octave[0]) +
                   0.3 * valueNoise(16 * x, 16 * y, 16 * z, cache.octave[1]) +
                   0.2 * valueNoise(32 * x, 32 * y, 32 * z, cache.octave[2]);
  return std::max(0.0, falloff * (0.4 + 0.6 * n) - kCloudThreshold) / (1.0 - kCloudThreshold);
}

double cloud(double x, double y, double z) {
  double v = 0;
  CloudNoiseCache cache;
  for (const Blob& b : cloudBlobs()) v = std::max(v, cloudBlobDensity(b, x, y, z, cache));
  return std::min(v, 1.0);
}

// ---------------------------------------------------------------------------

double voxelCentre(std::uint64_t i, std::uint64_t n) {
  return (2.0 * double(i) + 1.0) / double(n) - 1.0;
}

// Index range [lo, hi) of voxel centres that may lie within [c - r, c + r]; one
// voxel of slack on each side, so the pointwise test inside stays authoritative.
std::pair<std::uint64_t, std::uint64_t> candidateRange(double c, double r, std::uint64_t n) {
  const double lo = ((c - r + 1.0) * double(n) - 1.0) / 2.0 - 1.0;
  const double hi = ((c + r + 1.0) * double(n) - 1.0) / 2.0 + 2.0;
  const auto clampIndex = [n](double v) { return std::uint64_t(std::clamp(v, 0.0, double(n))); };
  return {clampIndex(std::floor(lo)), clampIndex(std::ceil(hi))};
}

template <typename T>
T quantise(double v) {
  if constexpr (std::is_same_v<T, float>) {
    return float(v);
  } else {
    // v is in [0,1], so floor(v * top + 0.5) is round-half-away-from-zero
    // (std::lround) without its libm call, which showed up in profiles.
    const double top = double(std::numeric_limits<T>::max());
    return T(std::clamp(v, 0.0, 1.0) * top + 0.5);
  }
}

class PhantomSource final : public VolumeSource {
 public:
  PhantomSource(const PhantomSpec& spec, std::array<double, 3> spacing)
      : spec_(spec), sheppVoxel_(spec.dims) {
    desc_.dims = spec.dims;
    desc_.spacing = spacing;
    desc_.type = spec.type;
    desc_.source = spec.toString();
    desc_.format = "phantom";
    // Outside the head and between the blobs the phantoms are exactly 0: that
    // is their empty space, so a build needs no scan pass to find it.
    if (spec.kind != PhantomKind::kMarschnerLobb) desc_.background = 0.0;
    if (spec.kind == PhantomKind::kMarschnerLobb &&
        spec.dims.x * spec.dims.y <= kRadialTableLimit) {
      radial_.resize(spec.dims.x * spec.dims.y);
      for (std::uint64_t y = 0; y < spec.dims.y; ++y)
        for (std::uint64_t x = 0; x < spec.dims.x; ++x)
          radial_[y * spec.dims.x + x] =
              marschnerLobbRadial(voxelCentre(x, spec.dims.x), voxelCentre(y, spec.dims.y));
    }
  }

  const VolumeDesc& desc() const override { return desc_; }

  void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) override {
    VS_CHECK_LE(z0 + count, desc_.dims.z);
    VS_CHECK_EQ(out.size(), count * desc_.sliceBytes());
    row_.resize(desc_.dims.x);
    const std::size_t rowBytes = desc_.dims.x * codec::bytesPerVoxel(desc_.type);
    for (std::uint64_t z = z0; z < z0 + count; ++z) {
      for (std::uint64_t y = 0; y < desc_.dims.y; ++y) {
        fillRow(y, z);
        std::byte* dst = out.data() + ((z - z0) * desc_.dims.y + y) * rowBytes;
        codec::visitVoxelType(desc_.type, [&]<typename T>() {
          T* typed = reinterpret_cast<T*>(dst);
          for (std::uint64_t x = 0; x < desc_.dims.x; ++x) typed[x] = quantise<T>(row_[x]);
        });
      }
    }
  }

 private:
  static constexpr std::uint64_t kRadialTableLimit = 4u << 20;

  void fillRow(std::uint64_t yi, std::uint64_t zi) {
    const Dims& d = desc_.dims;
    const double y = voxelCentre(yi, d.y), z = voxelCentre(zi, d.z);
    std::fill(row_.begin(), row_.end(), 0.0);
    switch (spec_.kind) {
      case PhantomKind::kSheppLogan: {
        const std::array<double, 3>& blur = sheppVoxel_.blurReach;
        for (const PreparedEllipsoid& p : sheppEllipsoids()) {
          const Ellipsoid& e = p.e;
          const double reach = std::max(e.a, e.b);
          if (std::abs(z - e.z0) > e.c + blur[2] || std::abs(y - e.y0) > reach + blur[1]) continue;
          auto [lo, hi] = candidateRange(e.x0, reach + blur[0], d.x);
          for (std::uint64_t x = lo; x < hi; ++x)
            row_[x] += e.rho * blurredInside(p, voxelCentre(x, d.x), y, z, sheppVoxel_);
        }
        for (double& v : row_) v = std::clamp(v, 0.0, 1.0);
        break;
      }
      case PhantomKind::kMarschnerLobb:
        for (std::uint64_t x = 0; x < d.x; ++x) {
          const double radial =
              radial_.empty() ? marschnerLobbRadial(voxelCentre(x, d.x), y) : radial_[yi * d.x + x];
          row_[x] = marschnerLobbFromRadial(radial, z);
        }
        break;
      case PhantomKind::kCloud:
        for (const Blob& b : cloudBlobs()) {
          if (std::abs(z - b.z) >= b.r || std::abs(y - b.y) >= b.r) continue;
          auto [lo, hi] = candidateRange(b.x, b.r, d.x);
          CloudNoiseCache cache;
          for (std::uint64_t x = lo; x < hi; ++x)
            row_[x] = std::max(row_[x], cloudBlobDensity(b, voxelCentre(x, d.x), y, z, cache));
        }
        for (double& v : row_) v = std::min(v, 1.0);
        break;
    }
  }

  PhantomSpec spec_;
  VolumeDesc desc_;
  std::vector<double> row_;
  SheppVoxel sheppVoxel_;
  std::vector<double> radial_;
};

}  // namespace

std::string_view toString(PhantomKind kind) {
  switch (kind) {
    case PhantomKind::kSheppLogan:
      return "shepp-logan";
    case PhantomKind::kMarschnerLobb:
      return "marschner-lobb";
    case PhantomKind::kCloud:
      return "cloud";
  }
  return "?";
}

std::optional<PhantomKind> parsePhantomKind(std::string_view s) {
  for (PhantomKind k : {PhantomKind::kSheppLogan, PhantomKind::kMarschnerLobb, PhantomKind::kCloud})
    if (s == toString(k)) return k;
  return std::nullopt;
}

std::string PhantomSpec::toString() const {
  return fmt::format("phantom:{}:{}:{}", brickstore::toString(kind), dims.toString(),
                     codec::toString(type));
}

std::optional<PhantomSpec> parsePhantomSpec(std::string_view spec) {
  constexpr std::string_view kPrefix = "phantom:";
  if (!spec.starts_with(kPrefix)) return std::nullopt;
  const std::string whole(spec);
  auto fail = [&](const std::string& why) -> Error {
    return Error(Errc::kInvalidArgument,
                 fmt::format("{}: {} (expected phantom:KIND:XxYxZ[:TYPE], KIND one of "
                             "shepp-logan, marschner-lobb, cloud; TYPE one of u8, u16, i16, f32)",
                             whole, why));
  };
  std::vector<std::string_view> parts;
  std::string_view rest = spec.substr(kPrefix.size());
  for (std::size_t pos; (pos = rest.find(':')) != std::string_view::npos;
       rest.remove_prefix(pos + 1))
    parts.push_back(rest.substr(0, pos));
  parts.push_back(rest);
  if (parts.size() < 2 || parts.size() > 3) throw fail("wrong number of fields");
  PhantomSpec out;
  auto kind = parsePhantomKind(parts[0]);
  if (!kind) throw fail(fmt::format("unknown phantom kind '{}'", parts[0]));
  out.kind = *kind;
  std::uint64_t dims[3];
  std::string_view d = parts[1];
  for (int axis = 0; axis < 3; ++axis) {
    const std::size_t end = axis < 2 ? d.find('x') : d.size();
    if (end == std::string_view::npos) throw fail(fmt::format("bad dimensions '{}'", parts[1]));
    auto [p, ec] = std::from_chars(d.data(), d.data() + end, dims[axis]);
    if (ec != std::errc() || p != d.data() + end)
      throw fail(fmt::format("bad dimensions '{}'", parts[1]));
    d.remove_prefix(std::min(end + 1, d.size()));
  }
  out.dims = {dims[0], dims[1], dims[2]};
  validateDims(out.dims, whole);
  if (parts.size() == 3) {
    auto type = codec::parseVoxelType(parts[2]);
    if (!type) throw fail(fmt::format("unknown voxel type '{}'", parts[2]));
    out.type = *type;
  }
  return out;
}

double phantomValue(PhantomKind kind, double x, double y, double z) {
  switch (kind) {
    case PhantomKind::kSheppLogan:
      return sheppLogan(x, y, z);
    case PhantomKind::kMarschnerLobb:
      return marschnerLobbFromRadial(marschnerLobbRadial(x, y), z);
    case PhantomKind::kCloud:
      return cloud(x, y, z);
  }
  return 0;
}

std::unique_ptr<VolumeSource> makePhantomSource(const PhantomSpec& spec) {
  validateDims(spec.dims, spec.toString());
  return std::make_unique<PhantomSource>(spec, kUnitSpacing);
}

namespace {
class PhantomImporter final : public Importer {
 public:
  std::string_view id() const override { return "phantom"; }
  bool accepts(const std::string& input, const ImportOptions&) const override {
    return input.starts_with("phantom:");
  }
  std::unique_ptr<VolumeSource> open(const std::string& input,
                                     const ImportOptions& options) const override {
    const PhantomSpec spec = *parsePhantomSpec(input);
    return std::make_unique<PhantomSource>(spec, options.spacing.value_or(kUnitSpacing));
  }
};
}  // namespace

std::unique_ptr<Importer> makePhantomImporter() {
  return std::make_unique<PhantomImporter>();
}

}  // namespace volstream::brickstore
