// Error metrics and statistics of one brick (DESIGN.md, "Accuracy is a
// first-class output": every lossy codec reports PSNR and max abs error in voxel
// space). Shared by the codec tests, the store builder (BrickInfo's min, max,
// mean and error) and the benchmarks.
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <span>
#include <string>

#include <volstream/codec/codec.h>

namespace volstream::codec {

/// An axis-aligned box of voxels inside a brick: x in [x0, x0 + nx), likewise y
/// and z, in the brick's own voxel coordinates.
struct BrickRegion {
  std::uint32_t x0 = 0, y0 = 0, z0 = 0;
  std::uint32_t nx = 0, ny = 0, nz = 0;

  /// Every voxel of `shape`.
  static BrickRegion whole(const BrickShape& shape);
  /// `shape` without `apron` voxels on each side of each axis. VS_CHECKs that
  /// every axis is longer than 2 * apron.
  static BrickRegion interior(const BrickShape& shape, std::uint32_t apron);

  std::size_t voxelCount() const { return std::size_t(nx) * ny * nz; }
  /// True if the box lies inside `shape` (an empty box always does).
  bool fitsIn(const BrickShape& shape) const;
  bool operator==(const BrickRegion&) const = default;
  /// "[1,35)x[1,35)x[1,35)".
  std::string toString() const;
};

/// How far a decoded brick is from its original, over one region.
///
/// Voxel pairs where both values are finite enter maxAbsError and rmsError. The
/// others follow exact rules and are excluded from those sums: a NaN in the
/// original must be NaN in the decoded brick (any NaN payload), an infinity must
/// be the same infinity, and a finite original must decode finite; each
/// violation is counted in nanMismatches (a NaN on either side) or
/// infMismatches (otherwise).
struct BrickError {
  double maxAbsError = 0;  ///< max |decoded - original| over finite pairs
  double rmsError = 0;     ///< sqrt(mean of squared differences) over finite pairs
  /// 20 * log10(range / rmsError) in dB: +inf when rmsError == 0; -inf when the
  /// finite originals are constant (range == 0) but rmsError > 0.
  double psnr = std::numeric_limits<double>::infinity();
  double range = 0;                ///< max - min of the finite original voxels
  std::size_t comparedVoxels = 0;  ///< voxels in the region
  std::size_t finiteVoxels = 0;    ///< pairs with both values finite (in the sums)
  std::size_t nanMismatches = 0;   ///< NaN on one side only
  std::size_t infMismatches = 0;   ///< infinity not matched by the same infinity

  /// True if every finite pair is equal and no non-finite rule is violated.
  bool exact() const { return maxAbsError == 0 && nanMismatches == 0 && infMismatches == 0; }
  /// "max abs 0.5, rms 0.125, psnr 54.2 dB over 46656 voxels (0 NaN, 0 Inf mismatches)".
  std::string toString() const;
};

/// 20 * log10(range / rms) in dB, the definition every PSNR in volstream uses
/// (a brick's, a level's, a rendered image's): +inf when rms == 0, NaN when rms
/// is NaN (not measured).
double psnrDb(double range, double rms);

/// Compares `decoded` against `original`, both `shape.byteSize()` bytes of
/// voxels in host order, over `region` (default: the whole brick). Sizes that
/// do not match the shape and regions outside it are programming errors
/// (VS_CHECK). Pure function; thread-safe.
BrickError measureError(const BrickShape& shape, std::span<const std::byte> original,
                        std::span<const std::byte> decoded,
                        std::optional<BrickRegion> region = std::nullopt);

/// Value statistics of one brick.
struct BrickStats {
  /// Min, max and mean over the finite voxels; NaN when there are none.
  double min = std::numeric_limits<double>::quiet_NaN();
  double max = std::numeric_limits<double>::quiet_NaN();
  double mean = std::numeric_limits<double>::quiet_NaN();
  std::size_t finiteCount = 0;
  std::size_t nanCount = 0;
  std::size_t infCount = 0;
  /// All voxels are bitwise equal (so -0.0 and 0.0, or two NaN payloads, differ).
  /// True for a brick without voxels.
  bool isConstant = true;

  /// "min 0, max 255, mean 12.5, 46656 finite, 0 NaN, 0 Inf, varying".
  std::string toString() const;
};

/// Statistics of `voxels` (`shape.byteSize()` bytes in host order; another size
/// is a programming error). Pure function; thread-safe.
BrickStats brickStats(const BrickShape& shape, std::span<const std::byte> voxels);

}  // namespace volstream::codec
