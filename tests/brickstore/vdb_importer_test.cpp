#include <algorithm>
#include <cstring>
#include <filesystem>
#include <functional>
#include <initializer_list>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <openvdb/io/File.h>
#include <openvdb/openvdb.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>

#include "brickstore_testing.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using testing::expectError;

using openvdb::Coord;

// An odd-sized box with a negative and a positive min corner coordinate, so that
// swapping axes, or forgetting the min corner, shows up as wrong values.
constexpr int kMinX = -3, kMinY = 2, kMinZ = 5;
constexpr int kNx = 7, kNy = 5, kNz = 9;
constexpr float kBackground = -1.5f;
constexpr float kInactiveValue = 777.0f;  // stored in inactive voxels; must read as background

float valueAt(int x, int y, int z) {
  return float(x) + 100.0f * float(y) + 10000.0f * float(z);
}

// Inside the box, away from its corners (which keep the active box as intended).
bool isHole(int x, int y, int z) {
  const bool corner = (x == kMinX && y == kMinY && z == kMinZ) ||
                      (x == kMinX + kNx - 1 && y == kMinY + kNy - 1 && z == kMinZ + kNz - 1);
  return !corner && (x + 2 * y + 3 * z) % 4 == 0;
}

std::unique_ptr<Importer> importer() {
  openvdb::initialize();
  return makeVdbImporter();
}

openvdb::FloatGrid::Ptr makeTestGrid(const std::string& name = "density") {
  openvdb::initialize();
  auto grid = openvdb::FloatGrid::create(kBackground);
  grid->setName(name);
  auto transform = openvdb::math::Transform::createLinearTransform(1.0);
  transform->preScale(openvdb::Vec3d(0.5, 0.25, 2.0));
  grid->setTransform(transform);
  auto acc = grid->getAccessor();
  for (int z = kMinZ; z < kMinZ + kNz; ++z)
    for (int y = kMinY; y < kMinY + kNy; ++y)
      for (int x = kMinX; x < kMinX + kNx; ++x) {
        if (isHole(x, y, z))
          acc.setValueOff(Coord(x, y, z), kInactiveValue);
        else
          acc.setValue(Coord(x, y, z), valueAt(x, y, z));
      }
  return grid;
}

void writeVdb(const std::string& path, openvdb::GridPtrVec grids) {
  openvdb::io::File(path).write(grids);
}

std::vector<float> asFloats(const std::vector<std::byte>& bytes) {
  std::vector<float> out(bytes.size() / sizeof(float));
  std::memcpy(out.data(), bytes.data(), out.size() * sizeof(float));
  return out;
}

TEST(VdbImporter, ImportsTheActiveBoxOfTheFirstFloatGridVoxelForVoxel) {
  testing::TestDir dir;
  const std::string path = dir.file("grid.vdb");
  writeVdb(path, {makeTestGrid()});

  auto source = importer()->open(path, {});
  const VolumeDesc& d = source->desc();
  EXPECT_EQ(d.dims, (Dims{kNx, kNy, kNz}));
  EXPECT_EQ(d.type, VoxelType::kF32);
  EXPECT_EQ(d.spacing, (std::array{0.5, 0.25, 2.0}));
  ASSERT_TRUE(d.background);
  EXPECT_EQ(*d.background, double(kBackground));
  EXPECT_EQ(d.format, "vdb");
  EXPECT_EQ(d.source, path);

  const std::vector<float> v = asFloats(testing::readWhole(*source));
  std::size_t i = 0, holes = 0;
  for (int z = kMinZ; z < kMinZ + kNz; ++z)
    for (int y = kMinY; y < kMinY + kNy; ++y)
      for (int x = kMinX; x < kMinX + kNx; ++x, ++i) {
        const float want = isHole(x, y, z) ? kBackground : valueAt(x, y, z);
        holes += isHole(x, y, z);
        ASSERT_EQ(v[i], want) << "at " << x << "," << y << "," << z;
      }
  EXPECT_GT(holes, 0u);
}

TEST(VdbImporter, ReadsSlabsInAnyOrderAsTheWholeVolume) {
  testing::TestDir dir;
  const std::string path = dir.file("grid.vdb");
  writeVdb(path, {makeTestGrid()});
  auto source = importer()->open(path, {});
  const std::vector<std::byte> whole = testing::readWhole(*source);
  const std::size_t slice = source->desc().sliceBytes();

  // Two-slice slabs back to front (the last one holds a single slice).
  std::vector<std::byte> slabs(whole.size());
  for (std::uint64_t z0 = (kNz - 1) / 2 * 2;; z0 -= 2) {
    const std::uint64_t count = std::min<std::uint64_t>(2, kNz - z0);
    source->readSlab(z0, count, std::span(slabs).subspan(z0 * slice, count * slice));
    if (z0 == 0) break;
  }
  EXPECT_EQ(slabs, whole);

  // Single slices in shuffled order, into a buffer that is not float-aligned.
  std::vector<std::uint64_t> order(kNz);
  for (std::uint64_t z = 0; z < kNz; ++z) order[z] = z;
  std::shuffle(order.begin(), order.end(), std::mt19937(7));
  std::vector<std::byte> unaligned(slice + 1);
  for (std::uint64_t z : order) {
    source->readSlab(z, 1, std::span(unaligned).subspan(1));
    EXPECT_TRUE(std::equal(unaligned.begin() + 1, unaligned.end(),
                           whole.begin() + std::ptrdiff_t(z * slice)))
        << "slice " << z;
  }
}

TEST(VdbImporter, ExpandsActiveTilesAndFillsInactiveTilesWithTheBackground) {
  openvdb::initialize();
  auto grid = openvdb::FloatGrid::create(kBackground);
  grid->setName("tiles");
  // Whole 8^3 blocks become tiles, not leaves.
  grid->tree().fill(openvdb::CoordBBox(Coord(0, 0, 0), Coord(15, 15, 15)), 3.0f, true);
  grid->tree().fill(openvdb::CoordBBox(Coord(16, 0, 0), Coord(23, 7, 7)), 9.0f, false);
  grid->tree().setValue(Coord(24, 15, 15), 7.0f);
  ASSERT_GT(grid->tree().activeTileCount(), 0u);
  testing::TestDir dir;
  const std::string path = dir.file("tiles.vdb");
  writeVdb(path, {grid});

  auto source = importer()->open(path, {});
  ASSERT_EQ(source->desc().dims, (Dims{25, 16, 16}));
  const std::vector<float> v = asFloats(testing::readWhole(*source));
  std::size_t i = 0;
  for (int z = 0; z < 16; ++z)
    for (int y = 0; y < 16; ++y)
      for (int x = 0; x < 25; ++x, ++i) {
        const float want = x < 16 ? 3.0f : (x == 24 && y == 15 && z == 15) ? 7.0f : kBackground;
        ASSERT_EQ(v[i], want) << "at " << x << "," << y << "," << z;
      }
}

TEST(VdbImporter, TakesTheFirstFloatGridWhenThereAreSeveral) {
  openvdb::initialize();
  auto labels = openvdb::Int32Grid::create(0);
  labels->setName("labels");
  labels->tree().setValue(Coord(0, 0, 0), 5);
  auto first = openvdb::FloatGrid::create(0.0f);
  first->setName("zeta");  // sorts after "alpha": file order, not name order, decides
  first->tree().setValue(Coord(0, 0, 0), 1.0f);
  auto second = openvdb::FloatGrid::create(0.0f);
  second->setName("alpha");
  second->tree().setValue(Coord(0, 0, 0), 2.0f);
  testing::TestDir dir;
  const std::string path = dir.file("several.vdb");
  writeVdb(path, {labels, first, second});

  auto source = importer()->open(path, {});
  EXPECT_EQ(asFloats(testing::readWhole(*source)), std::vector<float>{1.0f});
}

TEST(VdbImporter, FindsAFloatGridThatSharesItsNameWithAnotherGrid) {
  openvdb::initialize();
  auto ints = openvdb::Int32Grid::create(0);
  ints->setName("density");
  ints->tree().setValue(Coord(0, 0, 0), 5);
  auto floats = openvdb::FloatGrid::create(0.0f);
  floats->setName("density");
  floats->tree().setValue(Coord(0, 0, 0), 4.5f);
  testing::TestDir dir;
  const std::string path = dir.file("same-name.vdb");
  writeVdb(path, {ints, floats});

  auto source = importer()->open(path, {});
  EXPECT_EQ(asFloats(testing::readWhole(*source)), std::vector<float>{4.5f});
}

TEST(VdbImporter, ReadsAGridSavedAsHalfFloat) {
  openvdb::initialize();
  auto grid = openvdb::FloatGrid::create(0.5f);
  grid->setName("half");
  grid->setSaveFloatAsHalf(true);
  // Small integers and halves are exact in half precision.
  for (int z = 0; z < 3; ++z)
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 5; ++x) grid->tree().setValue(Coord(x, y, z), float(x + 8 * y + 64 * z));
  testing::TestDir dir;
  const std::string path = dir.file("half.vdb");
  writeVdb(path, {grid});

  auto source = importer()->open(path, {});
  EXPECT_EQ(*source->desc().background, 0.5);
  const std::vector<float> v = asFloats(testing::readWhole(*source));
  ASSERT_EQ(v.size(), 60u);
  for (std::size_t i = 0; i < v.size(); ++i)
    ASSERT_EQ(v[i], float(i % 5 + 8 * (i / 5 % 4) + 64 * (i / 20))) << i;
}

TEST(VdbImporter, SpacingOptionOverridesTheGridTransform) {
  testing::TestDir dir;
  const std::string path = dir.file("grid.vdb");
  writeVdb(path, {makeTestGrid()});
  ImportOptions options;
  options.spacing = std::array{3.0, 4.0, 5.0};
  EXPECT_EQ(importer()->open(path, options)->desc().spacing, (std::array{3.0, 4.0, 5.0}));
}

TEST(VdbImporter, RejectsAFileWithoutAFloatGrid) {
  openvdb::initialize();
  auto labels = openvdb::Int32Grid::create(0);
  labels->setName("labels");
  labels->tree().setValue(Coord(1, 2, 3), 4);
  auto velocity = openvdb::Vec3SGrid::create();
  velocity->setName("velocity");
  velocity->tree().setValue(Coord(1, 2, 3), openvdb::Vec3s(1, 0, 0));
  testing::TestDir dir;
  const std::string path = dir.file("no-float.vdb");
  writeVdb(path, {labels, velocity});

  expectError([&] { importer()->open(path, {}); }, Errc::kNoFloatGrid,
              {path, "no float grid", "labels (int32)", "velocity (vec3s)"});
}

TEST(VdbImporter, RejectsAFloatGridWithoutActiveVoxels) {
  openvdb::initialize();
  auto empty = openvdb::FloatGrid::create(2.0f);
  empty->setName("empty");
  testing::TestDir dir;
  const std::string path = dir.file("empty.vdb");
  writeVdb(path, {empty});

  expectError([&] { importer()->open(path, {}); }, Errc::kInvalidArgument,
              {path, "float grid 'empty' has no active voxels"});
}

TEST(VdbImporter, RejectsAFileThatIsNotAVdb) {
  testing::TestDir dir;
  const std::string text = dir.file("notes.vdb");
  const std::string words = "this is a text file, not a volume";
  testing::writeBytes(text, std::as_bytes(std::span(words.data(), words.size())));
  expectError([&] { importer()->open(text, {}); }, Errc::kBadHeader, {text, "not an OpenVDB file"});

  const std::string empty = dir.file("empty.vdb");
  testing::writeBytes(empty, {});
  expectError([&] { importer()->open(empty, {}); }, Errc::kBadHeader,
              {empty, "not an OpenVDB file"});
}

TEST(VdbImporter, RejectsATruncatedFileAtEveryLength) {
  openvdb::initialize();
  auto labels = openvdb::Int32Grid::create(0);
  labels->setName("labels");
  labels->tree().setValue(Coord(1, 2, 3), 4);
  testing::TestDir dir;
  const std::string full = dir.file("full.vdb");
  writeVdb(full, {labels, makeTestGrid()});
  const std::vector<std::byte> bytes = testing::readBytes(full);

  const std::string cut = dir.file("cut.vdb");
  auto source = importer();
  for (std::size_t n = 0; n < bytes.size(); n += n < 200 ? 1 : 53) {
    testing::writeBytes(cut, std::span(bytes).first(n));
    try {
      source->open(cut, {});
      ADD_FAILURE() << "a file cut to " << n << " of " << bytes.size() << " bytes was accepted";
    } catch (const Error& e) {
      EXPECT_TRUE(e.errc() == Errc::kTruncated || e.errc() == Errc::kBadHeader)
          << n << ": " << e.what();
      EXPECT_NE(std::string(e.what()).find(cut), std::string::npos) << e.what();
      EXPECT_LT(std::string(e.what()).size(), 400u) << e.what();
    }
  }
  // The last grid's end is the file's end: one byte short is reported as truncation.
  testing::writeBytes(cut, std::span(bytes).first(bytes.size() - 1));
  expectError([&] { source->open(cut, {}); }, Errc::kTruncated,
              {cut, "grid 'density' ends at byte"});
}

TEST(VdbImporter, RejectsAMissingFileWithAnIoError) {
  testing::TestDir dir;
  const std::string path = dir.file("absent.vdb");
  expectError([&] { importer()->open(path, {}); }, Errc::kIo, {path, "cannot open"});
}

TEST(VdbImporter, AcceptsVdbFileNamesOnly) {
  auto vdb = importer();
  EXPECT_TRUE(vdb->accepts("cloud.vdb", {}));
  EXPECT_TRUE(vdb->accepts("/data/CLOUD.VDB", {}));
  EXPECT_FALSE(vdb->accepts("cloud.vdb.gz", {}));
  EXPECT_FALSE(vdb->accepts("scan.nii", {}));
  EXPECT_FALSE(vdb->accepts("vdb", {}));
}

TEST(VdbImporter, IsWhatTheBuiltinRegistryOpensVdbFilesWith) {
  testing::TestDir dir;
  const std::string path = dir.file("grid.vdb");
  writeVdb(path, {makeTestGrid()});
  EXPECT_EQ(ImporterRegistry::withBuiltins().open(path)->desc().format, "vdb");
}

}  // namespace
}  // namespace volstream::brickstore
