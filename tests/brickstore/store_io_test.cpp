// The store's file-access seam (byte_source.h) under faults: EIO and short
// reads, a store truncated or replaced while open, ENOSPC / EIO on write,
// fsync and rename failures (issue 12). Reads report the brick with errno, key
// and offset and leave the rest readable; a failed write never replaces a good
// store. Also: Store is move-only, opens its file once, and keeps the codec's
// own error.
#include <volstream/brickstore/store.h>

#include <fcntl.h>
#include <poll.h>
#include <sys/inotify.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <map>
#include <type_traits>

#include <gtest/gtest.h>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store_access.h>
#include <volstream/codec/errc.h>

#include "fault_injection.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using testing::FaultyFileSystem;
using testing::FaultySource;

static_assert(!std::is_copy_constructible_v<Store> && !std::is_copy_assignable_v<Store>,
              "a Store owns its source: a copy must not exist");
static_assert(std::is_nothrow_move_constructible_v<Store>);

std::string buildPhantom(const std::string& path, PhantomKind kind, FileSystem* fs = nullptr,
                         const std::string& codec = "zstd") {
  auto src = makePhantomSource({kind, {40, 36, 30}, VoxelType::kU16});
  BuildOptions o;
  o.brickSize = 8;
  o.threads = 1;
  o.codec = codec;
  o.fileSystem = fs;
  buildStore(*src, path, o, codec::CodecRegistry::withBuiltins());
  return path;
}

std::size_t filesIn(const std::filesystem::path& dir) {
  return std::size_t(std::distance(std::filesystem::directory_iterator(dir), {}));
}

class StoreIo : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = buildPhantom(dir_.file("good.vbs"), PhantomKind::kSheppLogan);
    good_ = testing::readBytes(path_);
    auto s = Store::open(path_, codecs_);
    for (std::uint64_t n = 0; n < s->layout().totalBricks(); ++n) {
      std::vector<std::byte> v(s->brickShape().byteSize());
      ASSERT_FALSE(s->readBrick(s->layout().keyAt(n), codecs_, v));
      reference_.emplace(s->layout().keyAt(n), std::move(v));
      if (!s->info(n).empty()) stored_.push_back(s->layout().keyAt(n));
    }
    ASSERT_GT(stored_.size(), 4u);
  }

  // Every brick of `s` reads back exactly as the reference, except `except`.
  void expectAllReadable(const Store& s, std::optional<BrickKey> except = std::nullopt) {
    std::vector<std::byte> v(s.brickShape().byteSize());
    for (const auto& [key, want] : reference_) {
      if (except && key == *except) continue;
      ASSERT_FALSE(s.readBrick(key, codecs_, v)) << key.toString();
      ASSERT_EQ(v, want) << key.toString();
    }
  }

  testing::TestDir dir_;
  codec::CodecRegistry codecs_ = codec::CodecRegistry::withBuiltins();
  std::string path_;
  std::vector<std::byte> good_;
  std::map<BrickKey, std::vector<std::byte>> reference_;
  std::vector<BrickKey> stored_;
};

// --- Store::open opens its file once (review item) --------------------------

// Counts open(2) calls on `path` during fn() with inotify.
int countOpens(const std::string& path, const std::function<void()>& fn) {
  const int in = ::inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
  EXPECT_GE(in, 0);
  EXPECT_GE(::inotify_add_watch(in, path.c_str(), IN_OPEN), 0);
  fn();
  int opens = 0;
  alignas(inotify_event) char buf[4096];
  for (;;) {
    const ssize_t n = ::read(in, buf, sizeof buf);
    if (n <= 0) break;
    for (ssize_t at = 0; at < n;) {
      const auto* e = reinterpret_cast<const inotify_event*>(buf + at);
      if (e->mask & IN_OPEN) ++opens;
      at += ssize_t(sizeof(inotify_event) + e->len);
    }
  }
  ::close(in);
  return opens;
}

TEST_F(StoreIo, OpenOpensTheFileOnceAndReadsWhatItValidated) {
  std::shared_ptr<const Store> s;
  EXPECT_EQ(countOpens(path_, [&] { s = Store::open(path_, codecs_); }), 1);
  expectAllReadable(*s);
}

TEST_F(StoreIo, AStoreReplacedWhileOpenKeepsReadingTheOneItOpened) {
  auto s = Store::open(path_, codecs_);
  const std::string before = s->source().identity();
  // An atomic rebuild of another volume under the same name.
  const std::string other = buildPhantom(dir_.file("other.vbs"), PhantomKind::kCloud);
  std::filesystem::rename(other, path_);
  expectAllReadable(*s);
  EXPECT_EQ(s->source().identity(), before);
  EXPECT_NE(openFileSource(path_)->identity(), before);  // a reopen would see the new one
}

TEST_F(StoreIo, AStoreTruncatedWhileOpenReportsTheBricksPastTheEndOnly) {
  auto s = Store::open(path_, codecs_);
  const BrickKey last = stored_.back();
  const BrickKey first = stored_.front();
  const BrickInfo& info = *s->find(last);
  ASSERT_GT(info.payloadOffset, s->find(first)->payloadOffset);
  ASSERT_EQ(::truncate(path_.c_str(), off_t(info.payloadOffset + info.payloadSize / 2)), 0);
  std::vector<std::byte> v(s->brickShape().byteSize());
  BrickReadError why;
  const std::error_code ec = s->readBrick(last, codecs_, v, &why);
  EXPECT_EQ(ec, Errc::kTruncated);
  EXPECT_EQ(ec, Condition::kIoFailed);
  EXPECT_EQ(why.key, last);
  ASSERT_TRUE(why.failedAt);
  EXPECT_EQ(*why.failedAt, info.payloadOffset + info.payloadSize / 2);
  EXPECT_NE(why.toString().find(last.toString()), std::string::npos) << why.toString();
  ASSERT_FALSE(s->readBrick(first, codecs_, v));
  EXPECT_EQ(v, reference_.at(first));
}

// --- read faults ------------------------------------------------------------

TEST_F(StoreIo, EioOnAPayloadReadReportsErrnoKeyAndOffsetAndSparesTheRest) {
  auto faulty = std::make_shared<FaultySource>(openFileSource(path_));
  auto s = Store::open(faulty, codecs_);
  const BrickKey victim = stored_[stored_.size() / 2];
  const BrickInfo& info = *s->find(victim);
  faulty->failReads(info.payloadOffset, info.payloadSize, EIO);
  std::vector<std::byte> payload;
  BrickReadError why;
  const std::error_code ec = s->readPayload(victim, payload, &why);
  EXPECT_EQ(ec, std::error_code(EIO, std::system_category()));  // the errno itself
  EXPECT_EQ(ec, Condition::kIoFailed);
  EXPECT_NE(ec, Condition::kDecodeFailed);
  EXPECT_EQ(why.code, ec);
  EXPECT_EQ(why.key, victim);
  EXPECT_EQ(why.offset, info.payloadOffset);
  const std::string msg = why.toString();
  for (const std::string& part : {path_, victim.toString(), std::to_string(info.payloadOffset),
                                  std::string(std::strerror(EIO)), std::string("errno 5")})
    EXPECT_NE(msg.find(part), std::string::npos) << "'" << part << "' missing from: " << msg;
  EXPECT_EQ(msg.find('\n'), std::string::npos);
  expectAllReadable(*s, victim);
  // The fault goes away: the same store reads the brick again.
  faulty->clear();
  std::vector<std::byte> v(s->brickShape().byteSize());
  ASSERT_FALSE(s->readBrick(victim, codecs_, v));
  EXPECT_EQ(v, reference_.at(victim));
}

TEST_F(StoreIo, ReadRegionNamesTheFailingBrickAndItsErrno) {
  auto faulty = std::make_shared<FaultySource>(openFileSource(path_));
  auto s = Store::open(faulty, codecs_);
  const BrickKey victim = stored_.front();
  ASSERT_EQ(victim.level, 0u);
  faulty->failReads(s->find(victim)->payloadOffset, 1, EIO);
  try {
    readRegion(*s, codecs_, 0, s->layout().interiorBox(victim), [](auto, auto, auto) {});
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kIo);
    EXPECT_NE(std::string(e.what()).find(victim.toString()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(std::strerror(EIO)), std::string::npos) << e.what();
  }
}

TEST_F(StoreIo, ShortReadsAreRetriedUntilComplete) {
  auto faulty = std::make_shared<FaultySource>(openFileSource(path_));
  faulty->shortReads(7);
  auto s = Store::open(faulty, codecs_);  // header, footer and sections in 7-byte pieces
  expectAllReadable(*s);
  EXPECT_GT(faulty->reads(), good_.size() / 7);
}

TEST_F(StoreIo, EioWhileOpeningIsAnIoErrorNamingTheFile) {
  auto faulty = std::make_shared<FaultySource>(openFileSource(path_));
  faulty->failReads(good_.size() - 1, 1, EIO);  // the footer
  try {
    Store::open(faulty, codecs_);
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kIo);
    EXPECT_EQ(std::string(e.what()).rfind(path_ + ": read failed at byte", 0), 0u) << e.what();
    EXPECT_NE(std::string(e.what()).find(std::strerror(EIO)), std::string::npos) << e.what();
  }
}

TEST_F(StoreIo, TheBrickCacheReportsAFailingReadAndRetriesOnTheNextAcquire) {
  auto faulty = std::make_shared<FaultySource>(openFileSource(path_));
  auto s = Store::open(faulty, codecs_);
  const BrickKey victim = stored_[1];
  faulty->failReads(s->find(victim)->payloadOffset, 1, EIO, /*times=*/1);
  BrickCache cache(s, codecs_, 1u << 20, 0);
  const AcquireResult failed = cache.acquire(victim);
  ASSERT_FALSE(failed);
  EXPECT_EQ(failed.error, Condition::kIoFailed);
  EXPECT_EQ(cache.counters().loadErrors, 1u);
  ASSERT_TRUE(cache.lastFailure(victim));
  const AcquireResult again = cache.acquire(victim);  // the fault was transient
  ASSERT_TRUE(again) << again.error.message();
  EXPECT_FALSE(cache.lastFailure(victim));
  EXPECT_EQ(faulty->injected(), 1u);
}

// --- the codec's own error (review item) ------------------------------------

class RejectingCodec final : public codec::Codec {
 public:
  explicit RejectingCodec(std::unique_ptr<codec::Codec> inner) : inner_(std::move(inner)) {}
  std::string_view id() const override { return inner_->id(); }
  bool lossless() const override { return inner_->lossless(); }
  std::vector<std::byte> encode(const codec::BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    return inner_->encode(shape, voxels);
  }
  std::error_code decode(const codec::BrickShape&, std::span<const std::byte>,
                         std::span<std::byte>) const override {
    return codec::Errc::kCorruptEntropy;
  }

 private:
  std::unique_ptr<codec::Codec> inner_;
};

TEST_F(StoreIo, ReadBrickKeepsTheCodecsSpecificError) {
  codec::CodecRegistry rejecting;
  for (const std::string& id : codecs_.ids()) {
    codec::CodecRegistry::Entry e = *codecs_.find(id);
    e.decoder.reset();
    e.factory = [inner = e.factory](const codec::CodecParams& p) {
      return std::make_unique<RejectingCodec>(inner(p));
    };
    rejecting.add(std::move(e));
  }
  auto s = Store::open(path_, codecs_);
  std::vector<std::byte> v(s->brickShape().byteSize());
  BrickReadError why;
  const std::error_code ec = s->readBrick(stored_[0], rejecting, v, &why);
  EXPECT_EQ(ec, codec::Errc::kCorruptEntropy);  // specific
  EXPECT_EQ(ec, Condition::kDecodeFailed);      // and still classifiable
  EXPECT_EQ(make_error_code(Errc::kDecodeFailed), Condition::kDecodeFailed);
  EXPECT_NE(ec, Condition::kIoFailed);
  EXPECT_EQ(toErrc(ec), Errc::kDecodeFailed);
  EXPECT_NE(why.toString().find(stored_[0].toString()), std::string::npos) << why.toString();
  const VerifyReport report = verifyStore(*s, rejecting);
  EXPECT_EQ(report.failures, stored_.size());
  ASSERT_TRUE(report.firstFailure);
  EXPECT_NE(report.firstFailure->find(ec.message()), std::string::npos) << *report.firstFailure;
}

// --- write faults: the build fails with one line, the good store stays -------

class StoreWriteFault : public StoreIo {
 protected:
  // Rebuilds over the good store through `fs`; expects Error(kIo) with one line
  // containing `fragment`, the good store untouched and no temporary left.
  void expectRebuildFails(FaultyFileSystem& fs, const std::string& fragment) {
    try {
      buildPhantom(path_, PhantomKind::kCloud, &fs);
      ADD_FAILURE() << "the build did not fail";
    } catch (const Error& e) {
      const std::string what = e.what();
      EXPECT_EQ(e.errc(), Errc::kIo) << what;
      EXPECT_EQ(what.rfind(path_ + ": ", 0), 0u) << what;
      EXPECT_NE(what.find(fragment), std::string::npos) << what;
      EXPECT_EQ(what.find('\n'), std::string::npos) << what;
    }
    EXPECT_EQ(testing::readBytes(path_), good_);
    EXPECT_EQ(filesIn(dir_.path()), 1u);
    expectAllReadable(*Store::open(path_, codecs_));
  }
};

TEST_F(StoreWriteFault, NoSpaceLeftFailsTheBuildAndKeepsTheGoodStore) {
  // The size of the store the rebuild would write: fail at its start, in the
  // payloads, in the sections and in the footer.
  const std::uint64_t size =
      testing::readBytes(buildPhantom(dir_.file("new.vbs"), PhantomKind::kCloud)).size();
  std::filesystem::remove(dir_.file("new.vbs"));
  for (std::uint64_t at : {std::uint64_t(0), std::uint64_t(300), size / 2, size - 20}) {
    FaultyFileSystem fs;
    fs.failWritesAt = at;
    fs.writeError = ENOSPC;
    expectRebuildFails(fs,
                       "write failed at byte " + std::to_string(at) + ": " + std::strerror(ENOSPC));
    EXPECT_EQ(fs.writesFailed, 1u);
    EXPECT_EQ(fs.renames, 0u);
  }
}

TEST_F(StoreWriteFault, EioOnWriteFailsTheBuildAndKeepsTheGoodStore) {
  FaultyFileSystem fs;
  fs.failWritesAt = 1000;
  fs.writeError = EIO;
  expectRebuildFails(fs, std::strerror(EIO));
}

TEST_F(StoreWriteFault, FsyncFailureFailsTheBuildBeforeTheRename) {
  FaultyFileSystem fs;
  fs.syncError = EIO;
  expectRebuildFails(fs, std::string("fsync failed: ") + std::strerror(EIO));
  EXPECT_EQ(fs.syncs, 1u);
  EXPECT_EQ(fs.renames, 0u);
}

TEST_F(StoreWriteFault, RenameFailureFailsTheBuild) {
  FaultyFileSystem fs;
  fs.renameError = EXDEV;
  expectRebuildFails(fs, "cannot rename");
}

TEST_F(StoreWriteFault, ShortWritesStillProduceAnExactStore) {
  FaultyFileSystem fs;
  fs.shortWrites = 5;
  const std::string a = buildPhantom(dir_.file("a.vbs"), PhantomKind::kSheppLogan, &fs);
  EXPECT_EQ(testing::readBytes(a), good_);  // the build is deterministic
}

}  // namespace
}  // namespace volstream::brickstore
