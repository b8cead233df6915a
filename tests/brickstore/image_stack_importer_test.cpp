#include <algorithm>
#include <cstring>
#include <filesystem>
#include <functional>
#include <initializer_list>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include <OpenImageIO/imageio.h>
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>

#include "brickstore_testing.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using testing::expectError;

// Voxel values that differ along every axis, so a transposed or reordered read
// cannot pass. Channels past 0 hold other values, to show only channel 0 is read.
double voxelValue(int x, int y, int z, int channel) {
  return double(x) + 7.0 * y + 31.0 * z + 100.0 * channel;
}

template <typename T>
T typedValue(int x, int y, int z, int channel) {
  const double v = voxelValue(x, y, z, channel);
  if constexpr (std::is_floating_point_v<T>) {
    return T(v * 0.25 - 3.0);  // fractional and negative, exact in half and float
  } else if constexpr (std::is_signed_v<T>) {
    return T(int(v) * 37 - 2000);
  } else if constexpr (sizeof(T) == 2) {
    return T(int(v) * 211);  // beyond 8 bits
  } else {
    return T(int(v) % 256);
  }
}

template <typename T>
std::vector<T> slicePixels(int w, int h, int z, int channels) {
  std::vector<T> px;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < channels; ++c) px.push_back(typedValue<T>(x, y, z, c));
  return px;
}

/// Writes `pixels` (of type `type`) to `path`, converting to `fileType`.
template <typename T>
void writeImage(const std::string& path, int w, int h, int channels, OIIO::TypeDesc type,
                const std::vector<T>& pixels, OIIO::TypeDesc fileType = OIIO::TypeUnknown) {
  auto out = OIIO::ImageOutput::create(path);
  if (!out) throw std::runtime_error(path + ": " + OIIO::geterror());
  const OIIO::ImageSpec spec(w, h, channels, fileType == OIIO::TypeUnknown ? type : fileType);
  if (!out->open(path, spec) || !out->write_image(type, pixels.data()) || !out->close())
    throw std::runtime_error(path + ": " + out->geterror());
}

/// Writes a w x h x d stack of generated slices named by `name(z)`.
template <typename T>
void writeStack(const std::function<std::string(int)>& name, int w, int h, int d,
                OIIO::TypeDesc type, int channels = 1,
                OIIO::TypeDesc fileType = OIIO::TypeUnknown) {
  for (int z = 0; z < d; ++z)
    writeImage(name(z), w, h, channels, type, slicePixels<T>(w, h, z, channels), fileType);
}

template <typename T>
void expectVoxels(VolumeSource& source, int w, int h, int d, int zOffset = 0) {
  ASSERT_EQ(source.desc().dims, (Dims{std::uint64_t(w), std::uint64_t(h), std::uint64_t(d)}));
  const std::vector<std::byte> bytes = testing::readWhole(source);
  ASSERT_EQ(bytes.size(), std::size_t(w) * h * d * sizeof(T));
  std::vector<T> v(bytes.size() / sizeof(T));
  std::memcpy(v.data(), bytes.data(), bytes.size());
  std::size_t i = 0;
  for (int z = 0; z < d; ++z)
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x, ++i)
        ASSERT_EQ(v[i], typedValue<T>(x, y, z + zOffset, 0)) << "at " << x << "," << y << "," << z;
}

std::function<std::string(int)> numbered(const testing::TestDir& dir, const std::string& stem,
                                         const std::string& ext) {
  return [&dir, stem, ext](int z) { return dir.file(fmt::format("{}{:04}.{}", stem, z, ext)); };
}

/// Writes a 5x3x4 stack, opens it as a directory and as a pattern, checks every voxel.
template <typename T>
void roundTrip(const std::string& ext, OIIO::TypeDesc type, VoxelType want,
               OIIO::TypeDesc fileType = OIIO::TypeUnknown) {
  testing::TestDir dir;
  writeStack<T>(numbered(dir, "slice_", ext), 5, 3, 4, type, 1, fileType);
  auto importer = makeImageStackImporter();
  for (const std::string& input : {dir.path().string(), dir.file("slice_%04d." + ext)}) {
    SCOPED_TRACE(input);
    ASSERT_TRUE(importer->accepts(input, {}));
    auto source = importer->open(input, {});
    EXPECT_EQ(source->desc().type, want);
    EXPECT_EQ(source->desc().format, "image-stack");
    EXPECT_EQ(source->desc().source, input);
    EXPECT_EQ(source->desc().spacing, (std::array{1.0, 1.0, 1.0}));
    EXPECT_FALSE(source->desc().background);
    expectVoxels<T>(*source, 5, 3, 4);
  }
}

TEST(ImageStack, Reads8BitPngsAsU8) {
  roundTrip<std::uint8_t>("png", OIIO::TypeDesc::UINT8, VoxelType::kU8);
}
TEST(ImageStack, Reads8BitTiffsAsU8) {
  roundTrip<std::uint8_t>("tif", OIIO::TypeDesc::UINT8, VoxelType::kU8);
}
TEST(ImageStack, Reads16BitPngsAsU16) {
  roundTrip<std::uint16_t>("png", OIIO::TypeDesc::UINT16, VoxelType::kU16);
}
TEST(ImageStack, Reads16BitTiffsAsU16) {
  roundTrip<std::uint16_t>("tiff", OIIO::TypeDesc::UINT16, VoxelType::kU16);
}
TEST(ImageStack, ReadsSigned16BitTiffsAsI16) {
  roundTrip<std::int16_t>("tif", OIIO::TypeDesc::INT16, VoxelType::kI16);
}
TEST(ImageStack, ReadsFloatTiffsAsF32) {
  roundTrip<float>("tif", OIIO::TypeDesc::FLOAT, VoxelType::kF32);
}
TEST(ImageStack, ReadsHalfFloatTiffsAsF32) {
  roundTrip<float>("tif", OIIO::TypeDesc::FLOAT, VoxelType::kF32, OIIO::TypeDesc::HALF);
}

TEST(ImageStack, OrdersDirectoryFilesNaturally) {
  testing::TestDir dir;
  // Unpadded numbers: plain string order would put s10 before s2.
  writeStack<std::uint8_t>([&](int z) { return dir.file(fmt::format("s{}.png", z + 1)); }, 3, 2, 12,
                           OIIO::TypeDesc::UINT8);
  testing::writeBytes(dir.file("notes.txt"), {});  // not an image: ignored
  auto source = makeImageStackImporter()->open(dir.path().string(), {});
  expectVoxels<std::uint8_t>(*source, 3, 2, 12);
}

TEST(ImageStack, PatternStartsAtOneWhenZeroIsAbsent) {
  testing::TestDir dir;
  for (int z = 1; z <= 3; ++z)
    writeImage(dir.file(fmt::format("img{}.png", z)), 4, 2, 1, OIIO::TypeDesc::UINT8,
               slicePixels<std::uint8_t>(4, 2, z, 1));
  auto source = makeImageStackImporter()->open(dir.file("img%d.png"), {});
  expectVoxels<std::uint8_t>(*source, 4, 2, 3, /*zOffset=*/1);
}

TEST(ImageStack, PatternStopsAtAGapWithNothingCloseBehindIt) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint8_t>(name, 2, 2, 3, OIIO::TypeDesc::UINT8);
  writeImage(name(40), 2, 2, 1, OIIO::TypeDesc::UINT8, slicePixels<std::uint8_t>(2, 2, 0, 1));
  auto source = makeImageStackImporter()->open(dir.file("s_%04d.png"), {});
  EXPECT_EQ(source->desc().dims.z, 3u);
}

TEST(ImageStack, TakesChannelZeroOfMultiChannelImages) {
  testing::TestDir dir;
  writeStack<std::uint8_t>(numbered(dir, "rgb_", "png"), 4, 3, 2, OIIO::TypeDesc::UINT8, 3);
  writeStack<std::uint16_t>(numbered(dir, "rgba_", "tif"), 4, 3, 2, OIIO::TypeDesc::UINT16, 4);
  auto rgb = makeImageStackImporter()->open(dir.file("rgb_%04d.png"), {});
  expectVoxels<std::uint8_t>(*rgb, 4, 3, 2);
  auto rgba = makeImageStackImporter()->open(dir.file("rgba_%04d.tif"), {});
  expectVoxels<std::uint16_t>(*rgba, 4, 3, 2);
}

TEST(ImageStack, ReadsSinglePixelSlicesAndASingleSlice) {
  testing::TestDir dir;
  writeStack<std::uint16_t>(numbered(dir, "p_", "png"), 1, 1, 9, OIIO::TypeDesc::UINT16);
  writeStack<float>(numbered(dir, "one_", "tif"), 6, 5, 1, OIIO::TypeDesc::FLOAT);
  auto pixels = makeImageStackImporter()->open(dir.file("p_%04d.png"), {});
  expectVoxels<std::uint16_t>(*pixels, 1, 1, 9);
  auto one = makeImageStackImporter()->open(dir.file("one_%04d.tif"), {});
  expectVoxels<float>(*one, 6, 5, 1);
}

TEST(ImageStack, ReadsThePagesOfAMultiPageTiffAsSlices) {
  testing::TestDir dir;
  const std::string path = dir.file("pages.tif");
  auto out = OIIO::ImageOutput::create(path);
  ASSERT_TRUE(out && out->supports("multiimage") && out->supports("appendsubimage"));
  const OIIO::ImageSpec spec(5, 4, 1, OIIO::TypeDesc::UINT16);
  for (int z = 0; z < 3; ++z) {
    ASSERT_TRUE(out->open(path, spec,
                          z == 0 ? OIIO::ImageOutput::Create : OIIO::ImageOutput::AppendSubimage))
        << out->geterror();
    ASSERT_TRUE(
        out->write_image(OIIO::TypeDesc::UINT16, slicePixels<std::uint16_t>(5, 4, z, 1).data()));
  }
  ASSERT_TRUE(out->close());
  auto importer = makeImageStackImporter();
  ASSERT_TRUE(importer->accepts(path, {}));
  auto source = importer->open(path, {});
  expectVoxels<std::uint16_t>(*source, 5, 4, 3);
}

TEST(ImageStack, ReadsSlabsInAnyOrderAsTheWholeVolume) {
  testing::TestDir dir;
  writeStack<std::uint16_t>(numbered(dir, "s_", "png"), 3, 4, 7, OIIO::TypeDesc::UINT16);
  auto source = makeImageStackImporter()->open(dir.path().string(), {});
  const std::vector<std::byte> whole = testing::readWhole(*source);
  const std::size_t slice = source->desc().sliceBytes();
  std::vector<std::uint64_t> order{6, 0, 3, 5, 1, 4, 2};
  std::vector<std::byte> parts(whole.size());
  for (std::uint64_t z : order) source->readSlab(z, 1, std::span(parts).subspan(z * slice, slice));
  EXPECT_EQ(parts, whole);
  source->readSlab(4, 3, std::span(parts).subspan(4 * slice, 3 * slice));
  source->readSlab(0, 4, std::span(parts).first(4 * slice));
  EXPECT_EQ(parts, whole);
}

TEST(ImageStack, SpacingOptionOverridesTheDefault) {
  testing::TestDir dir;
  writeStack<std::uint8_t>(numbered(dir, "s_", "png"), 2, 2, 2, OIIO::TypeDesc::UINT8);
  ImportOptions options;
  options.spacing = std::array{0.5, 0.5, 2.0};
  EXPECT_EQ(makeImageStackImporter()->open(dir.path().string(), options)->desc().spacing,
            (std::array{0.5, 0.5, 2.0}));
}

TEST(ImageStack, RejectsAPatternStackWithAMissingSlice) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint8_t>(name, 2, 2, 6, OIIO::TypeDesc::UINT8);
  std::filesystem::remove(name(3));
  const std::string pattern = dir.file("s_%04d.png");
  expectError([&] { makeImageStackImporter()->open(pattern, {}); }, Errc::kMissingSlice,
              {pattern, "slice 3 (" + name(3) + ") is missing but slice 4 exists"});
}

TEST(ImageStack, RejectsADirectoryStackWithAMissingSlice) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint8_t>(name, 2, 2, 6, OIIO::TypeDesc::UINT8);
  std::filesystem::remove(name(3));
  expectError([&] { makeImageStackImporter()->open(dir.path().string(), {}); }, Errc::kMissingSlice,
              {dir.path().string(), "slice 3 (s_0003.png) is missing but slice 4 exists"});
}

TEST(ImageStack, RejectsTwoFilesWithTheSameSliceNumber) {
  testing::TestDir dir;
  for (const char* n : {"s1.png", "s01.png"})
    writeImage(dir.file(n), 2, 2, 1, OIIO::TypeDesc::UINT8, slicePixels<std::uint8_t>(2, 2, 0, 1));
  expectError([&] { makeImageStackImporter()->open(dir.path().string(), {}); },
              Errc::kInvalidArgument, {"s01.png and s1.png both have slice number 1"});
}

TEST(ImageStack, RejectsASliceOfAnotherSize) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint8_t>(name, 6, 4, 5, OIIO::TypeDesc::UINT8);
  writeImage(name(3), 6, 5, 1, OIIO::TypeDesc::UINT8, slicePixels<std::uint8_t>(6, 5, 3, 1));
  expectError([&] { makeImageStackImporter()->open(dir.path().string(), {}); },
              Errc::kInconsistentSlices, {name(3), "slice 3 is 6x5, expected 6x4"});
}

TEST(ImageStack, RejectsASliceOfAnotherPixelTypeOrChannelCount) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint8_t>(name, 3, 3, 3, OIIO::TypeDesc::UINT8);
  writeImage(name(2), 3, 3, 1, OIIO::TypeDesc::UINT16, slicePixels<std::uint16_t>(3, 3, 2, 1));
  expectError([&] { makeImageStackImporter()->open(dir.path().string(), {}); },
              Errc::kInconsistentSlices, {name(2), "slice 2 is uint16, expected uint8"});

  writeImage(name(2), 3, 3, 1, OIIO::TypeDesc::UINT8, slicePixels<std::uint8_t>(3, 3, 2, 1));
  writeImage(name(1), 3, 3, 3, OIIO::TypeDesc::UINT8, slicePixels<std::uint8_t>(3, 3, 1, 3));
  expectError([&] { makeImageStackImporter()->open(dir.path().string(), {}); },
              Errc::kInconsistentSlices, {name(1), "slice 1 has 3 channels, expected 1"});
}

TEST(ImageStack, RejectsASliceThatIsNotAnImage) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint8_t>(name, 2, 2, 3, OIIO::TypeDesc::UINT8);
  const std::string junk = "certainly not a PNG";
  testing::writeBytes(name(1), std::as_bytes(std::span(junk.data(), junk.size())));
  try {
    makeImageStackImporter()->open(dir.path().string(), {});
    ADD_FAILURE() << "a garbage slice was accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kBadHeader) << e.what();
    const std::string what = e.what();
    const std::string prefix = name(1) + ": not a readable image: ";
    EXPECT_TRUE(what.starts_with(prefix)) << what;
    EXPECT_GT(what.size(), prefix.size()) << "OIIO's reason is missing: " << what;
  }
}

TEST(ImageStack, RejectsASliceWhosePixelsAreCutOffWhenReadingIt) {
  testing::TestDir dir;
  auto name = numbered(dir, "s_", "png");
  writeStack<std::uint16_t>(name, 64, 64, 3, OIIO::TypeDesc::UINT16);
  // Half a PNG keeps its header, so open() succeeds and the read must fail.
  const std::vector<std::byte> bytes = testing::readBytes(name(1));
  testing::writeBytes(name(1), std::span(bytes).first(bytes.size() / 2));
  auto source = makeImageStackImporter()->open(dir.path().string(), {});
  std::vector<std::byte> slice(source->desc().sliceBytes());
  source->readSlab(0, 1, slice);
  expectError([&] { source->readSlab(1, 1, slice); }, Errc::kIo,
              {name(1) + ": cannot read slice 1: "});
  source->readSlab(2, 1, slice);  // the source stays usable
}

TEST(ImageStack, RejectsUnsupportedPixelTypes) {
  testing::TestDir dir;
  const std::string path = dir.file("wide.tif");
  writeImage(path, 2, 2, 1, OIIO::TypeDesc::UINT32, std::vector<std::uint32_t>{1, 2, 3, 4});
  expectError([&] { makeImageStackImporter()->open(path, {}); }, Errc::kUnsupportedType,
              {path, "pixel type uint is not supported"});
}

TEST(ImageStack, RejectsAnEmptyDirectoryAndAPatternWithoutFiles) {
  testing::TestDir dir;
  expectError([&] { makeImageStackImporter()->open(dir.path().string(), {}); }, Errc::kMissingSlice,
              {dir.path().string(), "holds no .tif, .tiff or .png files"});
  const std::string pattern = dir.file("s_%04d.png");
  expectError([&] { makeImageStackImporter()->open(pattern, {}); }, Errc::kMissingSlice,
              {pattern, "no slice found", "s_0000.png", "s_0001.png"});
}

TEST(ImageStack, AcceptsImageDirectoriesPatternsAndImageFiles) {
  testing::TestDir dir;
  testing::TestDir empty;
  writeStack<std::uint8_t>(numbered(dir, "s_", "TIF"), 2, 2, 1, OIIO::TypeDesc::UINT8);
  auto importer = makeImageStackImporter();
  EXPECT_TRUE(importer->accepts(dir.path().string(), {}));
  EXPECT_FALSE(importer->accepts(empty.path().string(), {}));
  EXPECT_TRUE(importer->accepts("stack/slice_%04d.png", {}));
  EXPECT_TRUE(importer->accepts("stack/slice%d.tif", {}));
  EXPECT_TRUE(importer->accepts("100%%/slice%3d.tif", {}));
  EXPECT_FALSE(importer->accepts("stack/slice_%s.raw", {}));
  EXPECT_FALSE(importer->accepts("stack/%d_%d.raw", {}));
  EXPECT_TRUE(importer->accepts("pages.tiff", {}));
  EXPECT_FALSE(importer->accepts("scan.nii.gz", {}));
  EXPECT_FALSE(importer->accepts("cloud.vdb", {}));
}

TEST(ImageStack, IsWhatTheBuiltinRegistryOpensStacksWith) {
  testing::TestDir dir;
  writeStack<std::uint8_t>(numbered(dir, "s_", "png"), 2, 2, 2, OIIO::TypeDesc::UINT8);
  const ImporterRegistry registry = ImporterRegistry::withBuiltins();
  EXPECT_EQ(registry.open(dir.path().string())->desc().format, "image-stack");
  EXPECT_EQ(registry.open(dir.file("s_%04d.png"))->desc().format, "image-stack");
}

}  // namespace
}  // namespace volstream::brickstore
