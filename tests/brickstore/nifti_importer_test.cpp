// NIfTI-1 importer and header parser: files the tests write themselves (plain
// and gzipped, both byte orders) and the mricron templates Debian ships.
#include <zlib.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <limits>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>
#include <volstream/brickstore/volume_stats.h>

#include "nifti_header.h"
#include "brickstore_testing.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using testing::expectError;

const bool kHostLittle = std::endian::native == std::endian::little;

// Appends `v` to `out` at `offset` in the given byte order.
template <typename T>
void put(std::vector<std::byte>& out, std::size_t offset, T v, bool big) {
  std::byte b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  if (big == kHostLittle) std::reverse(b, b + sizeof(T));
  std::memcpy(out.data() + offset, b, sizeof(T));
}

// A NIfTI-1 header written field by field at the offsets of nifti1.h, kept
// independent of the parser under test.
struct NiftiSpec {
  std::array<std::int16_t, 8> dim{3, 1, 1, 1, 1, 1, 1, 1};
  std::int16_t datatype = 2;
  std::int16_t bitpix = 8;
  std::array<float, 8> pixdim{1, 1, 1, 1, 1, 1, 1, 1};
  float voxOffset = 352;
  float sclSlope = 0;
  float sclInter = 0;
  std::uint8_t xyztUnits = 2;  // millimetres
  std::int32_t sizeofHdr = 348;
  std::string magic = std::string("n+1\0", 4);
  bool big = false;

  std::vector<std::byte> header() const {
    std::vector<std::byte> h(352);  // 348 + the 4 extension-flag bytes (no extension)
    put(h, 0, sizeofHdr, big);
    for (int i = 0; i < 8; ++i) put(h, 40 + 2 * std::size_t(i), dim[std::size_t(i)], big);
    put(h, 70, datatype, big);
    put(h, 72, bitpix, big);
    for (int i = 0; i < 8; ++i) put(h, 76 + 4 * std::size_t(i), pixdim[std::size_t(i)], big);
    put(h, 108, voxOffset, big);
    put(h, 112, sclSlope, big);
    put(h, 116, sclInter, big);
    h[123] = std::byte{xyztUnits};
    std::memcpy(h.data() + 344, magic.data(), 4);
    return h;
  }

  void setDims(Dims d) {
    dim[1] = std::int16_t(d.x);
    dim[2] = std::int16_t(d.y);
    dim[3] = std::int16_t(d.z);
  }
};

template <typename T>
std::vector<T> testValues(std::uint64_t count, std::uint32_t seed = 1) {
  std::vector<T> out(count);
  std::uint32_t s = seed * 2654435761u + 99u;
  for (auto& v : out) {
    s = s * 1664525u + 1013904223u;
    if constexpr (std::is_floating_point_v<T>)
      v = T((double(s >> 8) / double(1u << 24) - 0.5) * 500.0);
    else
      v = static_cast<T>(s >> 16);
  }
  return out;
}

template <typename T>
std::vector<std::byte> fileBytes(const std::vector<T>& values, bool big) {
  std::vector<std::byte> out(values.size() * sizeof(T));
  for (std::size_t i = 0; i < values.size(); ++i) put(out, i * sizeof(T), values[i], big);
  return out;
}

template <typename T>
std::vector<std::byte> hostBytes(const std::vector<T>& values) {
  const auto b = std::as_bytes(std::span(values));
  return {b.begin(), b.end()};
}

// Header (padded with junk to vox_offset) followed by the voxel bytes.
std::vector<std::byte> niftiFile(const NiftiSpec& spec, const std::vector<std::byte>& voxels) {
  std::vector<std::byte> out = spec.header();
  if (spec.voxOffset > 352) out.resize(std::size_t(spec.voxOffset), std::byte{0xab});
  out.insert(out.end(), voxels.begin(), voxels.end());
  return out;
}

void writeGzip(const std::string& path, std::span<const std::byte> bytes) {
  gzFile f = gzopen(path.c_str(), "wb6");
  ASSERT_NE(f, nullptr);
  ASSERT_EQ(gzwrite(f, bytes.data(), unsigned(bytes.size())), int(bytes.size()));
  ASSERT_EQ(gzclose(f), Z_OK);
}

// The whole decompressed content of a gzip file, read with zlib directly.
std::vector<std::byte> gunzipWhole(const std::string& path) {
  std::vector<std::byte> out;
  gzFile f = gzopen(path.c_str(), "rb");
  if (!f) return out;
  std::vector<std::byte> buf(1 << 20);
  int n;
  while ((n = gzread(f, buf.data(), unsigned(buf.size()))) > 0)
    out.insert(out.end(), buf.begin(), buf.begin() + n);
  gzclose(f);
  return out;
}

std::unique_ptr<VolumeSource> openNifti(const std::string& path, const ImportOptions& o = {}) {
  return makeNiftiImporter()->open(path, o);
}

void expectScrambledSlabsMatch(VolumeSource& source, const std::vector<std::byte>& whole) {
  const std::uint64_t nz = source.desc().dims.z, slice = source.desc().sliceBytes();
  std::vector<std::pair<std::uint64_t, std::uint64_t>> reads;
  for (std::uint64_t z = nz; z-- > 0;) reads.push_back({z, 1});
  for (std::uint64_t z = 0; z < nz; z += 2)
    reads.push_back({z, std::min<std::uint64_t>(2, nz - z)});
  reads.push_back({nz / 2, nz - nz / 2});
  reads.push_back({0, nz});
  for (auto [z0, count] : reads) {
    std::vector<std::byte> part(count * slice);
    source.readSlab(z0, count, part);
    ASSERT_TRUE(std::equal(part.begin(), part.end(), whole.begin() + std::ptrdiff_t(z0 * slice)))
        << "slices " << z0 << "+" << count;
  }
}

struct TypeCase {
  std::int16_t code;
  VoxelType type;
};
constexpr TypeCase kNativeTypes[] = {
    {2, VoxelType::kU8}, {4, VoxelType::kI16}, {512, VoxelType::kU16}, {16, VoxelType::kF32}};

// ---------------------------------------------------------------------------

TEST(NiftiImporter, RoundTripsEveryNativeDatatypeInBothByteOrdersPlainAndGzipped) {
  testing::TestDir dir;
  const Dims dims{9, 6, 5};
  for (bool gz : {false, true})
    for (bool big : {false, true})
      for (const TypeCase& t : kNativeTypes) {
        const std::string label = fmt::format("type {} big {} gz {}", t.code, big, gz);
        NiftiSpec spec;
        spec.setDims(dims);
        spec.datatype = t.code;
        spec.big = big;
        spec.pixdim = {1, 0.5f, 0.75f, 2.5f, 1, 1, 1, 1};
        std::vector<std::byte> want, file;
        codec::visitVoxelType(t.type, [&]<typename T>() {
          const auto values = testValues<T>(dims.voxelCount(), std::uint32_t(t.code));
          want = hostBytes(values);
          file = niftiFile(spec, fileBytes(values, big));
        });
        const std::string path = dir.file(gz ? "v.nii.gz" : "v.nii");
        if (gz)
          writeGzip(path, file);
        else
          testing::writeBytes(path, file);
        auto source = openNifti(path);
        EXPECT_EQ(source->desc().dims, dims) << label;
        EXPECT_EQ(source->desc().type, t.type) << label;
        EXPECT_EQ(source->desc().spacing, (std::array<double, 3>{0.5, 0.75, 2.5})) << label;
        EXPECT_EQ(source->desc().format, "nifti");
        EXPECT_EQ(source->desc().source, path);
        EXPECT_EQ(testing::readWhole(*source), want) << label;
      }
}

TEST(NiftiImporter, SlabReadsInAnyOrderEqualAWholeReadPlainAndGzipped) {
  testing::TestDir dir;
  const Dims dims{17, 13, 11};
  NiftiSpec spec;
  spec.setDims(dims);
  spec.datatype = 4;
  const auto values = testValues<std::int16_t>(dims.voxelCount());
  const auto file = niftiFile(spec, fileBytes(values, false));
  testing::writeBytes(dir.file("a.nii"), file);
  writeGzip(dir.file("a.nii.gz"), file);
  for (const char* name : {"a.nii", "a.nii.gz"}) {
    auto source = openNifti(dir.file(name));
    const auto whole = testing::readWhole(*source);
    EXPECT_EQ(whole, hostBytes(values)) << name;
    expectScrambledSlabsMatch(*source, whole);
  }
}

TEST(NiftiImporter, DetectsGzipByItsMagicBytesNotItsName) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({4, 4, 4});
  const auto values = testValues<std::uint8_t>(64);
  const auto file = niftiFile(spec, hostBytes(values));
  writeGzip(dir.file("compressed.nii"), file);
  testing::writeBytes(dir.file("plain.nii.gz"), file);
  EXPECT_EQ(testing::readWhole(*openNifti(dir.file("compressed.nii"))), hostBytes(values));
  EXPECT_EQ(testing::readWhole(*openNifti(dir.file("plain.nii.gz"))), hostBytes(values));
}

TEST(NiftiImporter, ReadsSingleVoxelThinAndFourDimensionalSingletonVolumes) {
  testing::TestDir dir;
  struct Case {
    std::array<std::int16_t, 8> dim;
    Dims want;
  };
  const Case cases[] = {
      {{3, 1, 1, 1, 1, 1, 1, 1}, {1, 1, 1}},   {{3, 1, 1, 37, 1, 1, 1, 1}, {1, 1, 37}},
      {{3, 31, 7, 3, 1, 1, 1, 1}, {31, 7, 3}}, {{4, 5, 3, 7, 1, 1, 1, 1}, {5, 3, 7}},
      {{2, 5, 3, 0, 0, 0, 0, 0}, {5, 3, 1}},   {{5, 2, 2, 2, 1, 1, 9, 9}, {2, 2, 2}},
  };
  for (const Case& c : cases) {
    NiftiSpec spec;
    spec.dim = c.dim;
    spec.datatype = 16;
    const auto values = testValues<float>(c.want.voxelCount(), std::uint32_t(c.want.z));
    writeGzip(dir.file("odd.nii.gz"), niftiFile(spec, fileBytes(values, false)));
    auto source = openNifti(dir.file("odd.nii.gz"));
    EXPECT_EQ(source->desc().dims, c.want);
    const auto whole = testing::readWhole(*source);
    EXPECT_EQ(whole, hostBytes(values)) << c.want.toString();
    expectScrambledSlabsMatch(*source, whole);
  }
}

TEST(NiftiImporter, HonoursVoxOffsetPastHeaderExtensions) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({3, 3, 3});
  spec.voxOffset = 1024;
  const auto values = testValues<std::uint8_t>(27);
  auto file = niftiFile(spec, hostBytes(values));
  file[348] = std::byte{1};  // extension flag set; the bytes up to vox_offset are skipped
  testing::writeBytes(dir.file("ext.nii"), file);
  writeGzip(dir.file("ext.nii.gz"), file);
  EXPECT_EQ(testing::readWhole(*openNifti(dir.file("ext.nii"))), hostBytes(values));
  EXPECT_EQ(testing::readWhole(*openNifti(dir.file("ext.nii.gz"))), hostBytes(values));
}

TEST(NiftiImporter, AppliesSclSlopeAndInterAsFloatAndIgnoresIdentityOrZeroSlope) {
  testing::TestDir dir;
  const std::vector<std::int16_t> values{-300, -1, 0, 1, 2, 32767, -32768, 1234};
  struct Case {
    float slope, inter;
    bool scaled;
  };
  const Case cases[] = {{2.0f, -1.0f, true},
                        {0.5f, 0.0f, true},
                        {1.0f, 100.0f, true},
                        {1.0f, 0.0f, false},
                        {0.0f, 50.0f, false},  // slope 0: no scaling (NIfTI spec)
                        {std::numeric_limits<float>::quiet_NaN(), 3.0f, false},
                        {3.0f, std::numeric_limits<float>::infinity(), true}};
  for (const Case& c : cases) {
    NiftiSpec spec;
    spec.setDims({2, 2, 2});
    spec.datatype = 4;
    spec.sclSlope = c.slope;
    spec.sclInter = c.inter;
    spec.big = true;
    writeGzip(dir.file("s.nii.gz"), niftiFile(spec, fileBytes(values, true)));
    auto source = openNifti(dir.file("s.nii.gz"));
    const auto got = testing::readWhole(*source);
    const std::string label = fmt::format("slope {} inter {}", c.slope, c.inter);
    if (!c.scaled) {
      EXPECT_EQ(source->desc().type, VoxelType::kI16) << label;
      EXPECT_EQ(got, hostBytes(values)) << label;
      continue;
    }
    ASSERT_EQ(source->desc().type, VoxelType::kF32) << label;
    const double inter = std::isfinite(c.inter) ? c.inter : 0.0;  // non-finite inter counts as 0
    std::vector<float> f(values.size());
    std::memcpy(f.data(), got.data(), got.size());
    for (std::size_t i = 0; i < values.size(); ++i)
      EXPECT_EQ(f[i], float(values[i] * double(c.slope) + inter)) << label << " voxel " << i;
  }
}

TEST(NiftiImporter, WidensInt8ToInt16AndNarrowsFloat64ToFloat32) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({2, 2, 1});
  spec.datatype = 256;
  testing::writeBytes(dir.file("i8.nii"),
                      niftiFile(spec, hostBytes(std::vector<std::int8_t>{-128, -2, 0, 127})));
  auto s8 = openNifti(dir.file("i8.nii"));
  EXPECT_EQ(s8->desc().type, VoxelType::kI16);
  EXPECT_EQ(testing::readWhole(*s8), hostBytes(std::vector<std::int16_t>{-128, -2, 0, 127}));

  spec.datatype = 64;
  spec.big = true;
  const std::vector<double> d{0.1, -2.5, 1e39, 65504.0};
  testing::writeBytes(dir.file("f64.nii"), niftiFile(spec, fileBytes(d, true)));
  auto sd = openNifti(dir.file("f64.nii"));
  EXPECT_EQ(sd->desc().type, VoxelType::kF32);
  const auto got = testing::readWhole(*sd);
  std::vector<float> f(4);
  std::memcpy(f.data(), got.data(), got.size());
  EXPECT_EQ(f[0], 0.1f);
  EXPECT_EQ(f[1], -2.5f);
  EXPECT_EQ(f[2], std::numeric_limits<float>::infinity());
  EXPECT_EQ(f[3], 65504.0f);
}

TEST(NiftiImporter, TakesSpacingFromPixdimRepairingUnusableValues) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({2, 2, 2});
  spec.pixdim = {-1, -0.5f, 0.0f, std::numeric_limits<float>::quiet_NaN(), 1, 1, 1, 1};
  testing::writeBytes(dir.file("p.nii"), niftiFile(spec, std::vector<std::byte>(8)));
  EXPECT_EQ(openNifti(dir.file("p.nii"))->desc().spacing, (std::array<double, 3>{0.5, 1, 1}));

  spec.pixdim = {1, 0.001f, 0.002f, 0.004f, 1, 1, 1, 1};
  spec.xyztUnits = 1;  // metres: reported in millimetres
  testing::writeBytes(dir.file("m.nii"), niftiFile(spec, std::vector<std::byte>(8)));
  const auto s = openNifti(dir.file("m.nii"))->desc().spacing;
  EXPECT_NEAR(s[0], 1.0, 1e-6);
  EXPECT_NEAR(s[1], 2.0, 1e-6);
  EXPECT_NEAR(s[2], 4.0, 1e-6);

  ImportOptions o;
  o.spacing = std::array<double, 3>{7, 8, 9};
  EXPECT_EQ(openNifti(dir.file("m.nii"), o)->desc().spacing, (std::array<double, 3>{7, 8, 9}));
}

TEST(NiftiImporter, ReadsHdrImgPairs) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({3, 2, 2});
  spec.datatype = 512;
  spec.magic = std::string("ni1\0", 4);
  spec.voxOffset = 0;
  const auto values = testValues<std::uint16_t>(12);
  auto header = spec.header();
  header.resize(348);
  testing::writeBytes(dir.file("pair.hdr"), header);
  testing::writeBytes(dir.file("pair.img"), fileBytes(values, false));
  auto importer = makeNiftiImporter();
  EXPECT_TRUE(importer->accepts(dir.file("pair.hdr"), {}));
  EXPECT_EQ(testing::readWhole(*openNifti(dir.file("pair.hdr"))), hostBytes(values));
  std::filesystem::remove(dir.file("pair.img"));
  expectError([&] { openNifti(dir.file("pair.hdr")); }, Errc::kIo,
              dir.file("pair.hdr") + ": image file " + dir.file("pair") + ".img does not exist");
}

TEST(NiftiImporter, AcceptsNiftiNamesAndContentsButNotOtherFiles) {
  testing::TestDir dir;
  auto importer = makeNiftiImporter();
  EXPECT_EQ(importer->id(), "nifti");
  EXPECT_TRUE(importer->accepts("missing.nii", {}));
  EXPECT_TRUE(importer->accepts("MISSING.NII.GZ", {}));
  EXPECT_FALSE(importer->accepts("phantom:cloud:8x8x8", {}));
  EXPECT_FALSE(importer->accepts(dir.path().string(), {}));
  NiftiSpec spec;
  writeGzip(dir.file("no-extension"), niftiFile(spec, std::vector<std::byte>(1)));
  EXPECT_TRUE(importer->accepts(dir.file("no-extension"), {}));
  testing::writeBytes(dir.file("vol.raw"), std::vector<std::byte>(4096));
  EXPECT_FALSE(importer->accepts(dir.file("vol.raw"), {}));
}

// ---------------------------------------------------------------------------
// Bad input.

TEST(NiftiImporter, RejectsTruncatedGzipNamingTheFileAndSlice) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({64, 64, 20});
  spec.datatype = 16;
  const auto values = testValues<float>(64 * 64 * 20);
  const std::string path = dir.file("cut.nii.gz");
  writeGzip(path, niftiFile(spec, fileBytes(values, false)));
  auto gz = testing::readBytes(path);
  gz.resize(gz.size() / 2);
  testing::writeBytes(path, gz);
  auto source = openNifti(path);  // the header is intact
  expectError([&] { testing::readWhole(*source); }, Errc::kTruncated,
              path + ": truncated gzip stream at slice ");
  // Slices before the cut still read, also after the failure.
  std::vector<std::byte> first(source->desc().sliceBytes());
  source->readSlab(0, 1, first);
  EXPECT_TRUE(std::equal(first.begin(), first.end(), hostBytes(values).begin()));
}

TEST(NiftiImporter, RejectsAGzipStreamThatEndsBeforeTheLastVoxel) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({8, 8, 8});
  const std::string path = dir.file("short.nii.gz");
  writeGzip(path, niftiFile(spec, std::vector<std::byte>(8 * 8 * 5)));  // a complete stream
  auto source = openNifti(path);
  expectError([&] { testing::readWhole(*source); }, Errc::kTruncated,
              path + ": gzip data ends at slice 5");
}

TEST(NiftiImporter, RejectsACorruptGzipStream) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({32, 32, 32});
  const std::string path = dir.file("bad.nii.gz");
  writeGzip(path, niftiFile(spec, hostBytes(testValues<std::uint8_t>(32 * 32 * 32))));
  auto gz = testing::readBytes(path);
  for (std::size_t i = gz.size() / 2; i < gz.size() / 2 + 64; ++i) gz[i] ^= std::byte{0x5a};
  testing::writeBytes(path, gz);
  auto source = openNifti(path);
  expectError([&] { testing::readWhole(*source); }, Errc::kCorruptCompression,
              path + ": corrupt gzip stream at slice ");
}

TEST(NiftiImporter, RejectsUnsupportedDatatypesNamingThem) {
  testing::TestDir dir;
  const std::string path = dir.file("t.nii");
  const std::pair<std::int16_t, std::string> cases[] = {
      {32,
       "NIfTI datatype 32 (complex64) is not supported (supported: uint8, int16, uint16, "
       "float32"},
      {128, "NIfTI datatype 128 (rgb24) is not supported"},
      {8, "NIfTI datatype 8 (int32) is not supported"},
      {0, "NIfTI datatype 0 (unknown) is not supported"},
      {999, "NIfTI datatype 999 (unknown)"},
  };
  for (const auto& [code, fragment] : cases) {
    NiftiSpec spec;
    spec.datatype = code;
    testing::writeBytes(path, niftiFile(spec, std::vector<std::byte>(16)));
    expectError([&] { openNifti(path); }, Errc::kUnsupportedType, path + ": " + fragment);
  }
}

TEST(NiftiImporter, RejectsBadDimFieldsNamingTheField) {
  testing::TestDir dir;
  const std::string path = dir.file("d.nii");
  struct Case {
    std::array<std::int16_t, 8> dim;
    Errc code;
    std::string fragment;
  };
  const Case cases[] = {
      {{0, 4, 4, 4, 1, 1, 1, 1}, Errc::kBadHeader, "NIfTI dim[0] is 0; expected 1 to 7"},
      {{8, 4, 4, 4, 1, 1, 1, 1}, Errc::kBadHeader, "NIfTI dim[0] is 8"},
      {{-3, 4, 4, 4, 1, 1, 1, 1}, Errc::kBadHeader, "NIfTI dim[0] is -3"},
      {{3, 4, 0, 4, 1, 1, 1, 1}, Errc::kBadHeader, "NIfTI dim[2] is 0; extents must be positive"},
      {{3, 4, 4, -2, 1, 1, 1, 1}, Errc::kBadHeader, "NIfTI dim[3] is -2"},
      {{4, 4, 4, 4, 5, 1, 1, 1},
       Errc::kUnsupportedType,
       "NIfTI dim[4] is 5: data with more than 3 dimensions"},
  };
  for (const Case& c : cases) {
    NiftiSpec spec;
    spec.dim = c.dim;
    testing::writeBytes(path, niftiFile(spec, std::vector<std::byte>(64)));
    expectError([&] { openNifti(path); }, c.code, path + ": " + c.fragment);
  }
}

TEST(NiftiImporter, RejectsATruncatedHeaderPlainOrGzipped) {
  testing::TestDir dir;
  auto header = NiftiSpec{}.header();
  header.resize(200);
  testing::writeBytes(dir.file("h.nii"), header);
  writeGzip(dir.file("h.nii.gz"), header);
  for (const char* name : {"h.nii", "h.nii.gz"})
    expectError([&] { openNifti(dir.file(name)); }, Errc::kTruncated,
                dir.file(name) + ": truncated NIfTI header: 200 bytes, a NIfTI-1 header has 348");
  testing::writeBytes(dir.file("empty.nii"), {});
  expectError([&] { openNifti(dir.file("empty.nii")); }, Errc::kTruncated, "0 bytes");
  expectError([&] { openNifti(dir.file("absent.nii")); }, Errc::kIo, "absent.nii: cannot open");
}

TEST(NiftiImporter, RejectsAFileShorterThanItsVoxelsBeforeReading) {
  testing::TestDir dir;
  NiftiSpec spec;
  spec.setDims({4, 4, 4});
  spec.datatype = 4;
  const std::string path = dir.file("short.nii");
  testing::writeBytes(path, niftiFile(spec, std::vector<std::byte>(100)));
  expectError([&] { openNifti(path); }, Errc::kTruncated,
              path + ": file has 452 bytes but 4x4x4 i16 needs 128 bytes (+ 352 header bytes)");
  // The largest header NIfTI-1 can express (int16 dims) on a tiny file fails
  // the same way, without allocating anything like its 32767^3 voxels.
  spec.setDims({32767, 32767, 32767});
  spec.datatype = 16;
  testing::writeBytes(path, niftiFile(spec, std::vector<std::byte>(100)));
  expectError([&] { openNifti(path); }, Errc::kTruncated, "32767x32767x32767 f32 needs");
}

TEST(NiftiImporter, RejectsOtherFormatsAndBadFieldsWithTheReason) {
  testing::TestDir dir;
  const std::string path = dir.file("x.nii");
  struct Case {
    std::function<void(NiftiSpec&)> edit;
    std::string fragment;
  };
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const Case cases[] = {
      {[](NiftiSpec& s) { s.magic = std::string(4, '\0'); },
       "bad NIfTI-1 magic '\\x00\\x00\\x00\\x00' (expected 'n+1' or 'ni1'; ANALYZE 7.5"},
      {[](NiftiSpec& s) { s.magic = "n+2\n"; }, "bad NIfTI-1 magic 'n+2\\x0a'"},
      {[](NiftiSpec& s) { s.sizeofHdr = 540; },
       "NIfTI-2 headers (sizeof_hdr 540) are not supported"},
      {[](NiftiSpec& s) { s.sizeofHdr = 1234; }, "not a NIfTI-1 file: sizeof_hdr is 1234"},
      {[](NiftiSpec& s) { s.voxOffset = -16; }, "NIfTI vox_offset -16 is not a byte offset"},
      {[=](NiftiSpec& s) { s.voxOffset = nan; }, "NIfTI vox_offset nan is not a byte offset"},
      {[](NiftiSpec& s) { s.voxOffset = 400.5f; }, "NIfTI vox_offset 400.5 is not a byte offset"},
      {[](NiftiSpec& s) { s.voxOffset = 1e30f; }, "NIfTI vox_offset 1.00000001504"},
      {[](NiftiSpec& s) { s.voxOffset = 100; },
       "NIfTI vox_offset 100 points into the 348-byte header"},
  };
  for (const Case& c : cases) {
    NiftiSpec spec;
    c.edit(spec);
    auto file = spec.header();
    file.resize(2048);
    testing::writeBytes(path, file);
    expectError([&] { openNifti(path); }, Errc::kBadHeader, path + ": " + c.fragment);
  }
}

TEST(NiftiHeader, DetectsTheByteOrderFromSizeofHdr) {
  for (bool big : {false, true}) {
    NiftiSpec spec;
    spec.big = big;
    spec.setDims({300, 2, 1000});
    spec.datatype = 512;
    spec.voxOffset = 496;
    const auto h = detail::parseNiftiHeader(spec.header(), "h.nii");
    EXPECT_EQ(h.endian, big ? Endian::kBig : Endian::kLittle);
    EXPECT_EQ(h.dims, (Dims{300, 2, 1000}));
    EXPECT_EQ(h.stored, detail::StoredType::kU16);
    EXPECT_EQ(h.type, VoxelType::kU16);
    EXPECT_EQ(h.voxOffset, 496u);
    EXPECT_FALSE(h.scale);
    EXPECT_FALSE(h.separateImageFile);
  }
  EXPECT_EQ(detail::niftiDatatypeName(1792), "complex128");
}

// ---------------------------------------------------------------------------
// The mricron templates (Debian package mricron-data, installed by scripts/setup).

struct Template {
  const char* file;
  Dims dims;
  VoxelType type;
  double spacing;
  double min, max;  // measured once, and checked again below against an independent read
};

constexpr const char* kTemplateDir = "/usr/share/mricron/templates/";

class MricronTemplate : public ::testing::TestWithParam<Template> {};

TEST_P(MricronTemplate, ReadsWithItsDimsTypeSpacingAndValues) {
  const Template& t = GetParam();
  const std::string path = std::string(kTemplateDir) + t.file;
  ASSERT_TRUE(std::filesystem::exists(path))
      << path << " is missing: run scripts/setup (it installs the Debian package mricron-data)";

  auto source = openNifti(path);
  const VolumeDesc& d = source->desc();
  EXPECT_EQ(d.dims, t.dims);
  EXPECT_EQ(d.type, t.type);
  EXPECT_EQ(d.spacing, (std::array<double, 3>{t.spacing, t.spacing, t.spacing}));
  EXPECT_EQ(d.format, "nifti");

  // Independent read: gunzip the whole file with zlib, take vox_offset from the
  // raw header bytes (these files are little endian), slice out the voxels.
  const auto raw = gunzipWhole(path);
  ASSERT_GE(raw.size(), 352u);
  float voxOffset;
  std::memcpy(&voxOffset, raw.data() + 108, 4);
  ASSERT_TRUE(kHostLittle);
  const std::size_t begin = std::size_t(voxOffset);
  ASSERT_EQ(raw.size(), begin + d.totalBytes());
  const std::vector<std::byte> expected(raw.begin() + std::ptrdiff_t(begin), raw.end());

  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  codec::visitVoxelType(d.type, [&]<typename T>() {
    for (std::size_t i = 0; i < expected.size(); i += sizeof(T)) {
      T v;
      std::memcpy(&v, expected.data() + i, sizeof(T));
      lo = std::min(lo, double(v));
      hi = std::max(hi, double(v));
    }
  });
  EXPECT_EQ(lo, t.min);
  EXPECT_NEAR(hi, t.max, 1e-4);

  // Streamed in small slabs (the bounded-memory path), the voxels are identical.
  std::vector<std::byte> streamed;
  streamed.reserve(d.totalBytes());
  forEachSlab(*source, 3 * d.sliceBytes() + 1,
              [&](std::uint64_t, std::uint64_t, std::span<const std::byte> bytes) {
                streamed.insert(streamed.end(), bytes.begin(), bytes.end());
              });
  EXPECT_TRUE(streamed == expected);

  const VolumeStats stats = computeVolumeStats(*source);
  EXPECT_EQ(stats.min, lo);
  EXPECT_EQ(stats.max, hi);
  EXPECT_EQ(stats.nanCount, 0u);

  // A backwards read after the stream has reached the end re-opens it.
  std::vector<std::byte> slice(d.sliceBytes());
  const std::uint64_t z = d.dims.z / 2;
  source->readSlab(z, 1, slice);
  EXPECT_TRUE(std::equal(slice.begin(), slice.end(),
                         expected.begin() + std::ptrdiff_t(z * d.sliceBytes())));
}

INSTANTIATE_TEST_SUITE_P(
    NiftiImporter, MricronTemplate,
    ::testing::Values(
        Template{"ch2better.nii.gz", {301, 370, 316}, VoxelType::kU8, 0.5, 0, 130},
        Template{
            "inia19-t1-brain.nii.gz", {168, 206, 128}, VoxelType::kF32, 0.5, 0, 383.175537109375},
        Template{"aal.nii.gz", {181, 217, 181}, VoxelType::kU8, 1.0, 0, 116}),
    [](const auto& info) {
      std::string name = info.param.file;
      name = name.substr(0, name.find('.'));
      std::replace(name.begin(), name.end(), '-', '_');
      return name;
    });

}  // namespace
}  // namespace volstream::brickstore
