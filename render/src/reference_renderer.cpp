#include <volstream/render/reference_renderer.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <thread>

#include <fmt/format.h>

#include <volstream/brickstore/store_access.h>
#include <volstream/render/errc.h>
#include <volstream/render/preintegration.h>

namespace volstream::render {

ReferenceRenderer::ReferenceRenderer(const brickstore::Store& store,
                                     const codec::CodecRegistry& codecs, std::uint64_t maxBytes)
    : header_(store.header()) {
  const auto& d = header_.dims;
  const std::uint64_t bytes = d.voxelCount() * sizeof(float);
  if (bytes > maxBytes)
    throw Error(Errc::kInvalidArgument,
                fmt::format("{}: the reference renderer needs {} bytes for {} voxels (limit {})",
                            store.path(), bytes, d.toString(), maxBytes));
  voxels_.resize(d.voxelCount());
  const std::uint64_t slice = d.x * d.y;
  brickstore::readRegion(
      store, codecs, 0, brickstore::VoxelBox{{0, 0, 0}, {d.x, d.y, d.z}},
      [&](std::uint64_t z0, std::uint64_t count, std::span<const std::byte> bytesIn) {
        float* out = voxels_.data() + z0 * slice;
        const std::uint64_t n = count * slice;
        codec::visitVoxelType(header_.type, [&]<typename T>() {
          for (std::uint64_t i = 0; i < n; ++i) {
            T v;
            std::memcpy(&v, bytesIn.data() + i * sizeof(T), sizeof(T));
            out[i] = float(v);
          }
        });
      });
}

double ReferenceRenderer::sample(double cx, double cy, double cz) const {
  const auto& d = header_.dims;
  const double c[3] = {cx, cy, cz};
  const std::int64_t n[3] = {std::int64_t(d.x), std::int64_t(d.y), std::int64_t(d.z)};
  std::int64_t i0[3], i1[3];
  double f[3];
  for (int a = 0; a < 3; ++a) {
    const double fl = std::floor(c[a]);
    f[a] = c[a] - fl;
    const std::int64_t i = std::int64_t(fl);
    i0[a] = std::clamp<std::int64_t>(i, 0, n[a] - 1);
    i1[a] = std::clamp<std::int64_t>(i + 1, 0, n[a] - 1);
  }
  auto at = [&](std::int64_t x, std::int64_t y, std::int64_t z) {
    return double(voxels_[std::size_t((z * n[1] + y) * n[0] + x)]);
  };
  const double c00 = at(i0[0], i0[1], i0[2]) * (1 - f[0]) + at(i1[0], i0[1], i0[2]) * f[0];
  const double c10 = at(i0[0], i1[1], i0[2]) * (1 - f[0]) + at(i1[0], i1[1], i0[2]) * f[0];
  const double c01 = at(i0[0], i0[1], i1[2]) * (1 - f[0]) + at(i1[0], i0[1], i1[2]) * f[0];
  const double c11 = at(i0[0], i1[1], i1[2]) * (1 - f[0]) + at(i1[0], i1[1], i1[2]) * f[0];
  const double c0 = c00 * (1 - f[1]) + c10 * f[1];
  const double c1 = c01 * (1 - f[1]) + c11 * f[1];
  const double v = c0 * (1 - f[2]) + c1 * f[2];
  return std::isfinite(v) ? v : std::numeric_limits<double>::quiet_NaN();
}

Vec3 ReferenceRenderer::gradient(const Vec3& c) const {
  const double h = 0.5;
  return Vec3{
      (sample(c.x + h, c.y, c.z) - sample(c.x - h, c.y, c.z)) / (2 * h * header_.spacing[0]),
      (sample(c.x, c.y + h, c.z) - sample(c.x, c.y - h, c.z)) / (2 * h * header_.spacing[1]),
      (sample(c.x, c.y, c.z + h) - sample(c.x, c.y, c.z - h)) / (2 * h * header_.spacing[2])};
}

namespace {

// The Blinn-Phong factors of Lighting for gradient g seen along ray direction
// d with a headlight: {factor on the colour, specular term}.
std::array<double, 2> blinnPhong(const Vec3& g, const Vec3& d, const Lighting& l) {
  const double len = length(g);
  if (!(len > 0) || !std::isfinite(len)) return {l.ambient, 0.0};
  const double ndl = std::abs(dot(g, d)) / len;
  return {l.ambient + l.diffuse * ndl, l.specular * std::pow(ndl, l.power)};
}

}  // namespace

Image ReferenceRenderer::render(const Camera& camera, const TransferFunction& tfIn,
                                const ReferenceSettings& settings) const {
  const CameraFrame frame(camera, settings.width, settings.height);
  if (!(settings.stepVoxels > 0) || !std::isfinite(settings.stepVoxels))
    throw Error(Errc::kInvalidArgument,
                fmt::format("reference step {} voxels must be positive", settings.stepVoxels));
  const TransferFunction tf = bindToStore(tfIn, header_);
  const bool iso = settings.mode == RenderMode::kIso;
  const double isoValue = iso ? resolveIsoValue(settings.isoValue, tf) : 0.0;
  const auto isoColour = iso ? tf.sample(tf.normalise(isoValue)) : std::array<double, 4>{};
  const Box3 box = worldBox(header_);
  const bool preintegrated = settings.preintegration && settings.mode == RenderMode::kDvr;
  std::optional<SegmentIntegrator> integrator;
  if (preintegrated) integrator.emplace(tf);
  const double dx0 = referenceStep(header_);
  const double step = settings.stepVoxels * dx0;
  const Vec3 invSpacing{1.0 / header_.spacing[0], 1.0 / header_.spacing[1],
                        1.0 / header_.spacing[2]};
  Image image(settings.width, settings.height);

  // Slice mode: the plane through the target, normal along the view direction.
  const SlicePlane plane{camera.target, frame.forward()};
  auto slicePixel = [&](const Ray& ray, float* out) {
    const double dn = dot(ray.dir, plane.normal);
    if (!(std::abs(dn) > 0)) return;
    const double t = dot(plane.point - ray.origin, plane.normal) / dn;
    if (t < 0) return;
    const Vec3 p = ray.origin + ray.dir * t;
    if (!box.contains(p)) return;
    const Vec3 c = p * invSpacing;
    const double v = sample(c.x - 0.5, c.y - 0.5, c.z - 0.5);
    out[3] = 1;
    if (std::isnan(v)) return;  // black, as a NaN sample is skipped elsewhere
    const auto s = tf.sample(tf.normalise(v));
    out[0] = float(s[0]);
    out[1] = float(s[1]);
    out[2] = float(s[2]);
  };

  auto renderPixel = [&](int px, int py) {
    const Ray ray = frame.ray(px + 0.5, py + 0.5);
    if (settings.mode == RenderMode::kSlice) {
      slicePixel(ray, image.pixel(px, py));
      return;
    }
    double t0, t1;
    intersectBox(box, ray.origin, ray.dir, t0, t1);
    t0 = std::max(t0, 0.0);
    float* out = image.pixel(px, py);
    if (!(t1 > t0)) return;
    // Midpoint rule over [t0, t1] with the step shrunk so that a whole number of
    // steps fits; each sample stands for dt of ray length (ch. 5, eq. 5.1).
    const double len = t1 - t0;
    const double n = std::ceil(len / step);
    const double dt = len / n;
    const double exponent = dt / dx0;  // opacity correction, ch. 20
    double r = 0, g = 0, b = 0, a = 0, maxT = -INFINITY;
    // Voxel-space position at ray parameter t (voxel centre i at i).
    auto voxelAt = [&](double t) {
      const Vec3 c = (ray.origin + ray.dir * t) * invSpacing;
      return Vec3{c.x - 0.5, c.y - 0.5, c.z - 0.5};
    };
    double prevV = -INFINITY, prevT = t0;  // iso: rays start outside the surface
    if (preintegrated) {
      // Exact segments (ch. 22) between the GPU ray caster's samples: the
      // entry, t0 + (k + 1/2) step, the exit.
      const Vec3 c0 = voxelAt(t0);
      double sFront = tf.normalise(sample(c0.x, c0.y, c0.z)), tFront = t0;
      for (std::int64_t k = 0; tFront < t1 && a < 1 - 1e-12; ++k) {
        const double tBack = std::min(t0 + (double(k) + 0.5) * step, t1);
        const Vec3 c = voxelAt(tBack);
        const double sBack = tf.normalise(sample(c.x, c.y, c.z));
        const double segment = (tBack - tFront) / dx0;
        tFront = tBack;
        if (!std::isnan(sFront) && !std::isnan(sBack) && segment > 0) {
          const auto seg = integrator->integrate(sFront, sBack, segment);
          if (seg[3] > 0) {
            std::array<double, 2> l{1.0, 0.0};
            if (settings.shading) l = blinnPhong(gradient(c), ray.dir, settings.lighting);
            r += (1 - a) * (seg[0] * l[0] + seg[3] * l[1]);
            g += (1 - a) * (seg[1] * l[0] + seg[3] * l[1]);
            b += (1 - a) * (seg[2] * l[0] + seg[3] * l[1]);
            a += (1 - a) * seg[3];
          }
        }
        sFront = sBack;
      }
      out[0] = float(r);
      out[1] = float(g);
      out[2] = float(b);
      out[3] = float(a);
      return;
    }
    for (std::int64_t k = 0; k < std::int64_t(n); ++k) {
      const double tk = t0 + (double(k) + 0.5) * dt;
      const Vec3 c = voxelAt(tk);
      const double v = sample(c.x, c.y, c.z);
      if (std::isnan(v)) continue;
      if (iso) {
        if (v >= isoValue && prevV < isoValue) {
          // Bisection between the bracketing samples (or the entry).
          double lo = prevV == -INFINITY ? t0 : prevT, hi = tk;
          if (prevV != -INFINITY)
            for (int i = 0; i < 40; ++i) {
              const double mid = 0.5 * (lo + hi);
              const Vec3 m = voxelAt(mid);
              (sample(m.x, m.y, m.z) >= isoValue ? hi : lo) = mid;
            }
          const auto l = blinnPhong(gradient(voxelAt(hi)), ray.dir, settings.lighting);
          r = isoColour[0] * l[0] + l[1];
          g = isoColour[1] * l[0] + l[1];
          b = isoColour[2] * l[0] + l[1];
          a = 1;
          break;
        }
        prevV = v;
        prevT = tk;
        continue;
      }
      const double t = tf.normalise(v);
      if (settings.mode == RenderMode::kMip) {
        maxT = std::max(maxT, t);
        continue;
      }
      const auto s = tf.sample(t);
      if (s[3] <= 0) continue;
      const double alpha = 1.0 - std::pow(1.0 - s[3], exponent);
      const double w = (1.0 - a) * alpha;
      std::array<double, 2> l{1.0, 0.0};
      if (settings.shading) l = blinnPhong(gradient(c), ray.dir, settings.lighting);
      r += w * (s[0] * l[0] + l[1]);
      g += w * (s[1] * l[0] + l[1]);
      b += w * (s[2] * l[0] + l[1]);
      a += w;
    }
    if (settings.mode == RenderMode::kMip) {
      if (maxT == -INFINITY) return;
      const auto s = tf.sample(maxT);
      r = s[0] * s[3];
      g = s[1] * s[3];
      b = s[2] * s[3];
      a = s[3];
    }
    out[0] = float(r);
    out[1] = float(g);
    out[2] = float(b);
    out[3] = float(a);
  };

  const int threads = settings.threads > 0 ? settings.threads
                                           : int(std::max(1u, std::thread::hardware_concurrency()));
  std::atomic<int> nextRow{0};
  auto worker = [&] {
    for (int y; (y = nextRow.fetch_add(1)) < settings.height;)
      for (int x = 0; x < settings.width; ++x) renderPixel(x, y);
  };
  std::vector<std::thread> pool;
  for (int i = 1; i < threads; ++i) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  return image;
}

}  // namespace volstream::render
