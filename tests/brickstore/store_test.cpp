// A store that is damaged in any way is rejected with a specific error, and a
// damaged payload is caught on read, never returned.
#include <volstream/brickstore/store.h>

#include <cmath>
#include <cstring>
#include <filesystem>

#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store_access.h>

#include "store_format.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

class StoreFile : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = dir_.file("good.vbs");
    auto src = makePhantomSource({PhantomKind::kSheppLogan, {40, 36, 30}, VoxelType::kU16});
    BuildOptions o;
    o.brickSize = 8;
    buildStore(*src, path_, o, codec::CodecRegistry::withBuiltins());
    good_ = testing::readBytes(path_);
    o.storeVersion = 1;
    const std::string p1 = dir_.file("good-v1.vbs");
    buildStore(*src, p1, o, codec::CodecRegistry::withBuiltins());
    version1_ = testing::readBytes(p1);
    std::filesystem::remove(p1);  // the directory holds the good store alone
  }

  // Writes `bytes` as a new file and expects Store::open to fail with `code`
  // and a message containing `fragment`.
  void expectOpenFails(const std::vector<std::byte>& bytes, Errc code,
                       const std::string& fragment) {
    const std::string p = dir_.file("bad.vbs");
    testing::writeBytes(p, bytes);
    try {
      Store::open(p);
      ADD_FAILURE() << "opened a store that should fail with " << fragment;
    } catch (const Error& e) {
      EXPECT_EQ(e.errc(), code) << e.what();
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
      EXPECT_EQ(std::string(e.what()).rfind(p, 0), 0u) << "message names the file: " << e.what();
    }
  }

  format::Footer footer(const std::vector<std::byte>& b) {
    return format::parseFooter(std::span(b).last(format::kFooterSize), "x");
  }
  std::vector<format::Section> sections(const std::vector<std::byte>& b) {
    const auto f = footer(b);
    return format::parseSections(
        std::span(b).subspan(f.sectionDirOffset, f.sectionCount * format::kSectionEntrySize), "x");
  }
  format::Section section(const std::vector<format::Section>& s, format::SectionType t) {
    for (const auto& x : s)
      if (x.type == std::uint32_t(t)) return x;
    throw std::runtime_error("no section");
  }

  // Rewrites section checksums, the directory and the footer after an edit, so
  // that only the edited content itself is wrong.
  void resealSections(std::vector<std::byte>& b) {
    auto f = footer(b);
    auto secs = sections(b);
    for (auto& s : secs) s.checksum = format::checksum(std::span(b).subspan(s.offset, s.size));
    const auto dir = format::encodeSections(secs);
    std::memcpy(b.data() + f.sectionDirOffset, dir.data(), dir.size());
    f.sectionDirChecksum = format::checksum(dir);
    const auto fb = format::encodeFooter(f);
    std::memcpy(b.data() + b.size() - format::kFooterSize, fb.data(), fb.size());
  }

  // Whether brick n has an entry of its own in version-2 store bytes `b`.
  bool bitmapBit(const std::vector<std::byte>& b, std::uint64_t n) {
    const auto idx = section(sections(b), format::SectionType::kSparseBrickIndex);
    return (std::to_integer<unsigned>(b[idx.offset + n / 8]) >> (n % 8)) & 1u;
  }
  // Where the index entry of brick n (which must have one) starts in `b`.
  std::uint64_t entryOffset(const std::vector<std::byte>& b, std::uint64_t n) {
    if (format::parseHeader(b, "x").version == 1)
      return section(sections(b), format::SectionType::kBrickIndex).offset +
             n * format::kBrickEntrySize;
    const auto idx = section(sections(b), format::SectionType::kSparseBrickIndex);
    const std::uint64_t total = Store::open(path_)->layout().totalBricks();
    std::uint64_t rank = 0;
    for (std::uint64_t m = 0; m < n; ++m) rank += bitmapBit(b, m) ? 1 : 0;
    EXPECT_TRUE(bitmapBit(b, n));
    return idx.offset + 8 * ((total + 63) / 64) + rank * format::kBrickEntrySize;
  }

  testing::TestDir dir_;
  std::string path_;
  std::vector<std::byte> good_;
  std::vector<std::byte> version1_;  ///< the same volume written as version 1
};

TEST_F(StoreFile, OpensAndVerifiesAGoodStore) {
  auto s = Store::open(path_);
  EXPECT_EQ(s->header().dims, (Dims{40, 36, 30}));
  EXPECT_EQ(s->header().type, VoxelType::kU16);
  const auto report = verifyStore(*s, codec::CodecRegistry::withBuiltins());
  EXPECT_FALSE(report.firstFailure);
  EXPECT_GT(report.bricksChecked, 0u);
}

TEST_F(StoreFile, RejectsEmptyAndGarbageFiles) {
  expectOpenFails({}, Errc::kTruncated, "too short");
  std::vector<std::byte> garbage(4096);
  for (std::size_t i = 0; i < garbage.size(); ++i) garbage[i] = std::byte(i * 37 + 11);
  expectOpenFails(garbage, Errc::kBadMagic, "bad magic");
}

TEST_F(StoreFile, RejectsAWrongMagic) {
  auto b = good_;
  b[1] = std::byte{'X'};
  expectOpenFails(b, Errc::kBadMagic, "not a volstream store");
}

TEST_F(StoreFile, RejectsAFutureVersion) {
  auto b = good_;
  StoreHeader h = format::parseHeader(b, "x");
  h.version = kStoreVersion + 1;
  const auto hb = format::encodeHeader(h);
  std::memcpy(b.data(), hb.data(), hb.size());
  expectOpenFails(b, Errc::kUnsupportedVersion,
                  "version " + std::to_string(kStoreVersion + 1) + " is not supported");
}

// Header byte 41 is the apron coding from version 3 on, reserved before.
TEST_F(StoreFile, RejectsAnApronCodingItsVersionCannotHold) {
  auto withByte41 = [](std::vector<std::byte> b, std::uint8_t value) {
    b[41] = std::byte{value};
    const std::uint64_t hash = format::checksum(std::span(b).first(120));
    std::memcpy(b.data() + 120, &hash, 8);
    return b;
  };
  expectOpenFails(withByte41(good_, 2), Errc::kCorruptStore, "unknown apron coding 2");
  expectOpenFails(withByte41(version1_, 1), Errc::kCorruptStore,
                  "reserved header byte 41 is 1 in a version 1 store");
  // The same byte set to 1 in a version-3 store is a store with rebuilt aprons.
  EXPECT_EQ(format::parseHeader(withByte41(good_, 1), "x").apronCoding, ApronCoding::kRebuilt);
}

// A store whose payloads code only the interior: a damaged payload fails its
// own brick and every brick whose apron it holds, with its own key, and
// nothing else; verify counts it once; a batched read gives what single
// reads give.
TEST_F(StoreFile, ABrokenPayloadFailsTheBricksWhoseApronItHolds) {
  const auto codecs = codec::CodecRegistry::withBuiltins();
  auto src = makePhantomSource({PhantomKind::kSheppLogan, {40, 36, 30}, VoxelType::kU16});
  BuildOptions o;
  o.brickSize = 8;
  o.apronCoding = ApronCoding::kRebuilt;
  const std::string p = dir_.file("rebuilt.vbs");
  buildStore(*src, p, o, codecs);
  const auto good = Store::open(p);
  ASSERT_EQ(good->header().apronCoding, ApronCoding::kRebuilt);
  const OctreeLayout& layout = good->layout();
  const std::uint64_t brick = good->brickShape().byteSize();

  // Batched and single reads agree on every level-0 brick.
  std::vector<BrickKey> keys;
  for (std::uint64_t n = 0; n < layout.brickCount(0); ++n) keys.push_back(layout.keyAt(n));
  std::vector<std::vector<std::byte>> batch(keys.size(), std::vector<std::byte>(brick));
  std::vector<std::span<std::byte>> outs(batch.begin(), batch.end());
  std::vector<std::error_code> errors(keys.size());
  Store::open(p)->readBricks(keys, codecs, outs, errors);
  std::vector<std::byte> single(brick);
  for (std::size_t i = 0; i < keys.size(); ++i) {
    ASSERT_FALSE(errors[i]) << keys[i].toString();
    ASSERT_FALSE(good->readBrick(keys[i], codecs, single)) << keys[i].toString();
    EXPECT_EQ(single, batch[i]) << keys[i].toString();
  }

  const BrickKey victim{0, 2, 2, 1};
  const BrickInfo* info = good->find(victim);
  ASSERT_TRUE(info && !info->empty());
  auto b = testing::readBytes(p);
  b[info->payloadOffset + info->payloadSize / 2] ^= std::byte{0x10};
  const std::string q = dir_.file("rebuilt-flipped.vbs");
  testing::writeBytes(q, b);
  const auto s = Store::open(q);
  std::uint64_t failed = 0;
  for (const BrickKey& key : keys) {
    BrickReadError why;
    const std::error_code ec = s->readBrick(key, codecs, single, &why);
    const bool touches = std::max({std::abs(int(key.i) - 2), std::abs(int(key.j) - 2),
                                   std::abs(int(key.k) - 1)}) <= 1;
    if (s->find(key)->empty() || !touches) {
      EXPECT_FALSE(ec) << key.toString() << ": " << why.toString();
      continue;
    }
    ++failed;
    EXPECT_EQ(ec, make_error_code(Errc::kChecksumMismatch)) << key.toString();
    EXPECT_EQ(why.key, victim) << why.toString();
  }
  EXPECT_GT(failed, 1u);
  const auto report = verifyStore(*s, codecs);
  EXPECT_EQ(report.failures, 1u);
  ASSERT_TRUE(report.firstFailure);
  EXPECT_NE(report.firstFailure->find(victim.toString()), std::string::npos)
      << *report.firstFailure;
}

TEST_F(StoreFile, RejectsAFlippedHeaderByte) {
  auto b = good_;
  b[20] ^= std::byte{0x01};
  expectOpenFails(b, Errc::kChecksumMismatch, "header checksum mismatch");
}

// Empty bricks decode as copies of the background, so it must be a value of
// the voxel type (u16 here); found by store_read_fuzz as a NaN background.
TEST_F(StoreFile, RejectsABackgroundTheVoxelTypeCannotHold) {
  for (double background : {std::nan(""), 65536.0, -1.0, 0.5, HUGE_VAL}) {
    auto b = good_;
    StoreHeader h = format::parseHeader(b, "x");
    h.background = background;
    const auto hb = format::encodeHeader(h);
    std::memcpy(b.data(), hb.data(), hb.size());
    expectOpenFails(b, Errc::kCorruptStore, "is not a value of type u16");
  }
}

TEST_F(StoreFile, RejectsATruncatedFileAtAnyLength) {
  for (std::size_t keep : {good_.size() - 1, good_.size() - 64, good_.size() / 2, std::size_t(200),
                           std::size_t(100)}) {
    std::vector<std::byte> b(good_.begin(), good_.begin() + std::ptrdiff_t(keep));
    expectOpenFails(b, Errc::kTruncated, keep < 192 ? "too short" : "footer");
  }
}

TEST_F(StoreFile, RejectsAnExtendedFile) {
  auto b = good_;
  b.resize(b.size() + 10);
  expectOpenFails(b, Errc::kTruncated, "no store footer");
}

TEST_F(StoreFile, RejectsAFlippedIndexByte) {
  auto b = good_;
  const auto idx = section(sections(b), format::SectionType::kSparseBrickIndex);
  b[idx.offset + idx.size - 3 * format::kBrickEntrySize + 17] ^= std::byte{0x40};
  expectOpenFails(b, Errc::kChecksumMismatch, "brick index checksum mismatch");
}

TEST_F(StoreFile, RejectsAnIndexEntryPointingPastTheEnd) {
  auto s = Store::open(path_);
  std::uint64_t n = 0;
  while (s->info(n).empty()) ++n;
  BrickInfo e = s->info(n);
  e.payloadOffset = good_.size() - 10;
  for (const std::uint32_t version : {2u, 1u}) {
    auto b = version == 1 ? version1_ : good_;
    format::encodeBrickEntry(e, std::span<std::byte, format::kBrickEntrySize>(
                                    b.data() + entryOffset(b, n), format::kBrickEntrySize));
    resealSections(b);
    expectOpenFails(b, Errc::kIndexOutOfRange, "lies outside the payload region");
  }
}

// Version 2 lists only the bricks that are not implicitly empty; a version-1
// store of the same volume, with an entry for every brick, reads as the same
// bricks (FORMAT.md "Brick index, version 2").
TEST_F(StoreFile, TheIndexListsOnlyBricksThatAreNotImplicitlyEmptyAndVersion1StillReads) {
  auto s2 = Store::open(path_);
  const std::string p1 = dir_.file("v1.vbs");
  testing::writeBytes(p1, version1_);
  auto s1 = Store::open(p1);
  EXPECT_EQ(s2->header().version, kStoreVersion);
  EXPECT_EQ(s1->header().version, 1u);
  const std::uint64_t total = s2->layout().totalBricks();
  std::uint64_t stored = 0, explicitEmpty = 0;
  for (std::uint64_t n = 0; n < total; ++n) {
    const BrickInfo& a = s2->info(n);
    ASSERT_TRUE(format::sameBrickEntry(a, s1->info(n))) << s2->layout().keyAt(n).toString();
    if (!a.empty())
      ++stored;
    else if (a.maxError != 0 || a.rmsError != 0 || a.min != float(s2->header().background))
      ++explicitEmpty;
  }
  ASSERT_GT(stored, 0u);
  ASSERT_LT(stored, total) << "the test volume must have empty bricks";
  EXPECT_EQ(s2->indexEntries(), stored + explicitEmpty);
  const auto idx = section(sections(good_), format::SectionType::kSparseBrickIndex);
  EXPECT_EQ(idx.size, 8 * ((total + 63) / 64) + format::kBrickEntrySize * s2->indexEntries());
  const auto dense = section(sections(version1_), format::SectionType::kBrickIndex);
  EXPECT_EQ(dense.size, format::kBrickEntrySize * total);
  EXPECT_EQ(version1_.size() - good_.size(), dense.size - idx.size);
  const auto& codecs = codec::CodecRegistry::withBuiltins();
  std::vector<std::byte> o1(s1->brickShape().byteSize()), o2(o1.size());
  for (std::uint64_t n = 0; n < total; ++n) {
    const BrickKey key = s2->layout().keyAt(n);
    ASSERT_FALSE(s1->readBrick(key, codecs, o1));
    ASSERT_FALSE(s2->readBrick(key, codecs, o2));
    ASSERT_EQ(o1, o2) << key.toString();
  }
}

TEST_F(StoreFile, RejectsASparseIndexWhoseBitmapDisagreesWithItsEntries) {
  auto s = Store::open(path_);
  const std::uint64_t total = s->layout().totalBricks();
  const auto idx = section(sections(good_), format::SectionType::kSparseBrickIndex);
  {  // one more brick marked than there are entries
    auto b = good_;
    std::uint64_t n = 0;
    while (!s->info(n).empty() || bitmapBit(b, n)) ++n;
    b[idx.offset + n / 8] ^= std::byte(1u << (n % 8));
    resealSections(b);
    expectOpenFails(b, Errc::kCorruptStore, "which need");
  }
  if (total % 64 != 0) {  // a bit past the last brick
    auto b = good_;
    b[idx.offset + 8 * ((total + 63) / 64) - 1] ^= std::byte{0x80};
    resealSections(b);
    expectOpenFails(b, Errc::kCorruptStore, "past the last one");
  }
}

TEST_F(StoreFile, RejectsAnIndexOfTheOtherVersion) {
  auto b = good_;  // version 3 with its index relabelled as version 1's
  auto secs = sections(b);
  for (auto& sec : secs)
    if (sec.type == std::uint32_t(format::SectionType::kSparseBrickIndex))
      sec.type = std::uint32_t(format::SectionType::kBrickIndex);
  const auto dir = format::encodeSections(secs);
  std::memcpy(b.data() + footer(b).sectionDirOffset, dir.data(), dir.size());
  resealSections(b);
  expectOpenFails(b, Errc::kCorruptStore, "a dense brick index (section type 2) in a version 3");
}

TEST_F(StoreFile, RejectsAbsurdBrickCounts) {
  auto b = good_;
  StoreHeader h = format::parseHeader(b, "x");
  h.dims = {1u << 20, 1u << 20, 1u << 20};  // 2^60 voxels: more bricks than any file holds
  h.brickSize = 4;
  const auto hb = format::encodeHeader(h);
  std::memcpy(b.data(), hb.data(), hb.size());
  expectOpenFails(b, Errc::kCorruptStore, "header geometry is invalid");
}

TEST_F(StoreFile, RejectsALevelTableThatDisagreesWithTheGeometry) {
  auto b = good_;
  const auto lt = section(sections(b), format::SectionType::kLevelTable);
  b[lt.offset + 24] ^= std::byte{0x01};  // bricks along x of level 0
  resealSections(b);
  expectOpenFails(b, Errc::kCorruptStore, "level 0 record disagrees");
}

TEST_F(StoreFile, FlippedPayloadByteIsCaughtOnReadAndByVerify) {
  auto s0 = Store::open(path_);
  BrickKey victim{};
  for (std::uint64_t n = 0;; ++n)
    if (!s0->info(n).empty()) {
      victim = s0->layout().keyAt(n);
      break;
    }
  auto b = good_;
  b[s0->find(victim)->payloadOffset + s0->find(victim)->payloadSize / 2] ^= std::byte{0x10};
  const std::string p = dir_.file("flipped.vbs");
  testing::writeBytes(p, b);
  auto s = Store::open(p);  // structure is intact
  std::vector<std::byte> out(s->brickShape().byteSize());
  EXPECT_EQ(s->readBrick(victim, codec::CodecRegistry::withBuiltins(), out),
            make_error_code(Errc::kChecksumMismatch));
  const auto report = verifyStore(*s, codec::CodecRegistry::withBuiltins());
  ASSERT_TRUE(report.firstFailure);
  EXPECT_EQ(report.failures, 1u);
  EXPECT_NE(report.firstFailure->find(victim.toString() + ": checksum mismatch"), std::string::npos)
      << *report.firstFailure;
}

TEST_F(StoreFile, UnknownKeysAreNoSuchBrick) {
  auto s = Store::open(path_);
  std::vector<std::byte> out(s->brickShape().byteSize());
  EXPECT_EQ(s->readBrick({0, 99, 0, 0}, codec::CodecRegistry::withBuiltins(), out),
            make_error_code(Errc::kNoSuchBrick));
  EXPECT_EQ(s->find({17, 0, 0, 0}), nullptr);
}

TEST_F(StoreFile, FailedRebuildLeavesTheGoodStoreUnchanged) {
  auto src = makePhantomSource({PhantomKind::kSheppLogan, {40, 36, 30}, VoxelType::kU16});
  BuildOptions o;
  o.codec = "zstd";
  o.codecParams = {{"level", "99"}};  // rejected by the codec before any write
  EXPECT_THROW(buildStore(*src, path_, o, codec::CodecRegistry::withBuiltins()), codec::CodecError);
  std::atomic<bool> cancel{true};
  o.codecParams = {};
  EXPECT_THROW(buildStore(*src, path_, o, codec::CodecRegistry::withBuiltins(), {}, &cancel),
               Error);
  EXPECT_EQ(testing::readBytes(path_), good_);
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir_.path()), {}), 1);
}

}  // namespace
}  // namespace volstream::brickstore
