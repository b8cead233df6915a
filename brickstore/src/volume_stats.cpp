#include <volstream/brickstore/volume_stats.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace volstream::brickstore {
namespace {

// Running accumulator over one pass; Kahan-free but exact for integers up to
// 2^53 total, and for floats the mean's error is far below display precision.
struct Accumulator {
  double min = std::numeric_limits<double>::infinity();
  double max = -std::numeric_limits<double>::infinity();
  double sum = 0;
  std::uint64_t finite = 0, nan = 0, inf = 0;

  template <typename T>
  void add(std::span<const std::byte> bytes) {
    const T* v = reinterpret_cast<const T*>(bytes.data());
    const std::size_t n = bytes.size() / sizeof(T);
    double localSum = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const double d = double(v[i]);
      if constexpr (std::is_floating_point_v<T>) {
        if (std::isnan(d)) {
          ++nan;
          continue;
        }
        if (std::isinf(d)) {
          ++inf;
          continue;
        }
      }
      min = std::min(min, d);
      max = std::max(max, d);
      localSum += d;
      ++finite;
    }
    sum += localSum;
  }
};

int binOf(double v, double min, double max) {
  if (max <= min) return 0;
  const int b = int((v - min) / (max - min) * VolumeStats::kHistogramBins);
  return std::clamp(b, 0, VolumeStats::kHistogramBins - 1);
}

}  // namespace

double VolumeStats::quantile(double q) const {
  std::uint64_t total = 0;
  for (auto c : histogram) total += c;
  if (total == 0) return min;
  const double target = std::clamp(q, 0.0, 1.0) * double(total);
  std::uint64_t run = 0;
  for (int b = 0; b < int(histogram.size()); ++b) {
    run += histogram[b];
    if (double(run) >= target) return min + (b + 0.5) * (max - min) / kHistogramBins;
  }
  return max;
}

VolumeStats computeVolumeStats(VolumeSource& source, std::uint64_t slabBudgetBytes,
                               const std::function<void(std::uint64_t, std::uint64_t)>& progress) {
  const VolumeDesc& desc = source.desc();
  const VoxelType type = desc.type;
  const bool isFloat = type == VoxelType::kF32;
  const std::uint64_t total = desc.dims.voxelCount() * (isFloat ? 2 : 1);
  std::uint64_t done = 0;

  // Integer types: an exact per-value histogram in one pass (at most 65536 bins),
  // rebinned to kHistogramBins once min/max are known. Floats need a second pass.
  std::vector<std::uint64_t> exact;
  if (!isFloat) exact.assign(type == VoxelType::kU8 ? 256 : 65536, 0);

  Accumulator acc;
  forEachSlab(source, slabBudgetBytes, [&](std::uint64_t, std::uint64_t count, auto bytes) {
    codec::visitVoxelType(type, [&]<typename T>() {
      acc.add<T>(bytes);
      if constexpr (!std::is_floating_point_v<T>) {
        const T* v = reinterpret_cast<const T*>(bytes.data());
        const std::size_t n = bytes.size() / sizeof(T);
        const int offset = std::is_signed_v<T> ? 32768 : 0;
        for (std::size_t i = 0; i < n; ++i) ++exact[int(v[i]) + offset];
      }
    });
    done += count * desc.sliceVoxels();
    if (progress) progress(done, total);
  });

  VolumeStats s;
  s.finiteCount = acc.finite;
  s.nanCount = acc.nan;
  s.infCount = acc.inf;
  if (acc.finite > 0) {
    s.min = acc.min;
    s.max = acc.max;
    s.mean = acc.sum / double(acc.finite);
  }
  s.histogram.assign(VolumeStats::kHistogramBins, 0);
  if (acc.finite == 0) return s;

  if (!isFloat) {
    const int offset = type == VoxelType::kI16 ? 32768 : 0;
    for (std::size_t i = 0; i < exact.size(); ++i)
      if (exact[i]) s.histogram[binOf(double(int(i) - offset), s.min, s.max)] += exact[i];
    return s;
  }
  forEachSlab(source, slabBudgetBytes, [&](std::uint64_t, std::uint64_t count, auto bytes) {
    const float* v = reinterpret_cast<const float*>(bytes.data());
    for (std::size_t i = 0; i < bytes.size() / sizeof(float); ++i)
      if (std::isfinite(v[i])) ++s.histogram[binOf(v[i], s.min, s.max)];
    done += count * desc.sliceVoxels();
    if (progress) progress(done, total);
  });
  return s;
}

}  // namespace volstream::brickstore
