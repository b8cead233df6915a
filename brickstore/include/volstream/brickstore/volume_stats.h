// Whole-volume statistics by one streaming pass (import-info, build).
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <volstream/brickstore/volume_source.h>

namespace volstream::brickstore {

struct VolumeStats {
  double min = 0, max = 0, mean = 0;  ///< over finite voxels; 0 if there are none
  std::uint64_t finiteCount = 0;
  std::uint64_t nanCount = 0;
  std::uint64_t infCount = 0;
  /// Counts of finite values in kHistogramBins equal bins over [min, max].
  std::vector<std::uint64_t> histogram;
  static constexpr int kHistogramBins = 64;

  /// Value at quantile q in [0,1], from the histogram (bin centre).
  double quantile(double q) const;
};

/// Streams `source` once for min/max/mean/NaN/Inf and (a second pass only for f32)
/// for the histogram. progress(done, total) is called with voxels processed.
VolumeStats computeVolumeStats(
    VolumeSource& source, std::uint64_t slabBudgetBytes = 64u << 20,
    const std::function<void(std::uint64_t, std::uint64_t)>& progress = {});

}  // namespace volstream::brickstore
