// The CPU reference renderer: exact reconstruction at voxel centres, clamping
// like the bricks' aprons, convergence in the step size, trivial transfer
// functions.
#include <volstream/render/reference_renderer.h>

#include <cstring>

#include <gtest/gtest.h>

#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store_access.h>
#include <volstream/render/errc.h>

#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::buildPhantomStore;
using testing::codecs;
using volstream::testing::TestDir;

TEST(ReferenceRenderer, SamplesVoxelsExactlyAtCentresAndClampsOutside) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:12x10x9:u8", 4);
  const ReferenceRenderer ref(*store, codecs());
  std::vector<std::uint8_t> voxels;
  brickstore::readRegion(*store, codecs(), 0, {{0, 0, 0}, {12, 10, 9}},
                         [&](std::uint64_t, std::uint64_t, std::span<const std::byte> b) {
                           const auto* p = reinterpret_cast<const std::uint8_t*>(b.data());
                           voxels.insert(voxels.end(), p, p + b.size());
                         });
  auto at = [&](int x, int y, int z) { return double(voxels[std::size_t((z * 10 + y) * 12 + x)]); };
  EXPECT_DOUBLE_EQ(ref.sample(3, 4, 5), at(3, 4, 5));
  EXPECT_DOUBLE_EQ(ref.sample(3.5, 4, 5), 0.5 * (at(3, 4, 5) + at(4, 4, 5)));
  EXPECT_DOUBLE_EQ(ref.sample(-3, 0, 0), at(0, 0, 0));
  EXPECT_DOUBLE_EQ(ref.sample(20, 9.7, 8.2), at(11, 9, 8));
}

TEST(ReferenceRenderer, ConvergesAsTheStepShrinks) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:32x32x32:u8", 16);
  const ReferenceRenderer ref(*store, codecs());
  const auto tf = *TransferFunctionPresets::builtin().find("grayscale");
  const Camera cam = orbitCamera(worldBox(store->header()), 0, 4);
  const Image a = ref.render(cam, tf, {48, 48, RenderMode::kDvr, 0.5});
  const Image b = ref.render(cam, tf, {48, 48, RenderMode::kDvr, 0.25});
  const Image c = ref.render(cam, tf, {48, 48, RenderMode::kDvr, 0.125});
  const double ab = compareImages(a, c).rmse, bc = compareImages(b, c).rmse;
  EXPECT_LT(bc, ab);  // opacity correction makes step sizes agree ever better
  EXPECT_GT(compareImages(b, c).psnr, 50.0);
}

TEST(ReferenceRenderer, TransparentTransferFunctionGivesAnEmptyImage) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:16x16x16:u8", 8);
  const ReferenceRenderer ref(*store, codecs());
  const auto clear = TransferFunction::fromPoints({{0, {1, 1, 1, 0}}});
  const Image img = ref.render(orbitCamera(worldBox(store->header()), 0, 4), clear, {16, 16});
  for (float v : img.rgba) ASSERT_EQ(v, 0.0f);
}

TEST(ReferenceRenderer, RejectsANaNCamera) {
  TestDir dir;
  auto store = buildPhantomStore(dir, "ml", "phantom:marschner-lobb:8x8x8:u8", 8);
  const ReferenceRenderer ref(*store, codecs());
  Camera c = orbitCamera(worldBox(store->header()), 0, 4);
  c.target.y = NAN;
  EXPECT_THROW(ref.render(c, *TransferFunctionPresets::builtin().find("grayscale"), {8, 8}), Error);
}

}  // namespace
}  // namespace volstream::render
