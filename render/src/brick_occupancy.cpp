#include <volstream/render/brick_occupancy.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <volstream/codec/check.h>

namespace volstream::render {

SubBlockGrid subBlockGrid(std::uint32_t brickSize) {
  VS_CHECK(brickSize >= 1);
  // At most 4^3 = 64 sub-blocks: one 64-bit mask per brick.
  for (std::uint32_t perAxis : {4u, 2u})
    if (brickSize % perAxis == 0 && brickSize >= 2 * perAxis) return {brickSize / perAxis, perAxis};
  return {brickSize, 1};
}

namespace {

// The stored index range [lo, hi] of sub-block s along one axis: the voxels a
// trilinear sample inside it reads (the apron supplies the outer ones).
std::pair<std::size_t, std::size_t> subBlockSpan(std::uint32_t s, std::uint32_t E, std::uint32_t A,
                                                 const SubBlockGrid& grid) {
  const std::int64_t lo = std::int64_t(A) + std::int64_t(s) * grid.edge - 1;
  const std::int64_t hi = std::int64_t(A) + std::int64_t(s + 1) * grid.edge;
  return {std::size_t(std::max<std::int64_t>(lo, 0)),
          std::size_t(std::min<std::int64_t>(hi, std::int64_t(E) - 1))};
}

template <class T>
void rangesOf(const std::byte* data, std::uint32_t E, std::uint32_t A, const SubBlockGrid& grid,
              std::vector<std::pair<float, float>>& out) {
  const std::size_t n = grid.perAxis;
  out.assign(n * n * n,
             {std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity()});
  for (std::uint32_t sz = 0; sz < n; ++sz)
    for (std::uint32_t sy = 0; sy < n; ++sy)
      for (std::uint32_t sx = 0; sx < n; ++sx) {
        const auto [x0, x1] = subBlockSpan(sx, E, A, grid);
        const auto [y0, y1] = subBlockSpan(sy, E, A, grid);
        const auto [z0, z1] = subBlockSpan(sz, E, A, grid);
        float lo = std::numeric_limits<float>::infinity();
        float hi = -lo;
        for (std::size_t z = z0; z <= z1; ++z)
          for (std::size_t y = y0; y <= y1; ++y) {
            const std::byte* row = data + ((z * E + y) * E) * sizeof(T);
            for (std::size_t x = x0; x <= x1; ++x) {
              T v;
              std::memcpy(&v, row + x * sizeof(T), sizeof(T));
              const float f = float(v);
              if constexpr (std::is_floating_point_v<T>)
                if (!std::isfinite(f)) continue;
              lo = std::min(lo, f);
              hi = std::max(hi, f);
            }
          }
        out[(std::size_t(sz) * n + sy) * n + sx] = {lo, hi};
      }
}

template <class T>
void variationOf(const std::byte* data, std::uint32_t E, std::uint32_t A, const SubBlockGrid& grid,
                 const std::array<double, 3>& axisScale, std::vector<float>& out) {
  const std::size_t n = grid.perAxis;
  const std::size_t row = E, slice = std::size_t(E) * E;
  auto at = [&](std::size_t i) {
    T v;
    std::memcpy(&v, data + i * sizeof(T), sizeof(T));
    return double(v);
  };
  out.assign(n * n * n, 0.0f);
  for (std::uint32_t sz = 0; sz < n; ++sz)
    for (std::uint32_t sy = 0; sy < n; ++sy)
      for (std::uint32_t sx = 0; sx < n; ++sx) {
        const auto [x0, x1] = subBlockSpan(sx, E, A, grid);
        const auto [y0, y1] = subBlockSpan(sy, E, A, grid);
        const auto [z0, z1] = subBlockSpan(sz, E, A, grid);
        double g[3] = {0, 0, 0};
        bool finite = true;
        for (std::size_t z = z0; z <= z1 && finite; ++z)
          for (std::size_t y = y0; y <= y1 && finite; ++y)
            for (std::size_t x = x0; x <= x1; ++x) {
              const std::size_t i = (z * E + y) * E + x;
              const double v = at(i);
              if (!std::isfinite(v)) {
                finite = false;
                break;
              }
              if (x < x1) g[0] = std::max(g[0], std::abs(at(i + 1) - v));
              if (y < y1) g[1] = std::max(g[1], std::abs(at(i + row) - v));
              if (z < z1) g[2] = std::max(g[2], std::abs(at(i + slice) - v));
            }
        // (A non-finite neighbour makes its difference non-finite, and the
        // hypotenuse below with it.)
        const double w = std::hypot(g[0] * axisScale[0], g[1] * axisScale[1], g[2] * axisScale[2]);
        out[(std::size_t(sz) * n + sy) * n + sx] =
            finite && std::isfinite(w) ? float(w) : std::numeric_limits<float>::infinity();
      }
}

}  // namespace

void subBlockVariation(std::span<const std::byte> brick, codec::VoxelType type,
                       std::uint32_t storedEdge, std::uint32_t apron, const SubBlockGrid& grid,
                       const std::array<double, 3>& axisScale, std::vector<float>& out) {
  const std::size_t E = storedEdge;
  VS_CHECK(brick.size() == E * E * E * codec::bytesPerVoxel(type));
  VS_CHECK(grid.edge * grid.perAxis + 2 * apron == storedEdge);
  codec::visitVoxelType(type, [&]<typename T>() {
    variationOf<T>(brick.data(), storedEdge, apron, grid, axisScale, out);
  });
}

void subBlockRanges(std::span<const std::byte> brick, codec::VoxelType type,
                    std::uint32_t storedEdge, std::uint32_t apron, const SubBlockGrid& grid,
                    std::vector<std::pair<float, float>>& out) {
  const std::size_t E = storedEdge;
  VS_CHECK(brick.size() == E * E * E * codec::bytesPerVoxel(type));
  VS_CHECK(grid.edge * grid.perAxis + 2 * apron == storedEdge);
  codec::visitVoxelType(
      type, [&]<typename T>() { rangesOf<T>(brick.data(), storedEdge, apron, grid, out); });
}

}  // namespace volstream::render
