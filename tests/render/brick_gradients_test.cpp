// Pre-computed brick gradients: directions of a linear field with anisotropic
// spacing, one-sided differences on the border, zero and NaN neighbourhoods.
#include <volstream/render/brick_gradients.h>

#include <cmath>
#include <cstring>
#include <limits>

#include <gtest/gtest.h>

namespace volstream::render {
namespace {

TEST(BrickGradients, LinearFieldGivesItsDirectionEverywhere) {
  const std::uint32_t E = 6;
  const std::array<double, 3> spacing{1.0, 2.0, 0.5};
  std::vector<float> v(std::size_t(E) * E * E);
  // f = 3 x_w + 1 y_w - 2 z_w in world coordinates (x_w = i * spacing).
  for (std::uint32_t z = 0; z < E; ++z)
    for (std::uint32_t y = 0; y < E; ++y)
      for (std::uint32_t x = 0; x < E; ++x)
        v[(std::size_t(z) * E + y) * E + x] =
            float(3.0 * x * spacing[0] + 1.0 * y * spacing[1] - 2.0 * z * spacing[2]);
  std::vector<std::byte> bytes(v.size() * 4);
  std::memcpy(bytes.data(), v.data(), bytes.size());
  std::vector<std::int8_t> g;
  brickGradients(bytes, codec::VoxelType::kF32, E, spacing, g);
  ASSERT_EQ(g.size(), v.size() * 4);
  const double len = std::sqrt(9.0 + 1.0 + 4.0);
  for (std::size_t i = 0; i < v.size(); ++i) {  // border voxels too (one-sided, still exact)
    EXPECT_NEAR(g[4 * i + 0], 127.0 * 3.0 / len, 0.51) << i;
    EXPECT_NEAR(g[4 * i + 1], 127.0 * 1.0 / len, 0.51) << i;
    EXPECT_NEAR(g[4 * i + 2], 127.0 * -2.0 / len, 0.51) << i;
    EXPECT_EQ(g[4 * i + 3], 127) << i;
  }
}

TEST(BrickGradients, ConstantAndNaNNeighbourhoodsGiveZero) {
  const std::uint32_t E = 4;
  std::vector<std::uint16_t> flat(std::size_t(E) * E * E, 700);
  std::vector<std::byte> bytes(flat.size() * 2);
  std::memcpy(bytes.data(), flat.data(), bytes.size());
  std::vector<std::int8_t> g;
  brickGradients(bytes, codec::VoxelType::kU16, E, {1, 1, 1}, g);
  for (std::int8_t c : g) EXPECT_EQ(c, 0);

  std::vector<float> f(std::size_t(E) * E * E);
  for (std::size_t i = 0; i < f.size(); ++i) f[i] = float(i % E);  // a ramp along x
  f[(1 * E + 1) * E + 1] = std::numeric_limits<float>::quiet_NaN();
  std::vector<std::byte> fb(f.size() * 4);
  std::memcpy(fb.data(), f.data(), fb.size());
  brickGradients(fb, codec::VoxelType::kF32, E, {1, 1, 1}, g);
  const std::size_t nextToNaN = (1 * E + 1) * E + 2;  // reads the NaN along x
  EXPECT_EQ(g[4 * nextToNaN + 3], 0);
  const std::size_t far = (3 * E + 3) * E + 3;
  EXPECT_EQ(g[4 * far + 0], 127);
  EXPECT_EQ(g[4 * far + 3], 127);
}

}  // namespace
}  // namespace volstream::render
