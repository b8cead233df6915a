#include <volstream/render/preintegration.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <thread>

#include <fmt/format.h>

#include <volstream/render/errc.h>

namespace volstream::render {
namespace {

// h(r) = (1 + r) log1p(r) / r - 1 for r >= 0: the mean of ln w over a linear
// w from w1 to w1 (1 + r) is ln w1 + h(r). Series below 1e-3 (relative error
// of the truncation < 1e-13), where the quotient would cancel.
double meanLnExcess(double r) {
  if (r < 1e-3) return r * (0.5 + r * (-1.0 / 6 + r * (1.0 / 12 - r / 20)));
  return (1 + r) * std::log1p(r) / r - 1;
}

// Mean of ln w over w linear between wa and wb (both >= 0): -inf when both
// are 0 (opaque throughout), else finite (ln w is integrable at 0).
double meanLn(double wa, double wb) {
  const double lo = std::min(wa, wb), hi = std::max(wa, wb);
  if (!(lo > 0)) return hi > 0 ? std::log(hi) - 1 : -INFINITY;
  return std::log(lo) + meanLnExcess((hi - lo) / lo);
}

// 4-point Gauss-Legendre on [0, 1].
constexpr double kGaussX[4] = {0.5 - 0.5 * 0.8611363115940526, 0.5 - 0.5 * 0.3399810435848563,
                               0.5 + 0.5 * 0.3399810435848563, 0.5 + 0.5 * 0.8611363115940526};
constexpr double kGaussW[4] = {0.5 * 0.3478548451374538, 0.5 * 0.6521451548625461,
                               0.5 * 0.6521451548625461, 0.5 * 0.3478548451374538};

// Optical depth where the mean transmittance stops mattering (e^-40 < 5e-18).
constexpr double kDepthCut = 40.0;

}  // namespace

SegmentIntegrator::SegmentIntegrator(const TransferFunction& tf) {
  const auto& t = tf.table();
  const std::size_t n = t.size();
  auto at = [&](std::size_t i) {
    return std::array<double, 4>{double(t[i][0]), double(t[i][1]), double(t[i][2]),
                                 double(t[i][3])};
  };
  // Entries where the slope changes (beyond float rounding of a linear ramp).
  for (std::size_t i = 0; i < n; ++i) {
    bool kink = i == 0 || i + 1 == n;
    for (int c = 0; c < 4 && !kink; ++c)
      kink = std::abs(double(t[i - 1][c]) - 2.0 * double(t[i][c]) + double(t[i + 1][c])) > 1e-6;
    if (!kink) continue;
    x_.push_back(double(i) / double(n - 1));
    v_.push_back(at(i));
  }
}

std::array<double, 4> SegmentIntegrator::integrate(double sFront, double sBack,
                                                   double length) const {
  const double sf = std::clamp(sFront, 0.0, 1.0), sb = std::clamp(sBack, 0.0, 1.0);
  std::array<double, 4> out{0, 0, 0, 0};
  double transmittance = 1;  // of what lies in front of the current piece

  // rgba at s inside segment k ([x_k, x_{k+1}]), linear there.
  auto value = [&](std::size_t k, double s) {
    const double w = (s - x_[k]) / (x_[k + 1] - x_[k]);
    std::array<double, 4> r;
    for (int c = 0; c < 4; ++c) r[c] = v_[k][c] + w * (v_[k + 1][c] - v_[k][c]);
    return r;
  };
  // One piece, s from s0 to s1 over `len` reference steps, inside one segment.
  auto piece = [&](double s0, double s1, double len) {
    if (!(len > 0)) return;
    const double mid = 0.5 * (s0 + s1);
    const std::size_t k =
        std::min<std::size_t>(std::size_t(std::upper_bound(x_.begin(), x_.end(), mid) - x_.begin()),
                              x_.size() - 1) -
        1;
    const auto a = value(k, s0), b = value(k, s1);
    const double wa = std::clamp(1.0 - a[3], 0.0, 1.0);
    const double wb = std::clamp(1.0 - b[3], 0.0, 1.0);
    const double depth = -len * meanLn(wa, wb);
    if (!(depth > 0)) return;  // transparent
    const double pieceT = std::exp(-depth);
    const double opacity = -std::expm1(-depth);
    std::array<double, 3> colour;
    if (a[0] == b[0] && a[1] == b[1] && a[2] == b[2]) {
      for (int c = 0; c < 3; ++c) colour[c] = a[c] * opacity;
    } else {
      // E = mean over the piece of exp(-T(u)), T(u) = u len mean(-ln w) over
      // [wa, w(u)], by Gauss-Legendre on sub-pieces up to where T = kDepthCut.
      auto depthAt = [&](double u) { return -u * len * meanLn(wa, wa + (wb - wa) * u); };
      double uEnd = 1;
      if (depth > kDepthCut) {
        double lo = 0, hi = 1;
        for (int i = 0; i < 60; ++i) {
          const double m = 0.5 * (lo + hi);
          (depthAt(m) < kDepthCut ? lo : hi) = m;
        }
        uEnd = hi;
      }
      auto gauss = [&](double u0, double u1) {
        double sum = 0;
        for (int g = 0; g < 4; ++g)
          sum += kGaussW[g] * std::exp(-depthAt(u0 + kGaussX[g] * (u1 - u0)));
        return sum * (u1 - u0);
      };
      // Where w reaches 0 (opacity 1) at an end, tau has a log singularity
      // there: sub-pieces halve towards that end (down to 2^-40 of the piece).
      const bool gradeStart = wa < 0.05, gradeEnd = wb < 0.05 && uEnd == 1;
      const int n = std::clamp(int(std::ceil(2.0 * std::min(depth, kDepthCut))), 1, 128);
      double e = 0;
      double u0 = 0, u1 = uEnd;
      if (gradeStart) {
        u0 = uEnd / n;
        for (double lo = u0 * 0x1p-40; lo < u0; lo *= 2) e += gauss(lo, std::min(2 * lo, u0));
      }
      if (gradeEnd) {
        u1 = 1 - 1.0 / n;
        for (double d = 1.0 / n; d > 0x1p-40 / n; d *= 0.5) e += gauss(1 - d, 1 - 0.5 * d);
      }
      const int inner = std::max(1, n - int(gradeStart) - int(gradeEnd));
      if (u1 > u0)
        for (int i = 0; i < inner; ++i)
          e += gauss(u0 + (u1 - u0) * i / inner, u0 + (u1 - u0) * (i + 1) / inner);
      for (int c = 0; c < 3; ++c) colour[c] = a[c] - b[c] * pieceT + (b[c] - a[c]) * e;
    }
    for (int c = 0; c < 3; ++c) out[c] += transmittance * colour[c];
    out[3] += transmittance * opacity;
    transmittance *= pieceT;
  };

  if (sf == sb) {
    piece(sf, sb, length);
  } else {
    // Kinks strictly between sf and sb, in the order the ray meets them. The
    // only quotient by sb - sf is a crossing's position, in (0, 1).
    const bool up = sb > sf;
    const double lo = std::min(sf, sb), hi = std::max(sf, sb);
    const auto first = std::upper_bound(x_.begin(), x_.end(), lo);
    const auto last = std::lower_bound(x_.begin(), x_.end(), hi);
    double s0 = sf, u0 = 0;
    const std::ptrdiff_t count = last - first;
    for (std::ptrdiff_t i = 0; i < count && transmittance > 1e-18; ++i) {
      const double x = up ? *(first + i) : *(last - 1 - i);
      const double u = std::clamp((x - sf) / (sb - sf), u0, 1.0);
      piece(s0, x, (u - u0) * length);
      s0 = x;
      u0 = u;
    }
    if (transmittance > 1e-18) piece(s0, sb, (1 - u0) * length);
  }
  out[3] = std::min(out[3], 1.0);
  return out;
}

PreintegrationTable PreintegrationTable::build(const SegmentIntegrator& integrator, double length,
                                               int size, int threads) {
  if (size < kMinSize || size > kMaxSize)
    throw Error(Errc::kInvalidArgument, fmt::format("pre-integration table size {} is outside "
                                                    "[{}, {}]",
                                                    size, kMinSize, kMaxSize));
  if (!(length > 0) || !std::isfinite(length))
    throw Error(Errc::kInvalidArgument,
                fmt::format("pre-integration step length {} must be positive", length));
  PreintegrationTable table;
  table.size_ = size;
  table.length_ = length;
  table.entries_.resize(std::size_t(size) * std::size_t(size));
  const int workers =
      threads > 0 ? threads : int(std::max(1u, std::thread::hardware_concurrency()));
  std::atomic<int> nextRow{0};
  auto worker = [&] {
    for (int b; (b = nextRow.fetch_add(1)) < size;) {
      const double sb = double(b) / double(size - 1);
      for (int f = 0; f < size; ++f) {
        const auto v = integrator.integrate(double(f) / double(size - 1), sb, length);
        table.entries_[std::size_t(b) * std::size_t(size) + std::size_t(f)] = {
            float(v[0]), float(v[1]), float(v[2]), float(v[3])};
      }
    }
  };
  std::vector<std::thread> pool;
  for (int i = 1; i < workers; ++i) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  return table;
}

std::array<double, 4> PreintegrationTable::lookup(double sFront, double sBack) const {
  const double n = double(size_ - 1);
  const double fx = std::clamp(sFront, 0.0, 1.0) * n, fy = std::clamp(sBack, 0.0, 1.0) * n;
  const int x0 = std::min(int(fx), size_ - 2), y0 = std::min(int(fy), size_ - 2);
  const double wx = fx - x0, wy = fy - y0;
  auto at = [&](int x, int y) { return entries_[std::size_t(y) * std::size_t(size_) + x]; };
  std::array<double, 4> out;
  for (int c = 0; c < 4; ++c) {
    const double top = at(x0, y0)[c] * (1 - wx) + at(x0 + 1, y0)[c] * wx;
    const double bottom = at(x0, y0 + 1)[c] * (1 - wx) + at(x0 + 1, y0 + 1)[c] * wx;
    out[c] = top * (1 - wy) + bottom * wy;
  }
  return out;
}

}  // namespace volstream::render
