// Pre-integrated classification (course notes ch. 22, eqs. 22.1-22.3): the
// colour and opacity of a ray segment along which the scalar varies linearly
// from s_front to s_back, integrated on the CPU once per transfer function and
// step length and looked up by (s_front, s_back) on the GPU.
//
// The model is the continuum limit of what post-classification with opacity
// correction (ch. 20) renders: the transfer function's colour c(s) and opacity
// a(s) per reference step Δx0 are piecewise linear in s (between its table
// entries), the extinction is τ(s) = -ln(1 - a(s)) / Δx0 and the emission is
// c(s) τ(s) (associated colour, ch. 22). The CPU reference renderer converges
// to the same integral as its step goes to zero.
//
// The method (SegmentIntegrator::integrate): the segment is cut where s
// crosses a kink of the transfer function; on each piece a(s) and c(s) are
// linear, so
//   * the optical depth D is exact in closed form: the mean of -ln w over a
//     linear w = 1 - a is ln w1 + h(r) with r = (w2 - w1) / w1, h(r) =
//     (1 + r) log1p(r) / r - 1 (a series for small r: no cancellation as
//     s_front -> s_back, nothing divided by s_back - s_front); a = 1 at one
//     end is integrable (mean ln w = ln w2 - 1), a = 1 throughout gives an
//     infinite depth: opacity exactly 1, the front colour, never NaN;
//   * the colour by parts, C = c_a - c_b e^-D + (c_b - c_a) E, exact for a
//     constant colour (E drops out); E, the mean transmittance over the piece,
//     is a smooth integrand in [e^-D, 1] and the only quadrature: 4-point
//     Gauss-Legendre on sub-pieces of optical depth <= 1, stopped where the
//     transmittance falls below e^-40 (what remains is < 1e-17).
// Pieces are composited front to back (eq. 5.1). Max error against a
// brute-force integration with 1e5 sub-steps: see preintegration_test.cpp.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <volstream/render/transfer_function.h>

namespace volstream::render {

/// Integrates segments under one transfer function. Immutable, thread-safe.
class SegmentIntegrator {
 public:
  explicit SegmentIntegrator(const TransferFunction& tf);

  /// Premultiplied colour and opacity of a segment `length` reference steps
  /// long (> 0) along which the normalised transfer-function position goes
  /// linearly from sFront to sBack (clamped to [0, 1]).
  std::array<double, 4> integrate(double sFront, double sBack, double length) const;

  /// Transfer-function kinks kept (table entries where the slope changes).
  std::size_t kinkCount() const { return x_.size(); }

 private:
  std::vector<double> x_;                 // kink positions, increasing, x_[0] = 0, back = 1
  std::vector<std::array<double, 4>> v_;  // rgba at the kinks
};

/// The N x N table of one step length: entry (f, b) is the segment from
/// s_front = f / (N - 1) to s_back = b / (N - 1). The GPU filters it bilinearly.
class PreintegrationTable {
 public:
  static constexpr int kMinSize = 2, kMaxSize = 4096;

  /// Builds the table for segments `length` reference steps long. `threads`:
  /// 0 = hardware concurrency. Throws Error(kInvalidArgument) for a bad size
  /// or length.
  static PreintegrationTable build(const SegmentIntegrator& integrator, double length,
                                   int size = 256, int threads = 0);

  int size() const { return size_; }
  double length() const { return length_; }
  /// Row-major by s_back: entries()[b * size + f], premultiplied rgba.
  const std::vector<std::array<float, 4>>& entries() const { return entries_; }
  /// Bilinear lookup at normalised (sFront, sBack), as the GPU's linear filter.
  std::array<double, 4> lookup(double sFront, double sBack) const;

 private:
  int size_ = 0;
  double length_ = 0;
  std::vector<std::array<float, 4>> entries_;
};

}  // namespace volstream::render
