#include <volstream/render/brick_gradients.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <type_traits>

#include <volstream/codec/check.h>

namespace volstream::render {
namespace {

template <class T>
void gradientsOf(const std::byte* data, std::size_t E, const std::array<double, 3>& spacing,
                 std::vector<std::int8_t>& out) {
  auto at = [&](std::size_t x, std::size_t y, std::size_t z) {
    T v;
    std::memcpy(&v, data + ((z * E + y) * E + x) * sizeof(T), sizeof(T));
    return double(v);
  };
  out.resize(E * E * E * 4);
  for (std::size_t z = 0; z < E; ++z)
    for (std::size_t y = 0; y < E; ++y)
      for (std::size_t x = 0; x < E; ++x) {
        const std::size_t xl = x > 0 ? x - 1 : x, xh = std::min(x + 1, E - 1);
        const std::size_t yl = y > 0 ? y - 1 : y, yh = std::min(y + 1, E - 1);
        const std::size_t zl = z > 0 ? z - 1 : z, zh = std::min(z + 1, E - 1);
        double g[3] = {(at(xh, y, z) - at(xl, y, z)) / (double(xh - xl) * spacing[0]),
                       (at(x, yh, z) - at(x, yl, z)) / (double(yh - yl) * spacing[1]),
                       (at(x, y, zh) - at(x, y, zl)) / (double(zh - zl) * spacing[2])};
        if (E == 1) g[0] = g[1] = g[2] = 0;
        const double len = std::sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
        std::int8_t* o = out.data() + ((z * E + y) * E + x) * 4;
        if (!(len > 0) || !std::isfinite(len)) {
          o[0] = o[1] = o[2] = o[3] = 0;
          continue;
        }
        for (int a = 0; a < 3; ++a) o[a] = std::int8_t(std::lround(127.0 * g[a] / len));
        o[3] = 127;
      }
}

}  // namespace

void brickGradients(std::span<const std::byte> brick, codec::VoxelType type,
                    std::uint32_t storedEdge, const std::array<double, 3>& spacing,
                    std::vector<std::int8_t>& out) {
  const std::size_t E = storedEdge;
  VS_CHECK(brick.size() == E * E * E * codec::bytesPerVoxel(type));
  switch (type) {
    case codec::VoxelType::kU8:
      return gradientsOf<std::uint8_t>(brick.data(), E, spacing, out);
    case codec::VoxelType::kU16:
      return gradientsOf<std::uint16_t>(brick.data(), E, spacing, out);
    case codec::VoxelType::kI16:
      return gradientsOf<std::int16_t>(brick.data(), E, spacing, out);
    case codec::VoxelType::kF32:
      return gradientsOf<float>(brick.data(), E, spacing, out);
  }
}

}  // namespace volstream::render
