#include <volstream/codec/metrics.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <sstream>

#include <volstream/codec/check.h>

namespace volstream::codec {
namespace {

// Voxel i of a byte span. memcpy because the span carries no alignment promise.
template <typename T>
T voxelAt(std::span<const std::byte> voxels, std::size_t index) {
  T v;
  std::memcpy(&v, voxels.data() + index * sizeof(T), sizeof(T));
  return v;
}

// Calls f(index) for every voxel index of `region` inside `shape`, x fastest.
template <typename F>
void forEachVoxel(const BrickShape& shape, const BrickRegion& region, F&& f) {
  for (std::uint32_t z = region.z0; z < region.z0 + region.nz; ++z)
    for (std::uint32_t y = region.y0; y < region.y0 + region.ny; ++y) {
      const std::size_t row = (std::size_t(z) * shape.ny + y) * shape.nx;
      for (std::uint32_t x = region.x0; x < region.x0 + region.nx; ++x) f(row + x);
    }
}

}  // namespace

BrickRegion BrickRegion::whole(const BrickShape& shape) {
  return {0, 0, 0, shape.nx, shape.ny, shape.nz};
}

BrickRegion BrickRegion::interior(const BrickShape& shape, std::uint32_t apron) {
  VS_CHECK_GT(shape.nx, 2ull * apron);
  VS_CHECK_GT(shape.ny, 2ull * apron);
  VS_CHECK_GT(shape.nz, 2ull * apron);
  return {apron, apron, apron, shape.nx - 2 * apron, shape.ny - 2 * apron, shape.nz - 2 * apron};
}

bool BrickRegion::fitsIn(const BrickShape& shape) const {
  if (voxelCount() == 0) return true;
  // 64-bit sums: x0 + nx cannot wrap.
  return std::uint64_t(x0) + nx <= shape.nx && std::uint64_t(y0) + ny <= shape.ny &&
         std::uint64_t(z0) + nz <= shape.nz;
}

std::string BrickRegion::toString() const {
  std::ostringstream s;
  s << '[' << x0 << ',' << std::uint64_t(x0) + nx << ")x[" << y0 << ',' << std::uint64_t(y0) + ny
    << ")x[" << z0 << ',' << std::uint64_t(z0) + nz << ')';
  return s.str();
}

std::string BrickError::toString() const {
  std::ostringstream s;
  s << "max abs " << maxAbsError << ", rms " << rmsError << ", psnr " << psnr << " dB over "
    << comparedVoxels << " voxels (" << nanMismatches << " NaN, " << infMismatches
    << " Inf mismatches)";
  return s.str();
}

std::string BrickStats::toString() const {
  std::ostringstream s;
  s << "min " << min << ", max " << max << ", mean " << mean << ", " << finiteCount << " finite, "
    << nanCount << " NaN, " << infCount << " Inf, " << (isConstant ? "constant" : "varying");
  return s.str();
}

BrickError measureError(const BrickShape& shape, std::span<const std::byte> original,
                        std::span<const std::byte> decoded, std::optional<BrickRegion> region) {
  VS_CHECK_EQ(original.size(), shape.byteSize());
  VS_CHECK_EQ(decoded.size(), shape.byteSize());
  const BrickRegion box = region.value_or(BrickRegion::whole(shape));
  VS_CHECK(box.fitsIn(shape));

  BrickError e;
  e.comparedVoxels = box.voxelCount();
  double sumSquares = 0;
  double lo = std::numeric_limits<double>::infinity();
  double hi = -std::numeric_limits<double>::infinity();
  visitVoxelType(shape.type, [&]<typename T>() {
    forEachVoxel(shape, box, [&](std::size_t i) {
      const double o = voxelAt<T>(original, i);
      const double d = voxelAt<T>(decoded, i);
      if (std::isnan(o) || std::isnan(d)) {
        if (!(std::isnan(o) && std::isnan(d))) ++e.nanMismatches;
        return;
      }
      if (std::isinf(o) || std::isinf(d)) {
        if (o != d) ++e.infMismatches;
        return;
      }
      const double diff = std::abs(d - o);
      e.maxAbsError = std::max(e.maxAbsError, diff);
      sumSquares += diff * diff;
      lo = std::min(lo, o);
      hi = std::max(hi, o);
      ++e.finiteVoxels;
    });
  });
  if (e.finiteVoxels > 0) {
    e.rmsError = std::sqrt(sumSquares / double(e.finiteVoxels));
    e.range = hi - lo;
  }
  e.psnr = psnrDb(e.range, e.rmsError);
  return e;
}

double psnrDb(double range, double rms) {
  // log10(0 / x) is -inf and log10(x / 0) +inf, which are the documented limits;
  // only 0 / 0 needs its own case.
  return rms == 0 ? std::numeric_limits<double>::infinity() : 20.0 * std::log10(range / rms);
}

BrickStats brickStats(const BrickShape& shape, std::span<const std::byte> voxels) {
  VS_CHECK_EQ(voxels.size(), shape.byteSize());
  BrickStats s;
  const std::size_t elementSize = bytesPerVoxel(shape.type);
  for (std::size_t off = elementSize; off < voxels.size() && s.isConstant; off += elementSize)
    s.isConstant = std::memcmp(voxels.data(), voxels.data() + off, elementSize) == 0;

  double sum = 0;
  double lo = std::numeric_limits<double>::infinity();
  double hi = -std::numeric_limits<double>::infinity();
  visitVoxelType(shape.type, [&]<typename T>() {
    for (std::size_t i = 0, n = shape.voxelCount(); i < n; ++i) {
      const double v = voxelAt<T>(voxels, i);
      if (std::isnan(v)) {
        ++s.nanCount;
      } else if (std::isinf(v)) {
        ++s.infCount;
      } else {
        ++s.finiteCount;
        sum += v;
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
    }
  });
  if (s.finiteCount > 0) {
    s.min = lo;
    s.max = hi;
    // The mean of values in [lo, hi] can leave that range by rounding; clamp it.
    s.mean = std::clamp(sum / double(s.finiteCount), lo, hi);
  }
  return s;
}

}  // namespace volstream::codec
