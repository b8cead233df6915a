// Raw importer (options and .nhdr/.mhd sidecars) and the sidecar parser.
#include <zlib.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <numeric>

#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>

#include "sidecar_header.h"
#include "brickstore_testing.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using testing::expectError;

using detail::SidecarEncoding;
using detail::SidecarKind;
using detail::StoredType;

// Calls fn, which must throw Error with `code` and a message containing `fragment`.
// Deterministic values that use each type's range (negative, large, fractional).
template <typename T>
std::vector<T> testValues(std::uint64_t count, std::uint32_t seed = 1) {
  std::vector<T> out(count);
  std::uint32_t s = seed * 2654435761u + 12345u;
  for (auto& v : out) {
    s = s * 1664525u + 1013904223u;
    if constexpr (std::is_same_v<T, float>)
      v = (float(s >> 8) / float(1u << 24) - 0.5f) * 2000.0f;
    else
      v = static_cast<T>(s >> 16);
  }
  return out;
}

// The values as a file with the given byte order would hold them.
template <typename T>
std::vector<std::byte> fileBytes(const std::vector<T>& values, Endian endian) {
  std::vector<std::byte> out(values.size() * sizeof(T));
  const bool reverse = (endian == Endian::kBig) == (std::endian::native == std::endian::little);
  for (std::size_t i = 0; i < values.size(); ++i) {
    std::byte b[sizeof(T)];
    std::memcpy(b, &values[i], sizeof(T));
    if (reverse) std::reverse(b, b + sizeof(T));
    std::memcpy(out.data() + i * sizeof(T), b, sizeof(T));
  }
  return out;
}

template <typename T>
std::vector<std::byte> hostBytes(const std::vector<T>& values) {
  const auto b = std::as_bytes(std::span(values));
  return {b.begin(), b.end()};
}

void writeText(const std::string& path, std::string_view text) {
  testing::writeBytes(path, std::as_bytes(std::span(text.data(), text.size())));
}

void writeGzip(const std::string& path, std::span<const std::byte> bytes) {
  gzFile f = gzopen(path.c_str(), "wb6");
  ASSERT_NE(f, nullptr);
  ASSERT_EQ(gzwrite(f, bytes.data(), unsigned(bytes.size())), int(bytes.size()));
  ASSERT_EQ(gzclose(f), Z_OK);
}

ImportOptions rawOptions(Dims dims, VoxelType type, Endian endian = Endian::kLittle) {
  ImportOptions o;
  o.dims = dims;
  o.type = type;
  o.endian = endian;
  return o;
}

std::unique_ptr<VolumeSource> openRaw(const std::string& path, const ImportOptions& options = {}) {
  return makeRawImporter()->open(path, options);
}

// Reads slabs in a scrambled order with varying sizes; each must equal its
// part of `whole`.
void expectScrambledSlabsMatch(VolumeSource& source, const std::vector<std::byte>& whole) {
  const std::uint64_t nz = source.desc().dims.z, slice = source.desc().sliceBytes();
  std::vector<std::pair<std::uint64_t, std::uint64_t>> reads;
  for (std::uint64_t z = nz; z-- > 0;) reads.push_back({z, 1});  // backwards
  reads.push_back({0, nz});
  for (std::uint64_t z = 0; z < nz; z += 3)
    reads.push_back({z, std::min<std::uint64_t>(3, nz - z)});
  reads.push_back({nz / 2, nz - nz / 2});
  reads.push_back({0, 1});
  for (auto [z0, count] : reads) {
    std::vector<std::byte> part(count * slice);
    source.readSlab(z0, count, part);
    ASSERT_TRUE(std::equal(part.begin(), part.end(), whole.begin() + std::ptrdiff_t(z0 * slice)))
        << "slices " << z0 << "+" << count;
  }
}

// ---------------------------------------------------------------------------
// Raw files described by options.

TEST(RawImporter, RoundTripsEveryTypeInBothByteOrders) {
  testing::TestDir dir;
  const Dims dims{7, 5, 3};
  for (Endian endian : {Endian::kLittle, Endian::kBig}) {
    for (VoxelType type : {VoxelType::kU8, VoxelType::kU16, VoxelType::kI16, VoxelType::kF32}) {
      const std::string label =
          std::string(codec::toString(type)) + (endian == Endian::kBig ? " big" : " little");
      const std::string path = dir.file("vol.raw");
      std::vector<std::byte> want;
      codec::visitVoxelType(type, [&]<typename T>() {
        const auto values = testValues<T>(dims.voxelCount());
        testing::writeBytes(path, fileBytes(values, endian));
        want = hostBytes(values);
      });
      auto source = openRaw(path, rawOptions(dims, type, endian));
      EXPECT_EQ(source->desc().dims, dims) << label;
      EXPECT_EQ(source->desc().type, type) << label;
      EXPECT_EQ(source->desc().format, "raw");
      EXPECT_EQ(source->desc().source, path);
      EXPECT_EQ(source->desc().spacing, (std::array<double, 3>{1, 1, 1}));
      EXPECT_EQ(testing::readWhole(*source), want) << label;
    }
  }
}

TEST(RawImporter, SlabReadsInAnyOrderEqualAWholeRead) {
  testing::TestDir dir;
  const Dims dims{13, 11, 17};
  const auto values = testValues<std::uint16_t>(dims.voxelCount());
  testing::writeBytes(dir.file("v.raw"), fileBytes(values, Endian::kBig));
  auto source = openRaw(dir.file("v.raw"), rawOptions(dims, VoxelType::kU16, Endian::kBig));
  const auto whole = testing::readWhole(*source);
  EXPECT_EQ(whole, hostBytes(values));
  expectScrambledSlabsMatch(*source, whole);
}

TEST(RawImporter, ReadsSingleVoxelThinAndNonPowerOfTwoVolumes) {
  testing::TestDir dir;
  for (Dims dims :
       {Dims{1, 1, 1}, Dims{1, 1, 37}, Dims{37, 1, 1}, Dims{1, 23, 1}, Dims{31, 17, 9}}) {
    const auto values = testValues<float>(dims.voxelCount(), std::uint32_t(dims.x + dims.z));
    testing::writeBytes(dir.file("odd.raw"), fileBytes(values, Endian::kLittle));
    auto source = openRaw(dir.file("odd.raw"), rawOptions(dims, VoxelType::kF32));
    const auto whole = testing::readWhole(*source);
    EXPECT_EQ(whole, hostBytes(values)) << dims.toString();
    expectScrambledSlabsMatch(*source, whole);
  }
}

TEST(RawImporter, SkipsHeaderBytesAndReportsTheSpacingOption) {
  testing::TestDir dir;
  const Dims dims{4, 3, 2};
  const auto values = testValues<std::int16_t>(dims.voxelCount());
  auto bytes = fileBytes(values, Endian::kLittle);
  bytes.insert(bytes.begin(), 100, std::byte{0xee});
  testing::writeBytes(dir.file("h.raw"), bytes);
  ImportOptions o = rawOptions(dims, VoxelType::kI16);
  o.headerBytes = 100;
  o.spacing = std::array<double, 3>{0.25, 0.5, 3.0};
  auto source = openRaw(dir.file("h.raw"), o);
  EXPECT_EQ(source->desc().spacing, (std::array<double, 3>{0.25, 0.5, 3.0}));
  EXPECT_EQ(testing::readWhole(*source), hostBytes(values));
}

TEST(RawImporter, AcceptsFilesItCanDescribeAndNothingElse) {
  testing::TestDir dir;
  auto importer = makeRawImporter();
  EXPECT_EQ(importer->id(), "raw");
  testing::writeBytes(dir.file("a.raw"), std::vector<std::byte>(8));
  EXPECT_TRUE(importer->accepts(dir.file("a.raw"), rawOptions({2, 2, 2}, VoxelType::kU8)));
  EXPECT_TRUE(importer->accepts(dir.file("anything.bin"), rawOptions({2, 2, 2}, VoxelType::kU8)));
  ImportOptions dimsOnly;
  dimsOnly.dims = Dims{2, 2, 2};
  EXPECT_FALSE(importer->accepts(dir.file("a.raw"), dimsOnly));
  EXPECT_FALSE(importer->accepts(dir.file("a.raw"), {}));
  EXPECT_TRUE(importer->accepts(dir.file("x.nhdr"), {}));
  EXPECT_TRUE(importer->accepts(dir.file("X.MHD"), {}));
  writeText(dir.file("a.mhd"),
            "NDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\n"
            "ElementDataFile = a.raw\n");
  EXPECT_TRUE(importer->accepts(dir.file("a.raw"), {}));
  EXPECT_FALSE(importer->accepts(dir.file("scan.nii.gz"), {}));
}

TEST(RawImporter, RejectsWrongDimsForTheFileSizeNamingBothSizes) {
  testing::TestDir dir;
  const std::string path = dir.file("small.raw");
  testing::writeBytes(path, std::vector<std::byte>(1000));
  expectError(
      [&] {
        openRaw(path, rawOptions({10, 10, 10}, VoxelType::kU16));
      },
      Errc::kSizeMismatch, path + ": file has 1000 bytes but 10x10x10 u16 needs 2000 bytes");
  ImportOptions o = rawOptions({10, 10, 10}, VoxelType::kU8);
  o.headerBytes = 16;
  expectError([&] { openRaw(path, o); }, Errc::kSizeMismatch,
              "needs 1000 bytes (+ 16 header bytes)");
  // One byte too many is as wrong as one too few.
  testing::writeBytes(path, std::vector<std::byte>(1001));
  expectError(
      [&] {
        openRaw(path, rawOptions({10, 10, 10}, VoxelType::kU8));
      },
      Errc::kSizeMismatch, "file has 1001 bytes");
}

TEST(RawImporter, RejectsAbsurdDimsBeforeTouchingTheFile) {
  testing::TestDir dir;
  const std::string path = dir.file("tiny.raw");
  testing::writeBytes(path, std::vector<std::byte>(8));
  const std::uint64_t billion = 1000000000;
  expectError(
      [&] {
        openRaw(path, rawOptions({billion, billion, billion}, VoxelType::kF32));
      },
      Errc::kDimensionsTooLarge, "per axis");
  const std::uint64_t axis = std::uint64_t{1} << 20;
  expectError(
      [&] {
        openRaw(path, rawOptions({axis, axis, axis}, VoxelType::kU8));
      },
      Errc::kDimensionsTooLarge, "2^46");
  expectError(
      [&] {
        openRaw(path, rawOptions({0, 2, 2}, VoxelType::kU8));
      },
      Errc::kInvalidArgument, "zero extent");
}

TEST(RawImporter, RejectsAMissingFileOrMissingOptionsNamingThem) {
  testing::TestDir dir;
  const std::string path = dir.file("absent.raw");
  expectError(
      [&] {
        openRaw(path, rawOptions({2, 2, 2}, VoxelType::kU8));
      },
      Errc::kIo, path + ": cannot open");
  testing::writeBytes(path, std::vector<std::byte>(8));
  expectError([&] { openRaw(path); }, Errc::kInvalidArgument,
              path + ": a raw file needs --dims X Y Z and --type");
}

// ---------------------------------------------------------------------------
// Raw files described by sidecars.

TEST(RawImporter, ReadsANrrdHeaderWithItsDataFileRelativeToTheHeader) {
  testing::TestDir dir;
  std::filesystem::create_directories(dir.path() / "sub");
  const Dims dims{6, 5, 4};
  const auto values = testValues<std::int16_t>(dims.voxelCount());
  auto bytes = fileBytes(values, Endian::kBig);
  bytes.insert(bytes.begin(), 10, std::byte{0x55});
  testing::writeBytes(dir.file("sub/vol.raw"), bytes);
  const std::string header = dir.file("sub/vol.nhdr");
  writeText(
      header,
      "NRRD0004\n# written by a test\ntype: short\ndimension: 3\nsizes: 6 5 4\n"
      "spacings: 0.5 0.75 2\nendian: big\nencoding: raw\nbyte skip: 10\ndata file: vol.raw\n");
  auto source = openRaw(header);
  EXPECT_EQ(source->desc().dims, dims);
  EXPECT_EQ(source->desc().type, VoxelType::kI16);
  EXPECT_EQ(source->desc().spacing, (std::array<double, 3>{0.5, 0.75, 2.0}));
  EXPECT_EQ(source->desc().format, "raw");
  EXPECT_EQ(source->desc().source, header);
  const auto whole = testing::readWhole(*source);
  EXPECT_EQ(whole, hostBytes(values));
  expectScrambledSlabsMatch(*source, whole);
}

TEST(RawImporter, ReadsAMetaImageHeaderAndItsDataFile) {
  testing::TestDir dir;
  const Dims dims{9, 7, 5};
  for (bool msb : {false, true}) {
    const auto values = testValues<float>(dims.voxelCount(), msb ? 7 : 3);
    auto bytes = fileBytes(values, msb ? Endian::kBig : Endian::kLittle);
    bytes.insert(bytes.begin(), 32, std::byte{0});
    testing::writeBytes(dir.file("img.dat"), bytes);
    writeText(dir.file("img.mhd"),
              std::string("ObjectType = Image\r\nNDims = 3\r\nBinaryData = True\r\n"
                          "BinaryDataByteOrderMSB = ") +
                  (msb ? "True" : "False") +
                  "\r\nCompressedData = False\r\nTransformMatrix = 1 0 0 0 1 0 0 0 1\r\n"
                  "ElementSpacing = 1.5 1.5 3\r\nDimSize = 9 7 5\r\nHeaderSize = 32\r\n"
                  "ElementType = MET_FLOAT\r\nElementDataFile = img.dat\r\n");
    auto source = openRaw(dir.file("img.mhd"));
    EXPECT_EQ(source->desc().dims, dims);
    EXPECT_EQ(source->desc().type, VoxelType::kF32);
    EXPECT_EQ(source->desc().spacing, (std::array<double, 3>{1.5, 1.5, 3.0}));
    EXPECT_EQ(testing::readWhole(*source), hostBytes(values)) << "MSB " << msb;
  }
}

TEST(RawImporter, OpensARawFileThroughTheSidecarBesideIt) {
  testing::TestDir dir;
  const auto values = testValues<std::uint16_t>(3 * 4 * 5);
  testing::writeBytes(dir.file("scan.raw"), fileBytes(values, Endian::kLittle));
  writeText(dir.file("scan.nhdr"),
            "NRRD0005\ntype: uint16\ndimension: 3\nsizes: 3 4 5\nendian: little\nencoding: raw\n"
            "data file: scan.raw\n");
  auto source = openRaw(dir.file("scan.raw"));
  EXPECT_EQ(source->desc().dims, (Dims{3, 4, 5}));
  EXPECT_EQ(testing::readWhole(*source), hostBytes(values));
  // Explicit options win over the sidecar.
  auto asU8 = openRaw(dir.file("scan.raw"), rawOptions({6, 4, 5}, VoxelType::kU8));
  EXPECT_EQ(asU8->desc().type, VoxelType::kU8);
  // A sidecar naming another file is not silently used for this one.
  testing::writeBytes(dir.file("other.raw"), fileBytes(values, Endian::kLittle));
  writeText(dir.file("scan.nhdr"),
            "NRRD0005\ntype: uint16\ndimension: 3\nsizes: 3 4 5\nendian: little\nencoding: raw\n"
            "data file: other.raw\n");
  expectError([&] { openRaw(dir.file("scan.raw")); }, Errc::kInvalidArgument,
              "describes 'other.raw', not this file");
}

TEST(RawImporter, ReadsGzipEncodedNrrdDataInAnyOrder) {
  testing::TestDir dir;
  const Dims dims{11, 7, 13};
  const auto values = testValues<std::uint16_t>(dims.voxelCount());
  auto bytes = fileBytes(values, Endian::kBig);
  bytes.insert(bytes.begin(), 5, std::byte{1});  // byte skip counts decompressed bytes
  writeGzip(dir.file("v.raw.gz"), bytes);
  writeText(dir.file("v.nhdr"),
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 11 7 13\nendian: big\nencoding: gzip\n"
            "byte skip: 5\ndata file: v.raw.gz\n");
  auto source = openRaw(dir.file("v.nhdr"));
  const auto whole = testing::readWhole(*source);
  EXPECT_EQ(whole, hostBytes(values));
  expectScrambledSlabsMatch(*source, whole);
}

TEST(RawImporter, RejectsTruncatedGzipNrrdDataNamingTheSlice) {
  testing::TestDir dir;
  const Dims dims{64, 64, 16};
  const auto values = testValues<std::uint16_t>(dims.voxelCount());
  writeGzip(dir.file("v.raw.gz"), fileBytes(values, Endian::kLittle));
  auto gz = testing::readBytes(dir.file("v.raw.gz"));
  gz.resize(gz.size() / 2);
  testing::writeBytes(dir.file("v.raw.gz"), gz);
  writeText(dir.file("v.nhdr"),
            "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 64 64 16\nendian: little\n"
            "encoding: gzip\ndata file: v.raw.gz\n");
  auto source = openRaw(dir.file("v.nhdr"));
  expectError([&] { testing::readWhole(*source); }, Errc::kTruncated,
              dir.file("v.raw.gz") + ": truncated gzip stream at slice ");
}

TEST(RawImporter, WidensInt8AndNarrowsDoubleFromSidecars) {
  testing::TestDir dir;
  const std::vector<std::int8_t> i8{-128, -1, 0, 1, 127, 42};
  testing::writeBytes(dir.file("i8.raw"), fileBytes(i8, Endian::kLittle));
  writeText(dir.file("i8.nhdr"),
            "NRRD0004\ntype: signed char\ndimension: 3\nsizes: 3 2 1\nencoding: raw\n"
            "data file: i8.raw\n");
  auto s8 = openRaw(dir.file("i8.nhdr"));
  ASSERT_EQ(s8->desc().type, VoxelType::kI16);
  EXPECT_EQ(testing::readWhole(*s8), hostBytes(std::vector<std::int16_t>{-128, -1, 0, 1, 127, 42}));

  const std::vector<double> f64{-1.5, 0.0, 1e300, -1e300, 3.25, 1e-3};
  testing::writeBytes(dir.file("d.raw"), fileBytes(f64, Endian::kBig));
  writeText(dir.file("d.mhd"),
            "NDims = 3\nDimSize = 2 3 1\nElementType = MET_DOUBLE\nBinaryDataByteOrderMSB = True\n"
            "ElementDataFile = d.raw\n");
  auto sd = openRaw(dir.file("d.mhd"));
  ASSERT_EQ(sd->desc().type, VoxelType::kF32);
  const auto got = testing::readWhole(*sd);
  std::vector<float> f(6);
  std::memcpy(f.data(), got.data(), got.size());
  EXPECT_EQ(f[0], -1.5f);
  EXPECT_EQ(f[1], 0.0f);
  EXPECT_TRUE(std::isinf(f[2]) && f[2] > 0);  // beyond float's range: saturates
  EXPECT_TRUE(std::isinf(f[3]) && f[3] < 0);
  EXPECT_EQ(f[4], 3.25f);
  EXPECT_EQ(f[5], float(1e-3));
}

TEST(RawImporter, ByteSkipMinusOneReadsTheVoxelsAtTheEndOfTheFile) {
  testing::TestDir dir;
  const auto values = testValues<std::uint8_t>(4 * 4 * 4);
  auto bytes = fileBytes(values, Endian::kLittle);
  bytes.insert(bytes.begin(), 77, std::byte{9});
  testing::writeBytes(dir.file("tail.raw"), bytes);
  writeText(dir.file("tail.nhdr"),
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\nbyte skip: -1\n"
            "data file: tail.raw\n");
  EXPECT_EQ(testing::readWhole(*openRaw(dir.file("tail.nhdr"))), hostBytes(values));
}

TEST(RawImporter, RejectsASidecarWhoseDataFileIsMissingOrTheWrongSize) {
  testing::TestDir dir;
  const std::string header = dir.file("lost.nhdr");
  writeText(header,
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n"
            "data file: nothere.raw\n");
  expectError([&] { openRaw(header); }, Errc::kIo,
              header + ": data file 'nothere.raw' does not exist");
  testing::writeBytes(dir.file("nothere.raw"), std::vector<std::byte>(60));
  expectError([&] { openRaw(header); }, Errc::kSizeMismatch,
              dir.file("nothere.raw") + ": file has 60 bytes but 4x4x4 u8 needs 64 bytes");
  writeText(header,
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: gzip\n"
            "data file: nothere.raw\n");
  expectError([&] { openRaw(header); }, Errc::kCorruptCompression, "gzip magic");
}

TEST(RawImporter, RejectsUnknownSidecarFieldValuesNamingTheAcceptedOnes) {
  testing::TestDir dir;
  testing::writeBytes(dir.file("d.raw"), std::vector<std::byte>(8));
  const std::string header = dir.file("d.nhdr");
  writeText(header,
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: rot13\n"
            "data file: d.raw\n");
  expectError([&] { openRaw(header); }, Errc::kBadHeader,
              header + ":5: unknown encoding 'rot13' (accepted: raw, gzip)");
}

TEST(RawImporter, IsChosenByARegistryOnlyAfterFormatsThatKnowTheFile) {
  testing::TestDir dir;
  ImporterRegistry registry;
  registry.add(makeNiftiImporter());
  registry.add(makeRawImporter());
  testing::writeBytes(dir.file("r.bin"), std::vector<std::byte>(8));
  EXPECT_EQ(registry.open(dir.file("r.bin"), rawOptions({2, 2, 2}, VoxelType::kU8))->desc().format,
            "raw");
  expectError([&] { registry.open(dir.file("r.bin")); }, Errc::kUnknownFormat, "tried nifti, raw");
}

// ---------------------------------------------------------------------------
// The sidecar parser on its own.

detail::SidecarHeader parseNrrd(std::string_view text) {
  return detail::parseSidecarHeader(text, "h.nhdr", SidecarKind::kNrrd);
}
detail::SidecarHeader parseMeta(std::string_view text) {
  return detail::parseSidecarHeader(text, "h.mhd", SidecarKind::kMetaImage);
}

TEST(SidecarHeader, KindFollowsTheExtension) {
  EXPECT_EQ(detail::sidecarKindForPath("a/b.nhdr"), SidecarKind::kNrrd);
  EXPECT_EQ(detail::sidecarKindForPath("B.NHDR"), SidecarKind::kNrrd);
  EXPECT_EQ(detail::sidecarKindForPath("c.mhd"), SidecarKind::kMetaImage);
  EXPECT_EQ(detail::sidecarKindForPath("c.raw"), std::nullopt);
  EXPECT_EQ(detail::sidecarKindForPath("nhdr"), std::nullopt);
}

TEST(SidecarHeader, ParsesANrrdHeaderIgnoringCommentsKeyValuesAndOtherFields) {
  const auto h = parseNrrd(
      "NRRD0005\r\n# comment\r\ncontent: test volume\r\nkey:=value: with colon\r\n"
      "type: float\r\ndimension: 3\r\nspace: left-posterior-superior\r\nsizes: 10 20 30\r\n"
      "space directions: (0.5,0,0) (0,-0.25,0) (0,0,3)\r\nkinds: domain domain domain\r\n"
      "endian: little\r\nencoding: gz\r\ndata file: my data.raw.gz\r\n\r\n"
      "anything after the blank line is data\r\n");
  EXPECT_EQ(h.dims, (Dims{10, 20, 30}));
  EXPECT_EQ(h.stored, StoredType::kF32);
  EXPECT_EQ(h.endian, Endian::kLittle);
  EXPECT_EQ(h.encoding, SidecarEncoding::kGzip);
  EXPECT_EQ(h.spacing, (std::array<double, 3>{0.5, 0.25, 3.0}));
  EXPECT_EQ(h.dataFile, "my data.raw.gz");
  EXPECT_EQ(h.headerBytes, std::optional<std::uint64_t>(0));
}

TEST(SidecarHeader, ReadsLowerDimensionalAndSingletonAxesAsVolumes) {
  const auto h2 = parseNrrd(
      "NRRD0004\ntype: uchar\ndimension: 2\nsizes: 5 6\nspacings: 2 3\n"
      "encoding: raw\ndata file: x\n");
  EXPECT_EQ(h2.dims, (Dims{5, 6, 1}));
  EXPECT_EQ(h2.spacing, (std::array<double, 3>{2, 3, 1}));
  const auto h4 = parseMeta(
      "NDims = 4\nDimSize = 5 6 7 1\nElementType = MET_USHORT\n"
      "ElementSpacing = 1 2 3 1\nElementDataFile = x.raw\n");
  EXPECT_EQ(h4.dims, (Dims{5, 6, 7}));
  EXPECT_EQ(h4.stored, StoredType::kU16);
  EXPECT_EQ(h4.endian, Endian::kLittle);
}

TEST(SidecarHeader, ParsesAMetaImageHeaderUpToItsDataFile) {
  const auto h = parseMeta(
      "ObjectType = Image\nNDims = 3\nDimSize = 3 4 5\nElementSize = 0.5 0.5 0.5\n"
      "ElementByteOrderMSB = True\nHeaderSize = -1\nElementType = MET_SHORT\n"
      "ElementDataFile = vol.raw\nthis line is not parsed\n");
  EXPECT_EQ(h.dims, (Dims{3, 4, 5}));
  EXPECT_EQ(h.stored, StoredType::kI16);
  EXPECT_EQ(h.endian, Endian::kBig);
  EXPECT_EQ(h.spacing, (std::array<double, 3>{0.5, 0.5, 0.5}));
  EXPECT_EQ(h.headerBytes, std::nullopt);
  EXPECT_EQ(h.encoding, SidecarEncoding::kRaw);
  EXPECT_EQ(h.dataFile, "vol.raw");
}

TEST(SidecarHeader, ReplacesUnusableSpacingsWithOne) {
  const auto h = parseNrrd(
      "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\n"
      "spacings: nan 0 -2.5\nencoding: raw\ndata file: x\n");
  EXPECT_EQ(h.spacing, (std::array<double, 3>{1.0, 1.0, 2.5}));
  const auto m = parseMeta(
      "NDims = 3\nDimSize = 2 2 2\nElementSpacing = inf 1e-3 0\n"
      "ElementType = MET_UCHAR\nElementDataFile = x\n");
  EXPECT_EQ(m.spacing, (std::array<double, 3>{1.0, 1e-3, 1.0}));
}

struct BadHeader {
  SidecarKind kind;
  std::string text;
  Errc code;
  std::string fragment;
};

TEST(SidecarHeader, RejectsUnknownFieldValuesWithTheAcceptedOnes) {
  const std::string nrrd = "NRRD0004\ndimension: 3\nsizes: 2 2 2\ndata file: x\n";
  const std::string meta = "NDims = 3\nDimSize = 2 2 2\n";
  const BadHeader cases[] = {
      {SidecarKind::kNrrd, nrrd + "type: uchar\nencoding: zip\n", Errc::kBadHeader,
       "h.nhdr:6: unknown encoding 'zip' (accepted: raw, gzip)"},
      {SidecarKind::kNrrd, nrrd + "type: uchar\nencoding: bzip2\n", Errc::kUnsupportedType,
       "encoding 'bzip2' is not supported (supported: raw, gzip)"},
      {SidecarKind::kNrrd, nrrd + "type: ushort\nencoding: raw\nendian: middle\n", Errc::kBadHeader,
       "h.nhdr:7: unknown endian 'middle' (accepted: little, big)"},
      {SidecarKind::kNrrd, nrrd + "type: quaternion\nencoding: raw\n", Errc::kBadHeader,
       "h.nhdr:5: unknown type 'quaternion' (accepted: uint8"},
      {SidecarKind::kNrrd, nrrd + "type: int32\nencoding: raw\nendian: little\n",
       Errc::kUnsupportedType, "type 'int32' is not supported (supported: uint8"},
      {SidecarKind::kMetaImage, meta + "ElementType = MET_INT\nElementDataFile = x\n",
       Errc::kUnsupportedType, "h.mhd:3: unsupported ElementType 'MET_INT' (supported: MET_UCHAR"},
      {SidecarKind::kMetaImage, meta + "ElementType = float\nElementDataFile = x\n",
       Errc::kBadHeader, "unknown ElementType 'float'"},
      {SidecarKind::kMetaImage, meta + "BinaryDataByteOrderMSB = Maybe\n", Errc::kBadHeader,
       "h.mhd:3: BinaryDataByteOrderMSB = 'Maybe': expected True or False"},
      {SidecarKind::kMetaImage,
       meta + "BinaryDataByteOrderMSB = True\nElementByteOrderMSB = False\n", Errc::kBadHeader,
       "h.mhd:4: BinaryDataByteOrderMSB and ElementByteOrderMSB disagree"},
      {SidecarKind::kMetaImage, meta + "ObjectType = Mesh\n", Errc::kUnsupportedType,
       "ObjectType 'Mesh' is not supported (only Image)"},
  };
  for (const BadHeader& c : cases)
    expectError(
        [&] {
          detail::parseSidecarHeader(c.text, c.kind == SidecarKind::kNrrd ? "h.nhdr" : "h.mhd",
                                     c.kind);
        },
        c.code, c.fragment, c.text);
}

TEST(SidecarHeader, RejectsMalformedHeadersNamingTheLine) {
  const std::string ok = "type: uchar\nencoding: raw\ndata file: x\n";
  const BadHeader cases[] = {
      {SidecarKind::kNrrd, "", Errc::kBadHeader, "h.nhdr: empty file"},
      {SidecarKind::kNrrd, "P5\n2 2\n", Errc::kBadHeader,
       "h.nhdr:1: not a NRRD header: the first line is 'P5'"},
      {SidecarKind::kNrrd, "NRRD0009\n", Errc::kBadHeader, "expected NRRD0001 to NRRD0005"},
      {SidecarKind::kNrrd, "NRRD0004\nsizes 2 2 2\n", Errc::kBadHeader,
       "h.nhdr:2: expected 'field: value'"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 2 2\nsizes: 2 2 2\n" + ok,
       Errc::kBadHeader, "h.nhdr:4: field 'sizes' appears twice (first on line 3)"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\n" + ok, Errc::kBadHeader,
       "missing required field 'sizes'"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 2\n" + ok, Errc::kBadHeader,
       "h.nhdr:3: sizes lists 2 extents for 3 axes"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 two 2\n" + ok, Errc::kBadHeader,
       "sizes: 'two' is not a valid extent"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 0 2\n" + ok, Errc::kBadHeader,
       "extent 0 is not positive"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 99\n", Errc::kBadHeader,
       "dimension '99' is not an axis count from 1 to 16"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 4\nsizes: 3 2 2 2\n" + ok, Errc::kUnsupportedType,
       "axis 4 has size 2: only scalar 3D volumes"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 1000000000 1000000000 1000000000\n" + ok,
       Errc::kDimensionsTooLarge, "h.nhdr: dimensions 1000000000x1000000000x1000000000 exceed"},
      {SidecarKind::kNrrd,
       "NRRD0004\ndimension: 3\nsizes: 2 2 2\ntype: short\nencoding: raw\n"
       "data file: x\n",
       Errc::kBadHeader, "missing field 'endian', required for type 'short'"},
      {SidecarKind::kNrrd,
       "NRRD0004\ndimension: 3\nsizes: 2 2 2\ntype: uchar\nencoding: raw\n"
       "data file: LIST\n",
       Errc::kUnsupportedType, "data split over several files is not supported"},
      {SidecarKind::kNrrd,
       "NRRD0004\ndimension: 3\nsizes: 2 2 2\ntype: uchar\nencoding: raw\n"
       "data file: slice%03d.raw 0 9 1\n",
       Errc::kUnsupportedType, "data split over several files"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 2 2\n" + ok + "line skip: 3\n",
       Errc::kUnsupportedType, "line skip '3' is not supported"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 2 2\n" + ok + "byte skip: -7\n",
       Errc::kBadHeader, "byte skip '-7' is not a byte count"},
      {SidecarKind::kNrrd,
       "NRRD0004\ndimension: 3\nsizes: 2 2 2\ntype: uchar\nencoding: gzip\n"
       "byte skip: -1\ndata file: x\n",
       Errc::kBadHeader, "byte skip -1 is only valid with raw encoding"},
      {SidecarKind::kNrrd, "NRRD0004\ndimension: 3\nsizes: 2 2 2\n" + ok + "spacings: 1 1\n",
       Errc::kBadHeader, "spacings lists 2 values for 3 axes"},
      {SidecarKind::kNrrd,
       "NRRD0004\ndimension: 3\nsizes: 2 2 2\n" + ok + "space directions: (1,0,0) (0,1 (0,0,1)\n",
       Errc::kBadHeader, "space directions: '(0,1' is not a vector"},
      {SidecarKind::kMetaImage, "NDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\n",
       Errc::kBadHeader, "h.mhd: missing required field 'ElementDataFile'"},
      {SidecarKind::kMetaImage, "NDims 3\n", Errc::kBadHeader, "h.mhd:1: expected 'Key = Value'"},
      {SidecarKind::kMetaImage,
       "NDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\n"
       "ElementDataFile = LOCAL\n",
       Errc::kUnsupportedType, "h.mhd:4: ElementDataFile = LOCAL"},
      {SidecarKind::kMetaImage, "NDims = 3\nCompressedData = True\n", Errc::kUnsupportedType,
       "CompressedData = True (zlib-compressed voxels) is not supported"},
      {SidecarKind::kMetaImage, "NDims = 3\nElementNumberOfChannels = 3\n", Errc::kUnsupportedType,
       "ElementNumberOfChannels '3' is not supported"},
      {SidecarKind::kMetaImage,
       "NDims = 3\nDimSize = 2 2 2000000\nElementType = MET_UCHAR\n"
       "ElementDataFile = x\n",
       Errc::kDimensionsTooLarge, "per axis"},
  };
  for (const BadHeader& c : cases)
    expectError(
        [&] {
          detail::parseSidecarHeader(c.text, c.kind == SidecarKind::kNrrd ? "h.nhdr" : "h.mhd",
                                     c.kind);
        },
        c.code, c.fragment, c.text);
}

TEST(SidecarHeader, RejectsOversizedTextBeforeParsing) {
  const std::string huge(detail::kMaxSidecarBytes + 1, 'x');
  expectError([&] { parseNrrd(huge); }, Errc::kBadHeader, "h.nhdr: header is 1048577 bytes");
}

}  // namespace
}  // namespace volstream::brickstore
