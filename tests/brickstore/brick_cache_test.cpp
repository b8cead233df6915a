// The CPU brick cache: counters, LRU order, the byte budget, pinning, empty
// bricks, corrupt bricks, prioritised and cancellable prefetch, and many
// threads at once (this file must run clean under ThreadSanitizer, VS_TSAN=ON).
#include <volstream/brickstore/brick_cache.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <map>
#include <mutex>
#include <random>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>

#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using namespace std::chrono_literals;

// A small store (64^3 Shepp-Logan, B = 8, A = 2: 12^3-byte bricks) with its
// stored and empty level-0 keys and every brick decoded by Store::readBrick
// (with rebuilt aprons: read from the same volume built with stored aprons,
// which zstd makes the same voxels).
struct TestStore {
  explicit TestStore(PhantomKind kind = PhantomKind::kSheppLogan,
                     ApronCoding coding = ApronCoding::kStored) {
    path = dir.file("phantom.vbs");
    auto build = [&](const std::string& to, ApronCoding c) {
      auto src = makePhantomSource({kind, {64, 64, 64}, VoxelType::kU8});
      BuildOptions o;
      o.brickSize = 8;
      o.codec = "zstd";
      o.threads = 1;
      o.apronCoding = c;
      buildStore(*src, to, o, codecs);
    };
    build(path, coding);
    store = Store::open(path);
    std::shared_ptr<const Store> truth = store;
    if (coding != ApronCoding::kStored) {
      build(dir.file("stored.vbs"), ApronCoding::kStored);
      truth = Store::open(dir.file("stored.vbs"));
    }
    const OctreeLayout& layout = store->layout();
    for (std::uint64_t n = 0; n < layout.totalBricks(); ++n) {
      const BrickKey key = layout.keyAt(n);
      std::vector<std::byte> voxels(store->brickShape().byteSize());
      EXPECT_FALSE(truth->readBrick(key, codecs, voxels));
      reference.emplace(key, std::move(voxels));
      if (key.level == 0) (store->info(n).empty() ? empty : stored).push_back(key);
    }
  }

  std::size_t brickBytes() const { return store->brickShape().byteSize(); }
  bool matches(const PinnedBrick& brick) const {
    const auto& want = reference.at(brick.key());
    return brick.voxels().size() == want.size() &&
           std::memcmp(brick.voxels().data(), want.data(), want.size()) == 0;
  }

  testing::TestDir dir;
  std::string path;
  codec::CodecRegistry codecs = codec::CodecRegistry::withBuiltins();
  std::shared_ptr<const Store> store;
  std::vector<BrickKey> stored, empty;  // level 0 only
  std::map<BrickKey, std::vector<std::byte>> reference;
};

// Holds decodes while closed, so a test can keep a load in flight. One for the
// whole binary: a decoder made by a gated registry may outlive that registry in
// a thread's decoder cache, and must then still find its gate (open).
class Gate {
 public:
  void close() {
    std::lock_guard lock(mutex_);
    closed_ = true;
  }
  void open() {
    std::lock_guard lock(mutex_);
    closed_ = false;
    changed_.notify_all();
  }
  void pass() {
    std::unique_lock lock(mutex_);
    ++waiting_;
    changed_.notify_all();
    changed_.wait(lock, [&] { return !closed_; });
    --waiting_;
    ++passed_;
  }
  /// Decodes that have gone through, ever.
  std::uint64_t passed() {
    std::lock_guard lock(mutex_);
    return passed_;
  }
  /// True once `n` decodes are held (false after 10 s).
  bool waitForHeld(int n) {
    std::unique_lock lock(mutex_);
    return changed_.wait_for(lock, 10s, [&] { return waiting_ >= n; });
  }

 private:
  std::mutex mutex_;
  std::condition_variable changed_;
  bool closed_ = false;
  int waiting_ = 0;
  std::uint64_t passed_ = 0;
};

Gate& gate() {
  static Gate g;
  return g;
}

// Opens the gate on scope exit, so a failing test does not leave a worker held.
// Declare it after the cache: it must open before the cache joins its workers.
struct GateOpener {
  GateOpener() { gate().close(); }
  ~GateOpener() { gate().open(); }
};

class GatedCodec final : public codec::Codec {
 public:
  explicit GatedCodec(std::unique_ptr<codec::Codec> inner) : inner_(std::move(inner)) {}
  std::string_view id() const override { return inner_->id(); }
  bool lossless() const override { return inner_->lossless(); }
  std::vector<std::byte> encode(const codec::BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    return inner_->encode(shape, voxels);
  }
  std::error_code decode(const codec::BrickShape& shape, std::span<const std::byte> payload,
                         std::span<std::byte> out) const override {
    gate().pass();
    return inner_->decode(shape, payload, out);
  }

 private:
  std::unique_ptr<codec::Codec> inner_;
};

// The built-in codecs, each decode passing the gate first. Only fresh threads
// (cache workers, threads a test starts) decode with it: Store keeps one decoder
// per thread and registry entry.
codec::CodecRegistry gatedRegistry() {
  const codec::CodecRegistry builtins = codec::CodecRegistry::withBuiltins();
  codec::CodecRegistry gated;
  for (const std::string& id : builtins.ids()) {
    codec::CodecRegistry::Entry entry = *builtins.find(id);
    entry.factory = [inner = entry.factory](const codec::CodecParams& params) {
      return std::make_unique<GatedCodec>(inner(params));
    };
    gated.add(std::move(entry));
  }
  return gated;
}

// Polls `done` until it holds; false after 10 s, so a lost event fails the
// test instead of hanging it.
template <typename Pred>
bool eventually(Pred done) {
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (!done()) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(1ms);
  }
  return true;
}

// The store's file, counting reads, with the read hints a remote source gives
// (coalescing) or none (a local file's).
class HintedSource final : public ByteSource {
 public:
  HintedSource(const std::string& path, ReadHints hints)
      : inner_(openFileSource(path)), hints_(hints) {}
  const std::string& name() const override { return inner_->name(); }
  std::uint64_t size() const override { return inner_->size(); }
  std::string identity() const override { return inner_->identity(); }
  IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    ++reads_;
    return inner_->readSome(offset, out);
  }
  ReadHints readHints() const override { return hints_; }
  std::uint64_t reads() const { return reads_; }

 private:
  std::shared_ptr<const ByteSource> inner_;
  ReadHints hints_;
  mutable std::atomic<std::uint64_t> reads_{0};
};

constexpr ReadHints kRemoteHints{64 * 1024, 1024 * 1024};

void expectConsistent(const BrickCache& cache) {
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.bytesResident, c.bricksResident * cache.brickBytes()) << c.toString();
}

TEST(BrickCache, CountsHitsMissesAndBytesRead) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 100 * ts.brickBytes(), 0);
  const BrickKey a = ts.stored[0];
  {
    AcquireResult r = cache.acquire(a);
    ASSERT_TRUE(r) << r.error.message();
    EXPECT_EQ(r.brick.key(), a);
  }
  ASSERT_TRUE(cache.acquire(a));
  ASSERT_TRUE(cache.tryAcquire(a).has_value());
  EXPECT_FALSE(cache.tryAcquire(ts.stored[1]).has_value());  // a probe: counts nothing
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.misses, 1u);
  EXPECT_EQ(c.hits, 2u);
  EXPECT_EQ(c.sharedLoads, 0u);
  EXPECT_EQ(c.bytesRead, ts.store->find(a)->payloadSize);
  EXPECT_EQ(c.bricksResident, 1u);
  EXPECT_EQ(c.bytesResident, ts.brickBytes());
  EXPECT_EQ(c.evictions, 0u);
  EXPECT_NE(c.toString().find("hits 2 misses 1"), std::string::npos) << c.toString();
  EXPECT_TRUE(cache.contains(a));
  EXPECT_FALSE(cache.contains(ts.stored[1]));
}

TEST(BrickCache, ReturnsTheSameVoxelsAsStoreReadBrick) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 1ull << 30, 0);
  for (const auto& [key, voxels] : ts.reference) {
    AcquireResult r = cache.acquire(key);
    ASSERT_TRUE(r) << key.toString() << ": " << r.error.message();
    EXPECT_TRUE(ts.matches(r.brick)) << key.toString();
  }
  // Second pass from the cache.
  for (const auto& [key, voxels] : ts.reference) {
    AcquireResult r = cache.acquire(key);
    ASSERT_TRUE(r);
    EXPECT_TRUE(ts.matches(r.brick)) << key.toString();
  }
  EXPECT_EQ(cache.counters().loadErrors, 0u);
}

TEST(BrickCache, EvictsLeastRecentlyUsedFirst) {
  TestStore ts;
  ASSERT_GE(ts.stored.size(), 5u);
  const BrickKey a = ts.stored[0], b = ts.stored[1], c = ts.stored[2], d = ts.stored[3],
                 e = ts.stored[4];
  BrickCache cache(ts.store, ts.codecs, 3 * ts.brickBytes(), 0);
  for (const BrickKey& k : {a, b, c}) ASSERT_TRUE(cache.acquire(k));
  ASSERT_TRUE(cache.acquire(a));  // order, oldest first: b c a
  ASSERT_TRUE(cache.acquire(d));  // evicts b: c a d
  EXPECT_FALSE(cache.contains(b));
  EXPECT_TRUE(cache.contains(a) && cache.contains(c) && cache.contains(d));
  ASSERT_TRUE(cache.tryAcquire(c).has_value());  // a d c
  ASSERT_TRUE(cache.acquire(e));                 // evicts a: d c e
  EXPECT_FALSE(cache.contains(a));
  EXPECT_TRUE(cache.contains(c) && cache.contains(d) && cache.contains(e));
  const BrickCacheCounters counters = cache.counters();
  EXPECT_EQ(counters.evictions, 2u);
  EXPECT_EQ(counters.bricksResident, 3u);
  EXPECT_EQ(counters.bytesResident, 3 * ts.brickBytes());
}

TEST(BrickCache, CountsReleaseOfTheLastPinAsUse) {
  TestStore ts;
  const BrickKey a = ts.stored[0], b = ts.stored[1], c = ts.stored[2];
  BrickCache cache(ts.store, ts.codecs, 2 * ts.brickBytes(), 0);
  AcquireResult held = cache.acquire(a);
  ASSERT_TRUE(held);
  ASSERT_TRUE(cache.acquire(b));
  held.brick.reset();             // a was acquired first but released last: b a
  ASSERT_TRUE(cache.acquire(c));  // evicts b
  EXPECT_TRUE(cache.contains(a));
  EXPECT_FALSE(cache.contains(b));
}

TEST(BrickCache, NeverExceedsTheBudgetOverThousandsOfRandomAcquires) {
  TestStore ts;
  constexpr std::uint64_t kBudgetBricks = 10;
  BrickCache cache(ts.store, ts.codecs, kBudgetBricks * ts.brickBytes(), 0);
  std::mt19937 rng(7);
  std::vector<PinnedBrick> held;
  for (int n = 0; n < 5000; ++n) {
    const BrickKey key = ts.stored[rng() % ts.stored.size()];
    AcquireResult r = cache.acquire(key);
    ASSERT_TRUE(r) << r.error.message();
    if (n % 97 == 0) {
      ASSERT_TRUE(ts.matches(r.brick));
    }
    // Hold up to 3 bricks at a time, released in random order.
    if (rng() % 4 == 0 && held.size() < 3) held.push_back(std::move(r.brick));
    if (!held.empty() && rng() % 3 == 0) held.erase(held.begin() + long(rng() % held.size()));
    const BrickCacheCounters c = cache.counters();
    ASSERT_LE(c.bytesResident, kBudgetBricks * ts.brickBytes()) << "after " << n;
    ASSERT_EQ(c.bytesResident, c.bricksResident * ts.brickBytes());
  }
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.hits + c.misses, 5000u);
  EXPECT_GT(c.evictions, 0u);
  EXPECT_EQ(c.overBudgetLoads, 0u);
}

TEST(BrickCache, NeverEvictsPinnedBricks) {
  TestStore ts;
  ASSERT_GE(ts.stored.size(), 20u);
  BrickCache cache(ts.store, ts.codecs, 2 * ts.brickBytes(), 0);
  AcquireResult pinned = cache.acquire(ts.stored[0]);
  ASSERT_TRUE(pinned);
  for (std::size_t n = 1; n < 20; ++n) ASSERT_TRUE(cache.acquire(ts.stored[n]));
  EXPECT_TRUE(cache.contains(ts.stored[0]));
  EXPECT_TRUE(ts.matches(pinned.brick));
  EXPECT_EQ(cache.counters().evictions, 18u);  // bricks 1..18 passed through the other slot
}

TEST(BrickCache, LoadsOverBudgetWhenEverythingIsPinnedAndTrimsOnRelease) {
  TestStore ts;
  const BrickKey a = ts.stored[0], b = ts.stored[1], c = ts.stored[2];
  BrickCache cache(ts.store, ts.codecs, 2 * ts.brickBytes(), 0);
  AcquireResult ha = cache.acquire(a), hb = cache.acquire(b);
  ASSERT_TRUE(ha && hb);
  {
    AcquireResult hc = cache.acquire(c);
    ASSERT_TRUE(hc);
    EXPECT_TRUE(ts.matches(hc.brick));
    const BrickCacheCounters counters = cache.counters();
    EXPECT_EQ(counters.overBudgetLoads, 1u);
    EXPECT_EQ(counters.bytesResident, 3 * ts.brickBytes());
  }
  // c, the only unpinned brick, goes as soon as it is released.
  EXPECT_EQ(cache.counters().bytesResident, 2 * ts.brickBytes());
  EXPECT_FALSE(cache.contains(c));
  EXPECT_TRUE(cache.contains(a) && cache.contains(b));
}

TEST(BrickCache, ServesEmptyBricksWithoutReadingOrCaching) {
  TestStore ts;
  ASSERT_FALSE(ts.empty.empty()) << "the phantom store has no empty brick";
  BrickCache cache(ts.store, ts.codecs, 4 * ts.brickBytes(), 2);
  const BrickKey key = ts.empty[0];
  AcquireResult r = cache.acquire(key);
  ASSERT_TRUE(r);
  EXPECT_TRUE(ts.matches(r.brick));
  std::optional<PinnedBrick> probe = cache.tryAcquire(key);
  ASSERT_TRUE(probe.has_value());
  EXPECT_TRUE(ts.matches(*probe));
  cache.prefetch({{key, 1.0f}});
  cache.waitIdle();
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.emptyHits, 2u);
  EXPECT_EQ(c.hits + c.misses + c.prefetchLoads + c.bytesRead + c.bytesResident, 0u)
      << c.toString();
  EXPECT_FALSE(cache.contains(key));
}

TEST(BrickCache, RejectsKeysOutsideTheOctree) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 4 * ts.brickBytes(), 1);
  const BrickKey outside{0, 1000, 0, 0};
  EXPECT_EQ(cache.acquire(outside).error, Errc::kNoSuchBrick);
  EXPECT_EQ(cache.acquire({99, 0, 0, 0}).error, Errc::kNoSuchBrick);
  EXPECT_FALSE(cache.tryAcquire(outside).has_value());
  cache.prefetch({{outside, 1.0f}});
  cache.waitIdle();
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.misses + c.loadErrors + c.bricksResident, 0u) << c.toString();
}

TEST(BrickCache, ReportsACorruptBrickWithoutBreakingOthers) {
  TestStore ts;
  const BrickKey bad = ts.stored[3], good = ts.stored[4];
  std::vector<std::byte> bytes = testing::readBytes(ts.path);
  const BrickInfo* info = ts.store->find(bad);
  bytes[info->payloadOffset + info->payloadSize / 2] ^= std::byte{0x40};
  const std::string copy = ts.dir.file("corrupt.vbs");
  testing::writeBytes(copy, bytes);
  auto store = Store::open(copy);  // the index is intact; only the payload is damaged

  BrickCache cache(store, ts.codecs, 8 * ts.brickBytes(), 1);
  EXPECT_EQ(cache.acquire(bad).error, Errc::kChecksumMismatch);
  AcquireResult r = cache.acquire(good);
  ASSERT_TRUE(r);
  EXPECT_TRUE(ts.matches(r.brick));
  // Not cached: a second acquire reads (and fails) again.
  EXPECT_EQ(cache.acquire(bad).error, Errc::kChecksumMismatch);
  EXPECT_EQ(cache.lastFailure(bad), std::error_code(Errc::kChecksumMismatch));
  EXPECT_FALSE(cache.lastFailure(good));
  // Prefetch skips a brick whose last load failed (only acquire retries it).
  cache.prefetch({{bad, 2.0f}, {ts.stored[5], 1.0f}});
  cache.waitIdle();
  EXPECT_TRUE(cache.contains(ts.stored[5]));
  EXPECT_FALSE(cache.contains(bad));
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.loadErrors, 2u);
  EXPECT_EQ(c.bricksResident, 2u);
  expectConsistent(cache);

  // A failure seen first by a prefetch worker is recorded the same way.
  BrickCache fresh(store, ts.codecs, 8 * ts.brickBytes(), 1);
  fresh.prefetch({{bad, 1.0f}});
  fresh.waitIdle();
  EXPECT_EQ(fresh.lastFailure(bad), std::error_code(Errc::kChecksumMismatch));
  EXPECT_EQ(fresh.counters().loadErrors, 1u);
}

TEST(BrickCache, PrefetchLoadsTheHighestPrioritiesThatFitTheBudget) {
  TestStore ts;
  ASSERT_GE(ts.stored.size(), 12u);
  constexpr std::uint64_t kFits = 4;
  BrickCache cache(ts.store, ts.codecs, kFits * ts.brickBytes(), 3);
  // Priorities out of order; the top four are stored[8..11].
  std::vector<PrefetchRequest> requests;
  for (std::size_t n = 0; n < 12; ++n)
    requests.push_back({ts.stored[(n * 5) % 12], float((n * 5) % 12)});
  cache.prefetch(requests);
  cache.waitIdle();
  for (std::size_t n = 0; n < 12; ++n)
    EXPECT_EQ(cache.contains(ts.stored[n]), n >= 12 - kFits) << "brick " << n;
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, kFits);
  EXPECT_EQ(c.cancelledPrefetches, 12 - kFits);
  EXPECT_EQ(c.evictions, 0u);
  EXPECT_EQ(c.misses, 0u);
  for (std::size_t n = 12 - kFits; n < 12; ++n) {
    std::optional<PinnedBrick> brick = cache.tryAcquire(ts.stored[n]);
    ASSERT_TRUE(brick.has_value());
    EXPECT_TRUE(ts.matches(*brick));
  }
}

TEST(BrickCache, CoalescesAdjacentPrefetchesIntoOneReadWhenTheSourceAsksForIt) {
  TestStore ts;
  std::vector<PrefetchRequest> requests;
  for (const BrickKey& key : ts.stored) requests.push_back({key, 1.0f});
  for (const bool remote : {false, true}) {
    auto source = std::make_shared<HintedSource>(ts.path, remote ? kRemoteHints : ReadHints{});
    auto store = Store::open(source, ts.codecs);
    BrickCache cache(store, ts.codecs, 4096 * ts.brickBytes(), 2);
    const std::uint64_t opened = source->reads();
    cache.prefetch(requests);
    cache.waitIdle();
    const BrickCacheCounters c = cache.counters();
    const std::uint64_t reads = source->reads() - opened;
    EXPECT_EQ(c.prefetchLoads, ts.stored.size()) << c.toString();
    EXPECT_EQ(c.loadErrors, 0u);
    std::uint64_t payload = 0;
    for (const BrickKey& key : ts.stored) {
      payload += store->find(key)->payloadSize;
      std::optional<PinnedBrick> brick = cache.tryAcquire(key);
      ASSERT_TRUE(brick.has_value()) << key.toString();
      EXPECT_TRUE(ts.matches(*brick)) << key.toString();
    }
    EXPECT_EQ(c.bytesRead, payload);
    if (remote) {
      // A few reads of up to 1 MiB instead of one per brick.
      EXPECT_GT(c.coalescedReads, 0u) << c.toString();
      EXPECT_LT(reads, ts.stored.size() / 4) << c.toString();
      EXPECT_EQ(c.coalescedBricks + reads, ts.stored.size()) << c.toString();  // a head each
    } else {
      // A local file asks for nothing: a read per brick, as before.
      EXPECT_EQ(reads, ts.stored.size());
      EXPECT_EQ(c.coalescedReads, 0u);
      EXPECT_EQ(c.coalescedBricks, 0u);
    }
    expectConsistent(cache);
  }
}

TEST(BrickCache, CoalescingKeepsTheHighestPrioritiesThatFitTheBudget) {
  // PrefetchLoadsTheHighestPrioritiesThatFitTheBudget with coalescing: a brick
  // taken along with another's read never takes the room of a higher one.
  TestStore ts;
  ASSERT_GE(ts.stored.size(), 12u);
  constexpr std::uint64_t kFits = 4;
  auto source = std::make_shared<HintedSource>(ts.path, kRemoteHints);
  auto store = Store::open(source, ts.codecs);
  BrickCache cache(store, ts.codecs, kFits * ts.brickBytes(), 3);
  std::vector<PrefetchRequest> requests;
  for (std::size_t n = 0; n < 12; ++n)
    requests.push_back({ts.stored[(n * 5) % 12], float((n * 5) % 12)});
  cache.prefetch(requests);
  cache.waitIdle();
  for (std::size_t n = 0; n < 12; ++n)
    EXPECT_EQ(cache.contains(ts.stored[n]), n >= 12 - kFits) << "brick " << n;
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, kFits) << c.toString();
  EXPECT_EQ(c.cancelledPrefetches, 12 - kFits);
  EXPECT_EQ(c.evictions, 0u);
  EXPECT_LE(c.bytesResident, kFits * ts.brickBytes());
  for (std::size_t n = 12 - kFits; n < 12; ++n) {
    std::optional<PinnedBrick> brick = cache.tryAcquire(ts.stored[n]);
    ASSERT_TRUE(brick.has_value());
    EXPECT_TRUE(ts.matches(*brick));
  }
}

TEST(BrickCache, ACorruptBrickInACoalescedReadFailsAlone) {
  TestStore ts;
  const BrickKey bad = ts.stored[ts.stored.size() / 2];
  std::vector<std::byte> bytes = testing::readBytes(ts.path);
  const BrickInfo* info = ts.store->find(bad);
  bytes[info->payloadOffset + info->payloadSize / 2] ^= std::byte{0x40};
  const std::string copy = ts.dir.file("corrupt.vbs");
  testing::writeBytes(copy, bytes);
  auto source = std::make_shared<HintedSource>(copy, kRemoteHints);
  auto store = Store::open(source, ts.codecs);
  BrickCache cache(store, ts.codecs, 4096 * ts.brickBytes(), 1);
  std::vector<PrefetchRequest> requests;
  for (const BrickKey& key : ts.stored) requests.push_back({key, 1.0f});
  cache.prefetch(requests);
  cache.waitIdle();
  const BrickCacheCounters c = cache.counters();
  EXPECT_GT(c.coalescedReads, 0u) << c.toString();
  EXPECT_EQ(c.loadErrors, 1u) << c.toString();
  EXPECT_EQ(cache.lastFailure(bad), std::error_code(Errc::kChecksumMismatch));
  for (const BrickKey& key : ts.stored) {
    if (key == bad) continue;
    std::optional<PinnedBrick> brick = cache.tryAcquire(key);
    ASSERT_TRUE(brick.has_value()) << key.toString();
    EXPECT_TRUE(ts.matches(*brick)) << key.toString();
  }
  EXPECT_FALSE(cache.contains(bad));
  expectConsistent(cache);
}

TEST(BrickCache, PrefetchEvictsOnlyBricksOutsideItsCurrentList) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 3 * ts.brickBytes(), 1);
  for (std::size_t n = 0; n < 3; ++n) ASSERT_TRUE(cache.acquire(ts.stored[n]));
  // stored[1] is wanted again, so it stays; stored[0] and [2] make room for 10 and 11.
  cache.prefetch({{ts.stored[10], 3}, {ts.stored[1], 2}, {ts.stored[11], 1}, {ts.stored[12], 0}});
  cache.waitIdle();
  EXPECT_TRUE(cache.contains(ts.stored[1]) && cache.contains(ts.stored[10]) &&
              cache.contains(ts.stored[11]));
  EXPECT_FALSE(cache.contains(ts.stored[0]) || cache.contains(ts.stored[2]) ||
               cache.contains(ts.stored[12]));
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.evictions, 2u);
  EXPECT_EQ(c.cancelledPrefetches, 1u);
}

TEST(BrickCache, PrefetchStopsWhenEverythingIsPinned) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 2 * ts.brickBytes(), 1);
  AcquireResult a = cache.acquire(ts.stored[0]), b = cache.acquire(ts.stored[1]);
  ASSERT_TRUE(a && b);
  cache.prefetch({{ts.stored[2], 1}, {ts.stored[3], 0}});
  cache.waitIdle();
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, 0u);
  EXPECT_EQ(c.cancelledPrefetches, 2u);
  EXPECT_EQ(c.bytesResident, 2 * ts.brickBytes());
}

TEST(BrickCache, NewerPrefetchReplacesPendingRequests) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 1);
  GateOpener holdDecodes;
  const std::vector<PrefetchRequest> oldList = {
      {ts.stored[0], 9}, {ts.stored[1], 8}, {ts.stored[2], 7}, {ts.stored[3], 6}};
  cache.prefetch(oldList);
  // The worker is now decoding stored[0]; stored[1..3] are pending.
  ASSERT_TRUE(gate().waitForHeld(1));
  cache.prefetch({{ts.stored[4], 1}, {ts.stored[5], 2}});
  gate().open();
  cache.waitIdle();
  EXPECT_TRUE(cache.contains(ts.stored[0]));  // was in flight: finishes and stays
  for (std::size_t n = 1; n < 4; ++n) EXPECT_FALSE(cache.contains(ts.stored[n])) << n;
  EXPECT_TRUE(cache.contains(ts.stored[4]) && cache.contains(ts.stored[5]));
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, 3u);
  EXPECT_EQ(c.cancelledPrefetches, 3u);
}

TEST(BrickCache, CancelPrefetchDropsPendingRequests) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 1);
  GateOpener holdDecodes;
  std::vector<PrefetchRequest> requests;
  for (std::size_t n = 0; n < 10; ++n) requests.push_back({ts.stored[n], float(10 - n)});
  cache.prefetch(requests);
  ASSERT_TRUE(gate().waitForHeld(1));
  cache.cancelPrefetch();
  gate().open();
  cache.waitIdle();
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, 1u);
  EXPECT_EQ(c.cancelledPrefetches, 9u);
  EXPECT_TRUE(cache.contains(ts.stored[0]));
}

// Per-view prefetch queues: a view's newer list replaces only its own queue.
TEST(BrickCache, OneQueuesPrefetchDoesNotCancelAnothers) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 1);
  GateOpener holdDecodes;
  cache.prefetch(1, {{ts.stored[0], 9}, {ts.stored[1], 8}});
  ASSERT_TRUE(gate().waitForHeld(1));  // stored[0] is decoding; stored[1] pending
  cache.prefetch(2, {{ts.stored[2], 5}, {ts.stored[3], 4}});
  cache.prefetch(2, {{ts.stored[4], 3}});  // replaces queue 2's list only
  EXPECT_EQ(cache.counters().pendingPrefetches, 2u);
  gate().open();
  cache.waitIdle();
  EXPECT_TRUE(cache.contains(ts.stored[0]) && cache.contains(ts.stored[1]));
  EXPECT_FALSE(cache.contains(ts.stored[2]) || cache.contains(ts.stored[3]));
  EXPECT_TRUE(cache.contains(ts.stored[4]));
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, 3u);
  EXPECT_EQ(c.cancelledPrefetches, 2u);
  EXPECT_EQ(c.pendingPrefetches, 0u);
}

// Workers take the highest priority over all queues; a key two queues want is
// loaded once.
TEST(BrickCache, MergesQueuesByPriorityAndLoadsASharedKeyOnce) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 1);
  std::mutex orderMutex;
  std::vector<BrickKey> order;
  cache.setLoadCallback([&](const BrickKey& key, std::error_code ec) {
    EXPECT_FALSE(ec);
    std::lock_guard lock(orderMutex);
    order.push_back(key);
  });
  GateOpener holdDecodes;
  cache.prefetch(3, {{ts.stored[9], 100}});
  ASSERT_TRUE(gate().waitForHeld(1));  // the worker is held: the queues fill meanwhile
  cache.prefetch(1, {{ts.stored[0], 1}, {ts.stored[1], 5}, {ts.stored[5], 2}});
  cache.prefetch(2, {{ts.stored[2], 3}, {ts.stored[3], 7}, {ts.stored[5], 6}});
  gate().open();
  cache.waitIdle();
  std::lock_guard lock(orderMutex);
  const std::vector<BrickKey> expected = {ts.stored[9], ts.stored[3], ts.stored[5],
                                          ts.stored[1], ts.stored[2], ts.stored[0]};
  EXPECT_EQ(order, expected);
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, 6u);  // stored[5] once
  EXPECT_EQ(c.bytesRead, [&] {
    std::uint64_t bytes = 0;
    for (const BrickKey& k : expected) bytes += ts.store->find(k)->payloadSize;
    return bytes;
  }());
  EXPECT_EQ(c.cancelledPrefetches, 0u);
}

TEST(BrickCache, CancelOfOneQueueKeepsTheOthers) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 1);
  GateOpener holdDecodes;
  cache.prefetch(3, {{ts.stored[9], 100}});
  ASSERT_TRUE(gate().waitForHeld(1));
  cache.prefetch(1, {{ts.stored[0], 9}, {ts.stored[1], 8}});
  cache.prefetch(2, {{ts.stored[2], 5}, {ts.stored[3], 4}});
  cache.cancelPrefetch(1);
  EXPECT_EQ(cache.counters().pendingPrefetches, 2u);
  gate().open();
  cache.waitIdle();
  EXPECT_FALSE(cache.contains(ts.stored[0]) || cache.contains(ts.stored[1]));
  EXPECT_TRUE(cache.contains(ts.stored[2]) && cache.contains(ts.stored[3]));
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.cancelledPrefetches, 2u);
  EXPECT_EQ(c.prefetchLoads, 3u);
}

// One view's prefetch never pushes out the bricks of another view's current
// list; once that view's queue is cancelled, they may go.
TEST(BrickCache, PrefetchKeepsBricksOfOtherQueuesCurrentLists) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 3 * ts.brickBytes(), 1);
  cache.prefetch(1, {{ts.stored[0], 2}, {ts.stored[1], 1}});
  cache.waitIdle();
  cache.prefetch(2, {{ts.stored[2], 9}, {ts.stored[3], 8}, {ts.stored[4], 7}});
  cache.waitIdle();
  EXPECT_TRUE(cache.contains(ts.stored[0]) && cache.contains(ts.stored[1]) &&
              cache.contains(ts.stored[2]));
  EXPECT_FALSE(cache.contains(ts.stored[3]) || cache.contains(ts.stored[4]));
  BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.evictions, 0u);
  EXPECT_EQ(c.cancelledPrefetches, 2u);
  cache.cancelPrefetch(1);
  cache.prefetch(2, {{ts.stored[2], 9}, {ts.stored[3], 8}});
  cache.waitIdle();
  EXPECT_TRUE(cache.contains(ts.stored[2]) && cache.contains(ts.stored[3]));
  c = cache.counters();
  EXPECT_EQ(c.evictions, 1u);
  EXPECT_EQ(c.bytesResident, 3 * ts.brickBytes());
}

TEST(BrickCache, LoweringTheBudgetEvictsAtOnce) {
  TestStore ts;
  BrickCache cache(ts.store, ts.codecs, 4 * ts.brickBytes(), 0);
  for (std::size_t n = 0; n < 4; ++n) ASSERT_TRUE(cache.acquire(ts.stored[n]));
  cache.setBudgetBytes(2 * ts.brickBytes());
  EXPECT_EQ(cache.budgetBytes(), 2 * ts.brickBytes());
  EXPECT_FALSE(cache.contains(ts.stored[0]) || cache.contains(ts.stored[1]));
  EXPECT_TRUE(cache.contains(ts.stored[2]) && cache.contains(ts.stored[3]));
  EXPECT_EQ(cache.counters().evictions, 2u);
}

TEST(BrickCache, DestructorStopsWorkersWithALongQueue) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  std::vector<PrefetchRequest> requests;
  for (const BrickKey& key : ts.stored) requests.push_back({key, 0});
  ASSERT_GT(requests.size(), 100u);
  std::uint64_t before = gate().passed();
  std::jthread opener;  // joined last, after the cache is gone
  {
    GateOpener holdDecodes;  // outlives the cache: the destructor runs with the gate closed
    BrickCache cache(ts.store, gated, 1ull << 30, 2);
    cache.prefetch(requests);
    // Let the two loads in flight finish only after the destructor below has
    // dropped the queue; it must then not wait for the rest of the list.
    opener = std::jthread([] {
      gate().waitForHeld(2);
      std::this_thread::sleep_for(200ms);
      gate().open();
    });
    ASSERT_TRUE(gate().waitForHeld(2));  // both workers are inside a load
  }
  // Two loads were in flight; the bound leaves room for a destructor that
  // starts late on a busy machine while still proving the list was dropped.
  EXPECT_LT(gate().passed() - before, 20u);
}

TEST(BrickCache, ConcurrentAcquiresOfOneMissingBrickLoadItOnce) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 0);
  const BrickKey key = ts.stored[0];
  std::atomic<int> ok{0};
  auto reader = [&] {
    AcquireResult r = cache.acquire(key);
    if (r && ts.matches(r.brick)) ++ok;
  };
  std::jthread first, second;  // joined after the gate opens, also when an assertion fails
  GateOpener holdDecodes;
  first = std::jthread(reader);
  ASSERT_TRUE(gate().waitForHeld(1));  // the first reader is decoding
  second = std::jthread(reader);
  ASSERT_TRUE(eventually([&] { return cache.counters().sharedLoads >= 1; }));
  gate().open();
  first.join();
  second.join();
  EXPECT_EQ(ok.load(), 2);
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.misses, 2u);
  EXPECT_EQ(c.sharedLoads, 1u);
  EXPECT_EQ(c.bytesRead, ts.store->find(key)->payloadSize);
  EXPECT_EQ(c.bricksResident, 1u);
}

TEST(BrickCache, AcquireWaitsForABrickThatPrefetchIsLoading) {
  TestStore ts;
  const codec::CodecRegistry gated = gatedRegistry();
  BrickCache cache(ts.store, gated, 1ull << 30, 1);
  const BrickKey key = ts.stored[0];
  std::atomic<bool> matched = false;
  std::jthread reader;  // joined after the gate opens, also when an assertion fails
  GateOpener holdDecodes;
  cache.prefetch({{key, 1}});
  ASSERT_TRUE(gate().waitForHeld(1));
  reader = std::jthread([&] {
    AcquireResult r = cache.acquire(key);
    matched = r && ts.matches(r.brick);
  });
  ASSERT_TRUE(eventually([&] { return cache.counters().sharedLoads >= 1; }));
  gate().open();
  reader.join();
  EXPECT_TRUE(matched);
  const BrickCacheCounters c = cache.counters();
  EXPECT_EQ(c.prefetchLoads, 1u);
  EXPECT_EQ(c.bytesRead, ts.store->find(key)->payloadSize);
}

// Six threads acquiring, prefetching and cancelling against two loaders:
// every brick they get is the right one (TSan runs it too).
void expectConcurrentReadersAndPrefetchersSeeCorrectVoxels(ApronCoding coding) {
  TestStore ts(PhantomKind::kSheppLogan, coding);
  std::vector<BrickKey> keys;
  for (const auto& [key, voxels] : ts.reference) keys.push_back(key);
  constexpr std::uint64_t kBudgetBricks = 24;
  constexpr int kThreads = 6;
  constexpr std::size_t kHeldPerThread = 2;
  BrickCache cache(ts.store, ts.codecs, kBudgetBricks * ts.brickBytes(), 2);
  // A fixed number of operations per thread, not a time slice: the checks
  // below count events, whatever the machine's speed (or a sanitizer's).
  constexpr int kOpsPerThread = 400;
  std::atomic<std::uint64_t> acquires{0}, acquireCalls{0}, wrong{0}, failures{0}, overBudget{0};
  auto hammer = [&](unsigned seed) {
    std::mt19937 rng(seed);
    std::vector<PinnedBrick> held;
    for (int op = 0; op < kOpsPerThread; ++op) {
      const BrickKey key = keys[rng() % keys.size()];
      const unsigned action = rng() % 16;
      if (action == 0) {
        std::vector<PrefetchRequest> requests;
        for (int n = 0; n < 12; ++n)
          requests.push_back({keys[rng() % keys.size()], float(rng() % 8)});
        if (rng() % 2)
          cache.prefetch(std::move(requests));
        else
          cache.prefetch(seed % 3, std::move(requests));  // a queue per thread (some shared)
        continue;
      }
      if (action == 1) {
        if (rng() % 2)
          cache.cancelPrefetch();
        else
          cache.cancelPrefetch(seed % 3);
        continue;
      }
      PinnedBrick brick;
      if (action < 5) {
        if (auto probe = cache.tryAcquire(key)) brick = std::move(*probe);
      } else {
        ++acquireCalls;
        AcquireResult r = cache.acquire(key);
        if (!r) {
          ++failures;
          continue;
        }
        brick = std::move(r.brick);
      }
      if (!brick) continue;
      ++acquires;
      if (brick.key() != key || !ts.matches(brick)) ++wrong;
      if (held.size() < kHeldPerThread)
        held.push_back(std::move(brick));
      else
        held[rng() % held.size()] = std::move(brick);
      // Only pinned bricks may push the cache over budget: at most the ones held.
      const BrickCacheCounters c = cache.counters();
      if (c.bytesResident > (kBudgetBricks + kThreads * (kHeldPerThread + 1)) * ts.brickBytes())
        ++overBudget;
    }
  };
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) threads.emplace_back(hammer, unsigned(100 + t));
  for (auto& t : threads) t.join();
  cache.waitIdle();
  EXPECT_GT(acquireCalls.load(), std::uint64_t(kThreads * kOpsPerThread / 2));
  EXPECT_GE(acquires.load(), acquireCalls.load());  // every acquire() returned a brick
  EXPECT_EQ(wrong.load(), 0u);
  EXPECT_EQ(failures.load(), 0u);
  EXPECT_EQ(overBudget.load(), 0u);
  const BrickCacheCounters c = cache.counters();
  EXPECT_LE(c.bytesResident, kBudgetBricks * ts.brickBytes()) << c.toString();
  EXPECT_EQ(c.loadErrors, 0u);
  EXPECT_GT(c.evictions, 0u);
  expectConsistent(cache);
}

TEST(BrickCache, ConcurrentReadersAndPrefetchersSeeCorrectVoxels) {
  expectConcurrentReadersAndPrefetchersSeeCorrectVoxels(ApronCoding::kStored);
}

// The same with payloads that code only the interior: the loaders assemble
// bricks from neighbours through the store's shared cache of interiors.
TEST(BrickCache, ConcurrentReadersAndPrefetchersSeeCorrectVoxelsWithRebuiltAprons) {
  expectConcurrentReadersAndPrefetchersSeeCorrectVoxels(ApronCoding::kRebuilt);
}

}  // namespace
}  // namespace volstream::brickstore
