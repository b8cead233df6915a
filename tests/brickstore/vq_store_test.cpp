// Stores built with the trainable vq codec (course notes ch. 48.3): the builder's
// training pass, the codec-state section (brickstore/FORMAT.md "Codec state"),
// the store's own decoder, and what Store::open rejects.
#include <volstream/brickstore/store.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>

#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store_access.h>

#include "brickstore_testing.h"
#include "store_format.h"
#include "store_writer.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

constexpr std::uint8_t kVqId = 4;

BuildOptions vqOptions(const std::string& codebook = "256") {
  BuildOptions o;
  o.brickSize = 16;
  o.codec = "vq";
  o.codecParams = {{"codebook", codebook}};
  o.threads = 2;
  return o;
}

/// Copies `store` into `path` with the same payloads and index but the given
/// codec-state sections instead of its own.
void rewriteWithStates(const Store& store, const std::string& path,
                       const std::vector<format::CodecStateRecord>& states) {
  detail::StoreWriter writer(path, store.layout());
  std::vector<std::byte> payload;
  for (std::uint64_t n = 0; n < store.layout().totalBricks(); ++n) {
    const BrickKey key = store.layout().keyAt(n);
    const BrickInfo& info = store.info(n);
    writer.entry(key) = info;
    if (info.empty()) continue;
    ASSERT_FALSE(store.readPayload(key, payload));
    writer.writePayload(key, payload);
  }
  std::vector<LevelInfo> levels;
  for (int L = 0; L < store.layout().levelCount(); ++L) levels.push_back(store.level(L));
  writer.finish(store.header(), levels, store.metadata(), states);
}

class VqStore : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = dir_.file("vq.vbs");
    auto src = makePhantomSource({PhantomKind::kSheppLogan, {64, 60, 56}, VoxelType::kU8});
    summary_ = buildStore(*src, path_, vqOptions(), codecs_);
    store_ = Store::open(path_);
  }

  void expectOpenFails(const std::vector<format::CodecStateRecord>& states, Errc code,
                       const std::string& fragment) {
    const std::string p = dir_.file("bad.vbs");
    rewriteWithStates(*store_, p, states);
    testing::expectError([&] { Store::open(p); }, code, {p, fragment});
  }

  testing::TestDir dir_;
  std::string path_;
  codec::CodecRegistry codecs_ = codec::CodecRegistry::withBuiltins();
  BuildSummary summary_;
  std::shared_ptr<const Store> store_;
};

TEST_F(VqStore, EveryBrickDecodesWithTheStoresOwnCodebooks) {
  const std::span<const std::byte> state = store_->codecState(kVqId);
  EXPECT_EQ(state.size(), 16u + 4u * 256 * (8 + 64));
  const codec::Codec* dec = store_->decoder(kVqId, codecs_);
  ASSERT_NE(dec, nullptr);
  EXPECT_NE(dec, codecs_.findNumeric(kVqId)->decoder.get()) << "used the untrained shared decoder";
  EXPECT_EQ(store_->decoder(2, codecs_), codecs_.findNumeric(2)->decoder.get());

  std::vector<std::byte> brick(store_->brickShape().byteSize());
  std::uint64_t stored = 0;
  for (std::uint64_t n = 0; n < store_->layout().totalBricks(); ++n) {
    const BrickInfo& info = store_->info(n);
    if (info.empty()) continue;
    ++stored;
    EXPECT_EQ(info.codecId, kVqId);
    ASSERT_FALSE(store_->readBrick(store_->layout().keyAt(n), codecs_, brick))
        << store_->layout().keyAt(n).toString();
  }
  EXPECT_GT(stored, 0u);
  const VerifyReport report = verifyStore(*store_, codecs_);
  EXPECT_EQ(report.failures, 0u) << report.firstFailure.value_or("");
}

TEST_F(VqStore, RecordsTheCodecErrorAtEveryLevel) {
  const double range = store_->header().valueMax - store_->header().valueMin;
  for (int L = 0; L < store_->layout().levelCount(); ++L) {
    const LevelInfo& l = store_->level(L);
    EXPECT_TRUE(std::isfinite(l.maxError) && std::isfinite(l.rmsError)) << "level " << L;
    EXPECT_LE(l.maxError, range) << "level " << L;
    if (L == 0) {
      EXPECT_GT(l.maxError, 0.f) << "vq is lossy; level 0 must show its error";
      std::printf(
          "[vq store] shepp-logan 64x60x56 u8, brick 16: level 0 max %.1f rms %.3f, "
          "PSNR %.2f dB; payload ratio %.1f:1, file ratio %.1f:1\n",
          l.maxError, l.rmsError, 20 * std::log10(range / l.rmsError),
          double(summary_.inputBytes) / double(summary_.payloadBytes),
          double(summary_.inputBytes) / double(summary_.fileBytes));
    }
  }
}

TEST_F(VqStore, BuildIsDeterministicAndHonoursTheCodebookParameter) {
  auto src = makePhantomSource({PhantomKind::kSheppLogan, {64, 60, 56}, VoxelType::kU8});
  BuildOptions one = vqOptions();
  one.threads = 1;
  const std::string again = dir_.file("again.vbs");
  buildStore(*src, again, one, codecs_);
  EXPECT_TRUE(testing::readBytes(again) == testing::readBytes(path_));

  const std::string big = dir_.file("big.vbs");
  buildStore(*src, big, vqOptions("1024"), codecs_);
  EXPECT_EQ(Store::open(big)->codecState(kVqId).size(), 16u + 4u * 1024 * (8 + 64));
}

TEST_F(VqStore, TrainsOnASmallerSampleUnderATightMemoryLimit) {
  auto src = makePhantomSource({PhantomKind::kSheppLogan, {64, 60, 56}, VoxelType::kU8});
  BuildOptions o = vqOptions();
  o.memoryLimitBytes = 1u << 20;  // caps the sample below the 3360 blocks of the volume
  const std::string p = dir_.file("tight.vbs");
  buildStore(*src, p, o, codecs_);
  const auto s = Store::open(p);
  EXPECT_EQ(verifyStore(*s, codecs_).failures, 0u);
}

TEST_F(VqStore, OpenRejectsAStoreWithoutItsCodecState) {
  expectOpenFails({}, Errc::kCorruptStore, "no codec-state section");
}

TEST_F(VqStore, OpenRejectsCorruptOrMisplacedCodecState) {
  std::vector<std::byte> state(store_->codecState(kVqId).begin(), store_->codecState(kVqId).end());
  std::vector<std::byte> badMagic = state;
  badMagic[0] = std::byte{'X'};
  expectOpenFails({{kVqId, badMagic}}, Errc::kCorruptStore, "invalid");
  std::vector<std::byte> nanEntry = state;
  const float nan = NAN;
  std::memcpy(nanEntry.data() + 16 + 4 * 40, &nan, 4);
  expectOpenFails({{kVqId, nanEntry}}, Errc::kCorruptStore, "non-finite");
  expectOpenFails({{kVqId, std::vector<std::byte>(state.begin(), state.end() - 4)}},
                  Errc::kCorruptStore, "invalid");
  expectOpenFails({{kVqId, state}, {kVqId, state}}, Errc::kCorruptStore, "two codec-state");
  expectOpenFails({{kVqId, state}, {2, {}}}, Errc::kCorruptStore, "has no state");
  expectOpenFails({{kVqId, state}, {200, {}}}, Errc::kCorruptStore, "is unknown");
}

TEST_F(VqStore, OpenRejectsAFlippedCodecStateByteByItsChecksum) {
  std::vector<std::byte> bytes = testing::readBytes(path_);
  const auto f = format::parseFooter(std::span(bytes).last(format::kFooterSize), "x");
  const auto secs = format::parseSections(
      std::span(bytes).subspan(f.sectionDirOffset, f.sectionCount * format::kSectionEntrySize),
      "x");
  const format::Section* sec = nullptr;
  for (const auto& s : secs)
    if (s.type == std::uint32_t(format::SectionType::kCodecState)) sec = &s;
  ASSERT_NE(sec, nullptr);
  EXPECT_EQ(sec->flags, format::kSectionRequired);
  bytes[sec->offset + sec->size / 2] ^= std::byte{0x10};
  const std::string p = dir_.file("flipped.vbs");
  testing::writeBytes(p, bytes);
  testing::expectError([&] { Store::open(p); }, Errc::kChecksumMismatch, "codec state");
}

TEST(CodecStateSection, ParsesItsHeaderAndRejectsReservedBytes) {
  const auto rec =
      format::parseCodecState(format::encodeCodecState({kVqId, {std::byte{1}, std::byte{2}}}), "x");
  EXPECT_EQ(rec.codecId, kVqId);
  EXPECT_EQ(rec.state, (std::vector<std::byte>{std::byte{1}, std::byte{2}}));
  std::vector<std::byte> bytes = format::encodeCodecState({kVqId, {}});
  EXPECT_EQ(bytes.size(), format::kCodecStateHeaderSize);
  testing::expectError([&] { format::parseCodecState(std::span(bytes).first(7), "x"); },
                       Errc::kCorruptStore, "shorter");
  bytes[3] = std::byte{1};
  testing::expectError([&] { format::parseCodecState(bytes, "x"); }, Errc::kCorruptStore,
                       "reserved");
  bytes[3] = std::byte{0};
  bytes[0] = std::byte{0};
  testing::expectError([&] { format::parseCodecState(bytes, "x"); }, Errc::kCorruptStore, "id 0");
}

// The issue-4 measurement on the Debian mricron-data MRI (301x370x316 u8). Not
// run by default (it takes about a minute on a busy two-core machine):
//   build-G/tests/brickstore_tests --gtest_also_run_disabled_tests --gtest_filter='*Ch2better*'
TEST(VqStoreBench, DISABLED_ReportsRatioAndPsnrOnCh2better) {
  const std::string mri = "/usr/share/mricron/templates/ch2better.nii.gz";
  ASSERT_TRUE(std::filesystem::exists(mri)) << mri << " is missing: run scripts/setup";
  testing::TestDir dir;
  const auto codecs = codec::CodecRegistry::withBuiltins();
  for (const char* codebook : {"256", "1024"}) {
    auto src = ImporterRegistry::withBuiltins().open(mri);
    BuildOptions o;
    o.codec = "vq";
    o.codecParams = {{"codebook", codebook}};
    const std::string p = dir.file(std::string("ch2-") + codebook + ".vbs");
    const BuildSummary s = buildStore(*src, p, o, codecs);
    const auto store = Store::open(p);
    const LevelInfo& l0 = store->level(0);
    const double range = store->header().valueMax - store->header().valueMin;
    std::uint64_t level0Stored = 0, level0Bricks = 0;
    for (std::uint64_t n = 0; n < store->layout().brickCount(0); ++n, ++level0Bricks)
      level0Stored += store->info(n).payloadSize;
    const double bricked = double(level0Bricks) * double(store->brickShape().byteSize());
    std::printf(
        "[vq ch2better] codebook %s, brick 32+2: level-0 payload %.1f:1 vs the u8 source "
        "(%.1f:1 vs every 36^3 brick stored raw), whole file %.1f:1 (all levels, "
        "codebooks, index); level 0 PSNR %.2f dB, rms %.3f, max abs %.0f; %.1f s\n",
        codebook, double(s.inputBytes) / double(level0Stored), bricked / double(level0Stored),
        double(s.inputBytes) / double(s.fileBytes), 20 * std::log10(range / l0.rmsError),
        l0.rmsError, l0.maxError, s.seconds);
    EXPECT_EQ(verifyStore(*store, codecs).failures, 0u);
  }
}

}  // namespace
}  // namespace volstream::brickstore
