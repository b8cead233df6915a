// The CPU brick cache: decoded bricks of one store under a byte budget, LRU
// eviction, pinning while in use, and prioritised, cancellable prefetch on
// worker threads (DESIGN.md data flow, "brickstore: CPU cache").
#pragma once

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <system_error>
#include <thread>
#include <unordered_map>
#include <vector>

#include <volstream/brickstore/octree_layout.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>

namespace volstream::brickstore {

/// A consistent snapshot of a cache's counters (all taken under one lock).
struct BrickCacheCounters {
  std::uint64_t hits = 0;    ///< acquire/tryAcquire served by a resident brick
  std::uint64_t misses = 0;  ///< acquire that found no resident brick (loaded or waited)
  /// Misses that waited for a load already in flight (another acquire or a
  /// prefetch) instead of reading the brick a second time. A brick is never
  /// loaded twice concurrently.
  std::uint64_t sharedLoads = 0;
  std::uint64_t emptyHits = 0;       ///< acquires of empty bricks (shared background, no I/O)
  std::uint64_t prefetchLoads = 0;   ///< bricks loaded by prefetch workers
  std::uint64_t bytesRead = 0;       ///< payload bytes read from the store file
  std::uint64_t bytesResident = 0;   ///< decoded bytes held now (including loads in flight)
  std::uint64_t bricksResident = 0;  ///< bricks held now (including loads in flight)
  std::uint64_t evictions = 0;
  std::uint64_t loadErrors = 0;  ///< reads or decodes that failed (by acquire or prefetch)
  /// acquire loads that had to go over the budget because every resident brick was pinned.
  std::uint64_t overBudgetLoads = 0;
  /// Prefetch requests dropped unstarted: replaced by a newer prefetch() into their queue,
  /// cancelPrefetch(), the destructor, or the budget being full of pinned and wanted bricks.
  std::uint64_t cancelledPrefetches = 0;
  /// Prefetch requests waiting now, over all queues.
  std::uint64_t pendingPrefetches = 0;
  /// Reads by prefetch workers that loaded several bricks at once (coalescing,
  /// see BrickCache), and the bricks they loaded beyond the first of each.
  std::uint64_t coalescedReads = 0;
  std::uint64_t coalescedBricks = 0;

  /// "hits 10 misses 2 (shared 0) empty 3 prefetched 4 read 1234 B resident 5 bricks / 233280 B
  /// evictions 1 errors 0 over-budget 0 cancelled 7 pending 0 coalesced 0 in 0 reads".
  std::string toString() const;
};

/// One entry of a prefetch list. Higher priority loads first.
struct PrefetchRequest {
  BrickKey key;
  float priority = 0;
};

class BrickCache;
namespace detail {
struct CachedBrick;  // a BrickCache entry; defined in brick_cache.cpp
}  // namespace detail

/// A decoded brick held in the cache. While a PinnedBrick exists the brick is
/// pinned: it is never evicted and its voxels stay valid. Move-only; releasing
/// (destruction or reset()) unpins. Every PinnedBrick must be released before its
/// BrickCache is destroyed. A PinnedBrick may be used and released on any
/// thread, but one object is not to be used by two threads at once.
class PinnedBrick {
 public:
  PinnedBrick() = default;
  PinnedBrick(PinnedBrick&& other) noexcept;
  PinnedBrick& operator=(PinnedBrick&& other) noexcept;
  PinnedBrick(const PinnedBrick&) = delete;
  PinnedBrick& operator=(const PinnedBrick&) = delete;
  ~PinnedBrick() { reset(); }

  /// False for a default-constructed or moved-from handle.
  bool valid() const { return cache_ != nullptr; }
  explicit operator bool() const { return valid(); }
  /// The brick's key. Only on a valid handle.
  const BrickKey& key() const { return key_; }
  /// Decoded voxels: Store::brickShape() of the store's type, x fastest. Empty
  /// span on an invalid handle.
  std::span<const std::byte> voxels() const { return voxels_; }
  /// Unpins now; the handle becomes invalid.
  void reset();

 private:
  friend class BrickCache;
  PinnedBrick(BrickCache* cache, detail::CachedBrick* entry, const BrickKey& key,
              std::span<const std::byte> voxels)
      : cache_(cache), entry_(entry), key_(key), voxels_(voxels) {}

  BrickCache* cache_ = nullptr;
  detail::CachedBrick* entry_ = nullptr;  // nullptr for the shared empty brick
  BrickKey key_;
  std::span<const std::byte> voxels_;
};

/// What acquire() gives: a pinned brick, or why it could not be loaded.
struct AcquireResult {
  PinnedBrick brick;      ///< valid exactly when !error
  std::error_code error;  ///< kNoSuchBrick, Store::readBrick's error (an errno,
                          ///< kTruncated, kChecksumMismatch, a codec::Errc: compare
                          ///< with a Condition), or std::errc::not_enough_memory if
                          ///< the brick's buffer could not be allocated
  explicit operator bool() const { return !error; }
};

/// Decoded bricks of one store, shared by any number of threads.
///
/// Budget: bytesResident counts every decoded brick held or being loaded. It
/// never exceeds the budget, with one exception: when acquire() needs a brick
/// and every resident brick is pinned, it loads the brick anyway (counting
/// overBudgetLoads) — a renderer that pins more than the budget has already
/// chosen to, and failing would only leave a hole. The excess is evicted as soon
/// as pins are released. Prefetch never goes over the budget.
///
/// Eviction: least recently used unpinned brick first; "used" is the last
/// acquire or the release of the last pin (a brick in use is not stale).
/// Prefetch evicts only bricks that are not part of any queue's current
/// request list (a brick is part of a list once a worker has taken its request
/// and loaded or found it), so a list longer than the budget keeps its
/// highest-priority bricks rather than cycling through them, and one view's
/// prefetch never pushes out bricks another view's current list loaded.
///
/// Prefetch queues: each view (renderer) owns a queue, named by a number the
/// caller chooses; prefetch(queue, list) replaces only that queue's pending
/// requests. Workers take the highest-priority request over all queues (ties:
/// the lower queue number first, then the order given), so the queues are
/// merged by priority; a key wanted by two queues is loaded once (the second
/// request finds it resident or in flight). When a request finds the budget
/// full of pinned and wanted bricks, every pending request of every queue is
/// cancelled: all bricks are the same size and the rest rank no higher.
///
/// Coalescing: when the store's source asks for it (ByteSource::readHints(),
/// an HTTP source does, a local file does not), a worker that takes a request
/// also takes the pending requests, of any queue, whose payloads lie within
/// coalesceGapBytes of the bricks taken so far, up to coalesceMaxBytes from
/// the first payload byte to the last, and reads them all with one
/// Store::readBricks (one request instead of one per brick; each brick is
/// still checksummed and decoded alone, and fails alone). A request joins only
/// when the budget still holds it and every pending request that ranks as high
/// as it or higher, so coalescing never makes a higher-priority brick miss the
/// budget; with the budget tight, loads go one by one as without it. Bricks
/// taken along are in flight like any other (cancellation no longer drops them).
///
/// Empty bricks (BrickInfo::empty()) are never read or cached: acquire() serves
/// them from one background-filled brick the cache owns, outside the budget,
/// counted as emptyHits (neither hit nor miss); prefetch skips them.
///
/// Thread-safety: every method may be called concurrently from any thread. One
/// mutex guards the bookkeeping; it is never held while a brick is read or
/// decoded (the Store reads lock-free with pread).
class BrickCache {
 public:
  /// `codecs` must outlive the cache. `budgetBytes` bounds the decoded bytes held
  /// (one brick is Store::brickShape().byteSize()). `workerThreads` prefetch
  /// workers are started; with 0, prefetch() cancels every request at once.
  BrickCache(std::shared_ptr<const Store> store, const codec::CodecRegistry& codecs,
             std::uint64_t budgetBytes, int workerThreads);
  /// Cancels pending prefetches, waits for loads in flight and joins the workers.
  /// VS_CHECKs that no PinnedBrick is alive.
  ~BrickCache();
  BrickCache(const BrickCache&) = delete;
  BrickCache& operator=(const BrickCache&) = delete;

  const Store& store() const { return *store_; }
  std::uint64_t budgetBytes() const;
  /// Decoded size of one brick.
  std::size_t brickBytes() const { return brickBytes_; }

  /// Returns `key` pinned, loading it on this thread if it is not resident (a
  /// miss), or waiting for it if another thread is already loading it. A failed
  /// load is not cached (the next acquire retries) and counts loadErrors;
  /// every thread waiting on it gets the same error. Errors: kNoSuchBrick for a
  /// key outside the octree (not counted), else Store::readBrick's errors.
  AcquireResult acquire(const BrickKey& key);

  /// Returns `key` pinned only if it is resident now (or empty); never loads or
  /// waits. Success counts a hit (or an emptyHit); nullopt counts nothing — it is
  /// a probe, the caller decides whether to fetch.
  std::optional<PinnedBrick> tryAcquire(const BrickKey& key);

  /// prefetch(0, requests): queue 0, for callers with one view.
  void prefetch(std::vector<PrefetchRequest> requests);
  /// Replaces `queue`'s pending requests with `requests` (the newest view wins:
  /// that queue's requests not yet started are dropped and counted as
  /// cancelledPrefetches; other queues keep theirs). Workers load them highest
  /// priority first (merged with the other queues, see above), skipping bricks
  /// that are resident, in flight, empty, outside the octree or whose last load
  /// failed. Loads already in flight finish and stay cached. With no worker
  /// threads every request is cancelled at once.
  void prefetch(std::uint64_t queue, std::vector<PrefetchRequest> requests);
  /// Drops `queue`'s pending requests (counted as cancelledPrefetches) and
  /// forgets the queue: the bricks of its list are no longer kept from
  /// prefetch eviction.
  void cancelPrefetch(std::uint64_t queue);
  /// cancelPrefetch for every queue.
  void cancelPrefetch();
  /// Blocks until no prefetch request is pending, no load (prefetch or
  /// acquire) is in flight and no load callback is running. For tests and
  /// orderly shutdown.
  void waitIdle();

  /// Changes the budget (a GpuBrickCache re-splits its CPU budget when stores
  /// are added); lowering it evicts unpinned bricks at once, least recently
  /// used first.
  void setBudgetBytes(std::uint64_t budgetBytes);
  /// Called on a worker thread after each prefetch load finished (ec set when
  /// it failed), outside the cache's lock; may call back into the cache. The
  /// callback must be thread-safe; setting it is.
  void setLoadCallback(std::function<void(const BrickKey&, std::error_code)> callback);

  BrickCacheCounters counters() const;
  /// Whether `key` is resident now (ready, not in flight). Counts nothing.
  bool contains(const BrickKey& key) const;
  /// The error of the most recent load of `key` if that load failed (by
  /// acquire or prefetch); cleared when a later load succeeds. Prefetch skips
  /// such keys (only acquire retries them), so a renderer that prefetches can
  /// tell a brick that is still coming from one that will not come.
  std::optional<std::error_code> lastFailure(const BrickKey& key) const;

 private:
  friend class PinnedBrick;
  using Entry = detail::CachedBrick;

  enum class Room { kFits, kOverBudget, kNoRoom };

  struct PrefetchQueue {
    std::vector<PrefetchRequest> pending;  // sorted so that back() is the next to load
    std::uint64_t generation = 0;          // the prefetch() call that filled it
  };

  // *Locked functions require mutex_ to be held by the caller.
  Room makeRoomLocked(bool forPrefetch);
  // Whether a current list of some queue holds `entry` (prefetch does not evict it).
  bool wantedLocked(const Entry& entry) const;
  void markWantedLocked(Entry& entry, std::uint64_t queue);
  void cancelAllLocked();
  void evictLocked(Entry& entry);
  void trimToBudgetLocked();
  void notifyIfIdleLocked();
  PinnedBrick pinLocked(Entry& entry);
  std::shared_ptr<Entry> startLoadLocked(const BrickKey& key, int pins);
  void finishLoadLocked(Entry& entry, std::error_code ec, bool prefetch);
  // Reads and decodes into `entry` without the lock (the entry is in the loading
  // state, which no other thread touches beyond its bookkeeping fields).
  std::error_code load(Entry& entry) const;
  void unpin(Entry* entry);
  void workerLoop();
  // A load a worker started: the entry and the queue whose request it was.
  struct BatchedLoad {
    std::shared_ptr<Entry> entry;
    std::uint64_t queue = 0;
  };
  // Coalescing: starts loads of the pending requests that lie close to
  // batch[0]'s payload in the store, and appends them to `batch`.
  void coalesceLocked(std::vector<BatchedLoad>& batch);
  // Reads and decodes the bricks of `batch` with one read; errors[i] per brick.
  void loadBatch(const std::vector<BatchedLoad>& batch, std::vector<std::error_code>& errors) const;
  // The queue whose next request has the highest priority; nullptr if none is pending.
  PrefetchQueue* nextQueueLocked(std::uint64_t& queue);

  const std::shared_ptr<const Store> store_;
  const codec::CodecRegistry& codecs_;
  std::uint64_t budgetBytes_;  // guarded by mutex_
  const std::size_t brickBytes_;
  const ReadHints readHints_;  // the store source's, fixed
  // The background-filled brick every empty key shares; immutable after construction.
  std::vector<std::byte> emptyBrick_;

  mutable std::mutex mutex_;
  std::condition_variable loadDone_;       // an entry left the loading state
  std::condition_variable workAvailable_;  // a queue gained requests, or stop_
  std::condition_variable idle_;           // no request pending and inFlight_ == 0
  // shared_ptr: a thread waiting on a load keeps the entry alive if the load
  // fails and the entry leaves the map.
  std::unordered_map<BrickKey, std::shared_ptr<Entry>, BrickKeyHash> entries_;
  std::list<Entry*> lru_;  // ready, unpinned entries; front = least recently used
  std::map<std::uint64_t, PrefetchQueue> queues_;  // by queue number
  std::uint64_t pendingCount_ = 0;                 // requests over all queues
  std::unordered_map<BrickKey, std::error_code, BrickKeyHash> failures_;  // see lastFailure()
  std::uint64_t generation_ = 0;  // bumped by every prefetch() call
  std::function<void(const BrickKey&, std::error_code)> loadCallback_;
  int inFlight_ = 0;
  int callbacksRunning_ = 0;       // load callbacks running outside the lock
  std::uint64_t liveHandles_ = 0;  // PinnedBricks alive, empty-brick ones included
  bool stop_ = false;
  BrickCacheCounters counters_;
  std::vector<std::thread> workers_;  // joined by the destructor before anything else dies
};

}  // namespace volstream::brickstore
