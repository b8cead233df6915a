// The 3D separable lifting wavelet transforms of the "wavelet" codec (private to
// codec/): CDF 9/7 in binary32 for the lossy modes and the reversible integer
// CDF 5/3 for the lossless mode, both with whole-sample symmetric extension so
// that any extent (odd, non-power-of-two, 1) is handled. Wavelet compression of
// bricked volumes: course notes ch. 48.1 (Nguyen & Saupe's blockwise scheme,
// each brick transformed and coded on its own). The lifting factorisation is
// Daubechies & Sweldens' (the one JPEG 2000 Part 1 Annex F uses).
//
// Layout after `levels` levels: the packed (Mallat) layout. Level j splits, on
// each axis whose current low band is at least 2 long, the low band [0, n) into
// low [0, ceil(n/2)) and high [ceil(n/2), n); the axes are split x, then y,
// then z, and the inverse undoes them z, y, x. brickstore/FORMAT.md ("wavelet")
// states the arithmetic exactly, since the max_error guarantee depends on a
// decoder reproducing it bit for bit.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <type_traits>
#include <vector>

namespace volstream::codec::detail {

/// Decomposition levels the format allows at most.
inline constexpr int kMaxWaveletLevels = 8;

/// CDF 9/7 lifting constants (Daubechies & Sweldens 1998, table 1; JPEG 2000
/// Annex F.3.8.2), rounded to binary32.
inline constexpr float kLiftAlpha = -1.586134342059924f;
inline constexpr float kLiftBeta = -0.052980118572961f;
inline constexpr float kLiftGamma = 0.882911075530934f;
inline constexpr float kLiftDelta = 0.443506852043971f;
/// The lifting steps are not followed by a scaling step: the normalisation that
/// makes the transform nearly orthonormal (low band times sqrt(2)/K, high band
/// times K/sqrt(2), K = 1.230174104914001, which gives both one-level synthesis
/// filters unit norm) is folded into each subband's quantiser step instead
/// (bandGain), which saves a pass over the data per axis and level.
inline constexpr double kScaleLow = 1.149604398860242;
inline constexpr double kScaleHigh = 0.869864451624781;

/// Which levels split which axes, and the subband boxes in coding order.
struct WaveletPlan {
  struct Box {
    std::array<std::uint32_t, 3> origin{};
    std::array<std::uint32_t, 3> size{};
    int level = 0;  ///< 1 = finest detail; `levels` + 1 for the coarsest low band
    std::size_t voxelCount() const { return std::size_t(size[0]) * size[1] * size[2]; }
  };

  std::array<std::uint32_t, 3> dims{};
  int levels = 0;
  /// extent[j]: the low band after j levels; extent[0] == dims.
  std::array<std::array<std::uint32_t, 3>, kMaxWaveletLevels + 1> extent{};
  /// Subbands in coding order: the coarsest low band first, then for level
  /// `levels` down to 1 the detail bands of that level (x-high, y-high, xy-high,
  /// z-high, xz-high, yz-high, xyz-high; those of unsplit axes are absent).
  std::vector<Box> bands;
};

/// Largest number of levels that still splits some axis of `dims`.
inline int maxUsefulLevels(const std::array<std::uint32_t, 3>& dims) {
  int levels = 0;
  std::array<std::uint32_t, 3> e = dims;
  while (levels < kMaxWaveletLevels && (e[0] >= 2 || e[1] >= 2 || e[2] >= 2)) {
    for (auto& n : e)
      if (n >= 2) n = (n + 1) / 2;
    ++levels;
  }
  return levels;
}

/// The plan for `dims` with `levels` <= maxUsefulLevels(dims).
inline WaveletPlan makeWaveletPlan(const std::array<std::uint32_t, 3>& dims, int levels) {
  WaveletPlan plan;
  plan.dims = dims;
  plan.levels = levels;
  plan.extent[0] = dims;
  for (int j = 1; j <= levels; ++j)
    for (int a = 0; a < 3; ++a) {
      const std::uint32_t n = plan.extent[std::size_t(j - 1)][std::size_t(a)];
      plan.extent[std::size_t(j)][std::size_t(a)] = n >= 2 ? (n + 1) / 2 : n;
    }
  const auto& top = plan.extent[std::size_t(levels)];
  plan.bands.push_back({{0, 0, 0}, top, levels + 1});
  for (int j = levels; j >= 1; --j) {
    const auto& outer = plan.extent[std::size_t(j - 1)];
    const auto& inner = plan.extent[std::size_t(j)];
    for (unsigned combo = 1; combo < 8; ++combo) {
      WaveletPlan::Box box;
      box.level = j;
      bool present = true;
      for (int a = 0; a < 3; ++a) {
        const bool high = (combo >> a) & 1u;
        const auto ua = std::size_t(a);
        if (high && outer[ua] == inner[ua]) present = false;  // axis not split
        box.origin[ua] = high ? inner[ua] : 0;
        box.size[ua] = high ? outer[ua] - inner[ua] : inner[ua];
      }
      if (present && box.voxelCount() > 0) plan.bands.push_back(box);
    }
  }
  return plan;
}

/// The factor by which the normalised transform would scale the coefficients
/// of `box` relative to the unnormalised lifting: kScaleLow for every low-pass
/// and kScaleHigh for every high-pass split the band went through, multiplied
/// in binary64 low factors first (FORMAT.md states this order).
inline double bandGain(const WaveletPlan& plan, const WaveletPlan::Box& box) {
  int lows = 0, highs = 0;
  const int deepest = std::min(box.level, plan.levels);
  for (int j = 1; j <= deepest; ++j)
    for (int a = 0; a < 3; ++a) {
      const auto ua = std::size_t(a);
      if (plan.extent[std::size_t(j - 1)][ua] < 2) continue;  // axis not split at level j
      const bool high = j == box.level && box.origin[ua] != 0;
      high ? ++highs : ++lows;
    }
  double gain = 1.0;
  for (int i = 0; i < lows; ++i) gain *= kScaleLow;
  for (int i = 0; i < highs; ++i) gain *= kScaleHigh;
  return gain;
}

/// Reflection of row index r into [0, n) (whole-sample symmetric extension).
inline int mirrorIndex(int r, int n) {
  if (r < 0) r = -r;
  if (r >= n) r = 2 * (n - 1) - r;
  return r;
}

// ---------------------------------------------------------------------------
// 1D lifting on `n` rows of `w` lanes (row r at buf + r * w, samples in their
// natural, interleaved order), vectorised across the lanes. n >= 2.

template <typename T, typename Op>
inline void liftRows(T* buf, int n, int w, int first, Op op) {
  for (int r = first; r < n; r += 2) {
    // dst is never one of its neighbours (a and b may be the same row).
    T* __restrict dst = buf + std::size_t(r) * std::size_t(w);
    const T* a = buf + std::size_t(mirrorIndex(r - 1, n)) * std::size_t(w);
    const T* b = buf + std::size_t(mirrorIndex(r + 1, n)) * std::size_t(w);
    for (int i = 0; i < w; ++i) dst[i] = op(dst[i], a[i], b[i]);
  }
}

/// CDF 9/7 lifting, forward and inverse (wavelet_transform.cpp; vectorised,
/// with an AVX2 clone where the CPU has it: the results are the same bits).
void forward97Rows(float* buf, int n, int w);
void inverse97Rows(float* buf, int n, int w);
/// The same on one contiguous line of n >= 2 samples, in place: forward takes
/// natural order to packed (low half, then high half), inverse back.
/// `tmp` holds n + 3 floats.
void forward97Line(float* line, int n, float* tmp);
void inverse97Line(float* line, int n, float* tmp);

// Reversible CDF 5/3 (JPEG 2000 Annex F.3.8.1) on integers; `>>` is the floor
// division C++20 defines for negative values. Sums wrap (two's complement, as
// C++20 defines the conversion back from unsigned), so a hostile payload cannot
// cause signed overflow; valid data never comes near the wrap.
template <typename I>
inline I wrapAdd(I a, I b) {
  using U = std::make_unsigned_t<I>;
  return I(U(a) + U(b));
}

template <typename I>
inline void forward53Rows(I* buf, int n, int w) {
  liftRows(buf, n, w, 1, [](I d, I a, I b) { return wrapAdd(d, I(-(wrapAdd(a, b) >> 1))); });
  liftRows(buf, n, w, 0,
           [](I s, I a, I b) { return wrapAdd(s, I(wrapAdd(wrapAdd(a, b), I(2)) >> 2)); });
}

template <typename I>
inline void inverse53Rows(I* buf, int n, int w) {
  liftRows(buf, n, w, 0,
           [](I s, I a, I b) { return wrapAdd(s, I(-(wrapAdd(wrapAdd(a, b), I(2)) >> 2))); });
  liftRows(buf, n, w, 1, [](I d, I a, I b) { return wrapAdd(d, I(wrapAdd(a, b) >> 1)); });
}

// ---------------------------------------------------------------------------
// 3D passes. A pass gathers lines of the current region into the row buffer
// (de-interleaving on the way out of a forward step, interleaving on the way
// into an inverse step), lifts them, and scatters them back.

/// Row of natural index r within a band split into ceil(n/2) low and floor(n/2) high.
inline int packedIndex(int r, int n) {
  return (r & 1) ? (n + 1) / 2 + r / 2 : r / 2;
}

/// Per-call scratch of the 3D transform; reused across calls to avoid allocation.
template <typename T>
struct TransformScratch {
  std::vector<T> rows;
  T* get(std::size_t count) {
    if (rows.size() < count) rows.resize(count);
    return rows.data();
  }
};

inline constexpr int kTileLanes = 16;  // lines lifted together on the x axis

template <typename T, typename RowsFn>
void axisPass(T* data, const std::array<std::uint32_t, 3>& dims,
              const std::array<std::uint32_t, 3>& region, int axis, bool inverse, RowsFn rowsFn,
              TransformScratch<T>& scratch) {
  const std::size_t sx = 1, sy = dims[0], sz = std::size_t(dims[0]) * dims[1];
  const int lx = int(region[0]), ly = int(region[1]), lz = int(region[2]);
  if (axis == 0) {
    const int n = lx;
    T* buf = scratch.get(std::size_t(n) * kTileLanes);
    for (int z = 0; z < lz; ++z)
      for (int y0 = 0; y0 < ly; y0 += kTileLanes) {
        const int w = std::min(kTileLanes, ly - y0);
        T* base = data + std::size_t(z) * sz + std::size_t(y0) * sy;
        // Transpose w lines into lanes (row r of buf = sample r of each line).
        for (int k = 0; k < w; ++k) {
          const T* line = base + std::size_t(k) * sy;
          for (int r = 0; r < n; ++r)
            buf[std::size_t(r) * std::size_t(w) + std::size_t(k)] =
                line[std::size_t(inverse ? packedIndex(r, n) : r) * sx];
        }
        rowsFn(buf, n, w);
        for (int k = 0; k < w; ++k) {
          T* line = base + std::size_t(k) * sy;
          for (int r = 0; r < n; ++r)
            line[std::size_t(inverse ? r : packedIndex(r, n)) * sx] =
                buf[std::size_t(r) * std::size_t(w) + std::size_t(k)];
        }
      }
    return;
  }
  // y or z: lines along the axis, lanes along x (contiguous).
  const int n = axis == 1 ? ly : lz;
  const int outer = axis == 1 ? lz : ly;
  const std::size_t stride = axis == 1 ? sy : sz;
  const std::size_t outerStride = axis == 1 ? sz : sy;
  const int w = lx;
  T* buf = scratch.get(std::size_t(n) * std::size_t(w));
  for (int o = 0; o < outer; ++o) {
    T* base = data + std::size_t(o) * outerStride;
    for (int r = 0; r < n; ++r) {
      const T* src = base + std::size_t(inverse ? packedIndex(r, n) : r) * stride;
      std::copy(src, src + w, buf + std::size_t(r) * std::size_t(w));
    }
    rowsFn(buf, n, w);
    for (int r = 0; r < n; ++r) {
      T* dst = base + std::size_t(inverse ? r : packedIndex(r, n)) * stride;
      std::copy(buf + std::size_t(r) * std::size_t(w), buf + std::size_t(r + 1) * std::size_t(w),
                dst);
    }
  }
}

template <typename T, typename RowsFn>
void forwardTransform(T* data, const WaveletPlan& plan, RowsFn rowsFn,
                      TransformScratch<T>& scratch) {
  for (int j = 1; j <= plan.levels; ++j) {
    const auto& region = plan.extent[std::size_t(j - 1)];
    for (int axis = 0; axis < 3; ++axis)
      if (region[std::size_t(axis)] >= 2)
        axisPass(data, plan.dims, region, axis, false, rowsFn, scratch);
  }
}

template <typename T, typename RowsFn>
void inverseTransform(T* data, const WaveletPlan& plan, RowsFn rowsFn,
                      TransformScratch<T>& scratch) {
  for (int j = plan.levels; j >= 1; --j) {
    const auto& region = plan.extent[std::size_t(j - 1)];
    for (int axis = 2; axis >= 0; --axis)
      if (region[std::size_t(axis)] >= 2)
        axisPass(data, plan.dims, region, axis, true, rowsFn, scratch);
  }
}

/// The x pass of CDF 9/7 over `region`, line by line (forward or inverse).
inline void xPass97(float* data, const std::array<std::uint32_t, 3>& dims,
                    const std::array<std::uint32_t, 3>& region, bool inverse,
                    TransformScratch<float>& scratch) {
  const int n = int(region[0]);
  float* tmp = scratch.get(std::size_t(n) + 3);
  for (std::uint32_t z = 0; z < region[2]; ++z)
    for (std::uint32_t y = 0; y < region[1]; ++y) {
      float* line = data + (std::size_t(z) * dims[1] + y) * dims[0];
      inverse ? inverse97Line(line, n, tmp) : forward97Line(line, n, tmp);
    }
}

/// CDF 9/7 over the whole plan: like forwardTransform / inverseTransform with
/// the 9/7 row kernels, but lifting x lines in place.
inline void forward97(float* data, const WaveletPlan& plan, TransformScratch<float>& scratch) {
  for (int j = 1; j <= plan.levels; ++j) {
    const auto& region = plan.extent[std::size_t(j - 1)];
    if (region[0] >= 2) xPass97(data, plan.dims, region, false, scratch);
    for (int axis = 1; axis < 3; ++axis)
      if (region[std::size_t(axis)] >= 2)
        axisPass(data, plan.dims, region, axis, false, forward97Rows, scratch);
  }
}

inline void inverse97(float* data, const WaveletPlan& plan, TransformScratch<float>& scratch) {
  for (int j = plan.levels; j >= 1; --j) {
    const auto& region = plan.extent[std::size_t(j - 1)];
    for (int axis = 2; axis >= 1; --axis)
      if (region[std::size_t(axis)] >= 2)
        axisPass(data, plan.dims, region, axis, true, inverse97Rows, scratch);
    if (region[0] >= 2) xPass97(data, plan.dims, region, true, scratch);
  }
}

}  // namespace volstream::codec::detail
