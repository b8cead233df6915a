// Test helpers shared by the codec tests: typed access to brick bytes and a
// brick filled from a function.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <stdexcept>
#include <vector>

#include <volstream/codec/codec.h>

namespace volstream::codec::testing {

using Bytes = std::vector<std::byte>;

template <typename T>
void put(Bytes& b, std::size_t i, T v) {
  if ((i + 1) * sizeof(T) > b.size()) throw std::out_of_range("put: voxel index past the brick");
  std::memcpy(b.data() + i * sizeof(T), &v, sizeof(T));
}
template <typename T>
T get(const Bytes& b, std::size_t i) {
  T v;
  std::memcpy(&v, b.data() + i * sizeof(T), sizeof(T));
  return v;
}

/// A brick of `shape` whose voxel (x, y, z) is f(x, y, z) in [0, 1], scaled to
/// the type's range (f32: [-500, 500]).
inline Bytes field(const BrickShape& s, const std::function<double(double, double, double)>& f) {
  Bytes b(s.byteSize());
  std::size_t i = 0;
  for (std::uint32_t z = 0; z < s.nz; ++z)
    for (std::uint32_t y = 0; y < s.ny; ++y)
      for (std::uint32_t x = 0; x < s.nx; ++x, ++i) {
        const double u = std::clamp(f(x, y, z), 0.0, 1.0);
        switch (s.type) {
          case VoxelType::kU8:
            put(b, i, std::uint8_t(std::lround(u * 255)));
            break;
          case VoxelType::kU16:
            put(b, i, std::uint16_t(std::lround(u * 65535)));
            break;
          case VoxelType::kI16:
            put(b, i, std::int16_t(std::lround(u * 65535) - 32768));
            break;
          case VoxelType::kF32:
            put(b, i, float(u * 1000 - 500));
            break;
        }
      }
  return b;
}

}  // namespace volstream::codec::testing
