#include <volstream/brickstore/brick_cache.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <new>
#include <utility>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/codec/check.h>

namespace volstream::brickstore {

namespace detail {

// One cached brick. The bookkeeping fields are guarded by BrickCache::mutex_;
// `voxels` is written only by the loading thread while state == kLoading and is
// read-only once state == kReady (the state change under the mutex publishes it).
struct CachedBrick {
  enum class State { kLoading, kReady, kFailed };

  explicit CachedBrick(const BrickKey& k) : key(k) {}

  const BrickKey key;
  State state = State::kLoading;
  std::error_code error;  // set with kFailed, for the threads that waited
  std::unique_ptr<std::byte[]> voxels;
  int pins = 0;  // live handles plus threads waiting for the load
  bool inLru = false;
  std::list<CachedBrick*>::iterator lruPos;
  // The queues whose lists asked for this brick, with the prefetch() call
  // (generation) of each; prefetch does not evict a brick while one of these is
  // still its queue's current list. Stale pairs are pruned when one is added.
  std::vector<std::pair<std::uint64_t, std::uint64_t>> wantedBy;
};

}  // namespace detail

std::string BrickCacheCounters::toString() const {
  return fmt::format(
      "hits {} misses {} (shared {}) empty {} prefetched {} read {} B resident {} bricks / {} B "
      "evictions {} errors {} over-budget {} cancelled {} pending {} coalesced {} in {} reads",
      hits, misses, sharedLoads, emptyHits, prefetchLoads, bytesRead, bricksResident, bytesResident,
      evictions, loadErrors, overBudgetLoads, cancelledPrefetches, pendingPrefetches,
      coalescedBricks, coalescedReads);
}

PinnedBrick::PinnedBrick(PinnedBrick&& other) noexcept
    : cache_(std::exchange(other.cache_, nullptr)),
      entry_(std::exchange(other.entry_, nullptr)),
      key_(other.key_),
      voxels_(std::exchange(other.voxels_, {})) {}

PinnedBrick& PinnedBrick::operator=(PinnedBrick&& other) noexcept {
  if (this != &other) {
    reset();
    cache_ = std::exchange(other.cache_, nullptr);
    entry_ = std::exchange(other.entry_, nullptr);
    key_ = other.key_;
    voxels_ = std::exchange(other.voxels_, {});
  }
  return *this;
}

void PinnedBrick::reset() {
  if (!cache_) return;
  cache_->unpin(entry_);
  cache_ = nullptr;
  entry_ = nullptr;
  voxels_ = {};
}

BrickCache::BrickCache(std::shared_ptr<const Store> store, const codec::CodecRegistry& codecs,
                       std::uint64_t budgetBytes, int workerThreads)
    : store_(std::move(store)),
      codecs_(codecs),
      budgetBytes_(budgetBytes),
      brickBytes_(store_->brickShape().byteSize()),
      readHints_(store_->source().readHints()) {
  VS_CHECK(store_ != nullptr);
  VS_CHECK_GE(workerThreads, 0);
  emptyBrick_.resize(brickBytes_);
  fillBrick(store_->brickShape(), store_->header().background, emptyBrick_);
  workers_.reserve(std::size_t(workerThreads));
  for (int t = 0; t < workerThreads; ++t) workers_.emplace_back([this] { workerLoop(); });
}

BrickCache::~BrickCache() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
    cancelAllLocked();
  }
  workAvailable_.notify_all();
  // A worker in the middle of a load finishes it before it sees stop_.
  for (auto& worker : workers_) worker.join();
  std::lock_guard lock(mutex_);
  VS_CHECK_EQ(liveHandles_, 0u);
  VS_CHECK_EQ(inFlight_, 0);
}

AcquireResult BrickCache::acquire(const BrickKey& key) {
  const BrickInfo* info = store_->find(key);
  if (!info) return {{}, make_error_code(Errc::kNoSuchBrick)};
  std::unique_lock lock(mutex_);
  if (info->empty()) {
    ++counters_.emptyHits;
    ++liveHandles_;
    return {PinnedBrick(this, nullptr, key, emptyBrick_), {}};
  }
  if (auto it = entries_.find(key); it != entries_.end()) {
    // Keep our own reference: a failed load erases the entry from the map.
    std::shared_ptr<Entry> entry = it->second;
    if (entry->state == Entry::State::kReady) {
      ++counters_.hits;
      return {pinLocked(*entry), {}};
    }
    // In flight on another thread: wait rather than read it twice. The pin taken
    // now keeps the brick from being evicted between its arrival and our wakeup.
    ++counters_.misses;
    ++counters_.sharedLoads;
    ++entry->pins;
    loadDone_.wait(lock, [&] { return entry->state != Entry::State::kLoading; });
    if (entry->state == Entry::State::kFailed) {
      --entry->pins;
      return {{}, entry->error};
    }
    ++liveHandles_;
    return {PinnedBrick(this, entry.get(), key, {entry->voxels.get(), brickBytes_}), {}};
  }

  ++counters_.misses;
  if (makeRoomLocked(/*forPrefetch=*/false) == Room::kOverBudget) ++counters_.overBudgetLoads;
  // The loader's pin becomes the caller's handle.
  std::shared_ptr<Entry> entry = startLoadLocked(key, /*pins=*/1);
  lock.unlock();
  const std::error_code ec = load(*entry);
  lock.lock();
  finishLoadLocked(*entry, ec, /*prefetch=*/false);
  if (ec) return {{}, ec};
  ++liveHandles_;
  return {PinnedBrick(this, entry.get(), key, {entry->voxels.get(), brickBytes_}), {}};
}

std::optional<PinnedBrick> BrickCache::tryAcquire(const BrickKey& key) {
  const BrickInfo* info = store_->find(key);
  if (!info) return std::nullopt;
  std::lock_guard lock(mutex_);
  if (info->empty()) {
    ++counters_.emptyHits;
    ++liveHandles_;
    return PinnedBrick(this, nullptr, key, emptyBrick_);
  }
  auto it = entries_.find(key);
  if (it == entries_.end() || it->second->state != Entry::State::kReady) return std::nullopt;
  ++counters_.hits;
  return pinLocked(*it->second);
}

void BrickCache::prefetch(std::vector<PrefetchRequest> requests) {
  prefetch(0, std::move(requests));
}

void BrickCache::prefetch(std::uint64_t queue, std::vector<PrefetchRequest> requests) {
  // Sort outside the lock. NaN priorities sort last (a NaN in the comparator
  // would break its strict weak ordering). Highest first, ties in the given
  // order, then reversed so that pending.back() is the next to load.
  auto rank = [](float p) { return std::isnan(p) ? -std::numeric_limits<float>::infinity() : p; };
  std::stable_sort(requests.begin(), requests.end(),
                   [&](const PrefetchRequest& a, const PrefetchRequest& b) {
                     return rank(a.priority) > rank(b.priority);
                   });
  std::reverse(requests.begin(), requests.end());
  {
    std::lock_guard lock(mutex_);
    PrefetchQueue& q = queues_[queue];
    counters_.cancelledPrefetches += q.pending.size();
    pendingCount_ -= q.pending.size();
    q.pending.clear();
    if (workers_.empty() || stop_) {
      counters_.cancelledPrefetches += requests.size();
    } else {
      pendingCount_ += requests.size();
      q.pending = std::move(requests);
    }
    q.generation = ++generation_;
    notifyIfIdleLocked();
  }
  workAvailable_.notify_all();
}

void BrickCache::cancelPrefetch(std::uint64_t queue) {
  std::lock_guard lock(mutex_);
  if (auto it = queues_.find(queue); it != queues_.end()) {
    counters_.cancelledPrefetches += it->second.pending.size();
    pendingCount_ -= it->second.pending.size();
    queues_.erase(it);
  }
  notifyIfIdleLocked();
}

void BrickCache::cancelPrefetch() {
  std::lock_guard lock(mutex_);
  cancelAllLocked();
  notifyIfIdleLocked();
}

void BrickCache::cancelAllLocked() {
  for (auto& [number, q] : queues_) counters_.cancelledPrefetches += q.pending.size();
  queues_.clear();
  pendingCount_ = 0;
}

std::uint64_t BrickCache::budgetBytes() const {
  std::lock_guard lock(mutex_);
  return budgetBytes_;
}

void BrickCache::setBudgetBytes(std::uint64_t budgetBytes) {
  std::lock_guard lock(mutex_);
  budgetBytes_ = budgetBytes;
  trimToBudgetLocked();
}

void BrickCache::setLoadCallback(std::function<void(const BrickKey&, std::error_code)> callback) {
  std::lock_guard lock(mutex_);
  loadCallback_ = std::move(callback);
}

void BrickCache::waitIdle() {
  std::unique_lock lock(mutex_);
  idle_.wait(lock, [&] { return pendingCount_ == 0 && inFlight_ == 0 && callbacksRunning_ == 0; });
}

BrickCacheCounters BrickCache::counters() const {
  std::lock_guard lock(mutex_);
  BrickCacheCounters c = counters_;
  c.pendingPrefetches = pendingCount_;
  return c;
}

std::optional<std::error_code> BrickCache::lastFailure(const BrickKey& key) const {
  std::lock_guard lock(mutex_);
  if (auto it = failures_.find(key); it != failures_.end()) return it->second;
  return std::nullopt;
}

bool BrickCache::contains(const BrickKey& key) const {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(key);
  return it != entries_.end() && it->second->state == Entry::State::kReady;
}

BrickCache::Room BrickCache::makeRoomLocked(bool forPrefetch) {
  while (counters_.bytesResident + brickBytes_ > budgetBytes_) {
    // Oldest first; prefetch passes over the bricks of the current lists so
    // that lower-priority requests never push out higher ones (nor one
    // view's requests another's).
    auto victim = lru_.begin();
    if (forPrefetch)
      while (victim != lru_.end() && wantedLocked(**victim)) ++victim;
    if (victim == lru_.end()) return forPrefetch ? Room::kNoRoom : Room::kOverBudget;
    evictLocked(**victim);
  }
  return Room::kFits;
}

bool BrickCache::wantedLocked(const Entry& entry) const {
  for (const auto& [queue, generation] : entry.wantedBy)
    if (const auto it = queues_.find(queue);
        it != queues_.end() && it->second.generation == generation)
      return true;
  return false;
}

void BrickCache::markWantedLocked(Entry& entry, std::uint64_t queue) {
  std::erase_if(entry.wantedBy, [&](const std::pair<std::uint64_t, std::uint64_t>& w) {
    const auto it = queues_.find(w.first);
    return w.first == queue || it == queues_.end() || it->second.generation != w.second;
  });
  entry.wantedBy.emplace_back(queue, queues_.at(queue).generation);
}

void BrickCache::evictLocked(Entry& entry) {
  VS_DCHECK(entry.inLru && entry.pins == 0 && entry.state == Entry::State::kReady);
  lru_.erase(entry.lruPos);
  counters_.bytesResident -= brickBytes_;
  --counters_.bricksResident;
  ++counters_.evictions;
  const BrickKey key = entry.key;  // a copy: erasing destroys `entry`
  entries_.erase(key);
}

void BrickCache::trimToBudgetLocked() {
  while (counters_.bytesResident > budgetBytes_ && !lru_.empty()) evictLocked(*lru_.front());
}

void BrickCache::notifyIfIdleLocked() {
  if (pendingCount_ == 0 && inFlight_ == 0 && callbacksRunning_ == 0) idle_.notify_all();
}

PinnedBrick BrickCache::pinLocked(Entry& entry) {
  if (entry.pins++ == 0 && entry.inLru) {
    lru_.erase(entry.lruPos);
    entry.inLru = false;
  }
  ++liveHandles_;
  return PinnedBrick(this, &entry, entry.key, {entry.voxels.get(), brickBytes_});
}

std::shared_ptr<BrickCache::Entry> BrickCache::startLoadLocked(const BrickKey& key, int pins) {
  auto entry = std::make_shared<Entry>(key);
  entry->pins = pins;
  entries_.emplace(key, entry);
  // Counted from now on, so that the memory the load is about to allocate is
  // already within the budget.
  counters_.bytesResident += brickBytes_;
  ++counters_.bricksResident;
  ++inFlight_;
  return entry;
}

std::error_code BrickCache::load(Entry& entry) const {
  try {
    entry.voxels = std::make_unique_for_overwrite<std::byte[]>(brickBytes_);
  } catch (const std::bad_alloc&) {
    // Waiters must be woken with an error, not left behind an exception.
    return std::make_error_code(std::errc::not_enough_memory);
  }
  return store_->readBrick(entry.key, codecs_, {entry.voxels.get(), brickBytes_});
}

void BrickCache::finishLoadLocked(Entry& entry, std::error_code ec, bool prefetch) {
  --inFlight_;
  if (ec) {
    ++counters_.loadErrors;
    entry.state = Entry::State::kFailed;
    entry.error = ec;
    entry.voxels.reset();
    counters_.bytesResident -= brickBytes_;
    --counters_.bricksResident;
    // Not cached: the next acquire retries. Waiters hold their own reference.
    failures_[entry.key] = ec;
    entries_.erase(entry.key);
  } else {
    entry.state = Entry::State::kReady;
    failures_.erase(entry.key);
    counters_.bytesRead += store_->find(entry.key)->payloadSize;
    if (prefetch) ++counters_.prefetchLoads;
    if (entry.pins == 0) {
      entry.lruPos = lru_.insert(lru_.end(), &entry);
      entry.inLru = true;
    }
  }
  loadDone_.notify_all();
  notifyIfIdleLocked();
}

void BrickCache::unpin(Entry* entry) {
  std::lock_guard lock(mutex_);
  VS_CHECK_GT(liveHandles_, 0u);
  --liveHandles_;
  if (!entry) return;  // the shared empty brick
  VS_DCHECK(entry->pins > 0);
  if (--entry->pins == 0) {
    // Released means just used: most recently used end.
    entry->lruPos = lru_.insert(lru_.end(), entry);
    entry->inLru = true;
    // Over-budget loads made while everything was pinned are evicted now.
    trimToBudgetLocked();
  }
}

BrickCache::PrefetchQueue* BrickCache::nextQueueLocked(std::uint64_t& queue) {
  auto rank = [](float p) { return std::isnan(p) ? -std::numeric_limits<float>::infinity() : p; };
  PrefetchQueue* best = nullptr;
  for (auto& [number, q] : queues_) {
    if (q.pending.empty()) continue;
    // Strictly higher: ties go to the lower queue number (map order).
    if (!best || rank(q.pending.back().priority) > rank(best->pending.back().priority)) {
      best = &q;
      queue = number;
    }
  }
  return best;
}

void BrickCache::workerLoop() {
  std::unique_lock lock(mutex_);
  for (;;) {
    workAvailable_.wait(lock, [&] { return stop_ || pendingCount_ > 0; });
    if (stop_) return;
    std::uint64_t queue = 0;
    PrefetchQueue* q = nextQueueLocked(queue);
    VS_CHECK(q != nullptr);
    const PrefetchRequest request = q->pending.back();
    q->pending.pop_back();
    --pendingCount_;
    const BrickInfo* info = store_->find(request.key);
    if (!info || info->empty() || failures_.count(request.key)) {
      notifyIfIdleLocked();  // (a brick whose last load failed is retried by acquire only)
      continue;
    }
    if (auto it = entries_.find(request.key); it != entries_.end()) {
      // Resident or in flight (perhaps for another queue: loaded once): it
      // belongs to this queue's current list now, so keep it from prefetch
      // eviction and make it recently used.
      Entry& entry = *it->second;
      markWantedLocked(entry, queue);
      if (entry.inLru) lru_.splice(lru_.end(), lru_, entry.lruPos);
      notifyIfIdleLocked();
      continue;
    }
    if (makeRoomLocked(/*forPrefetch=*/true) != Room::kFits) {
      // Every brick has the same size, and this was the highest request of
      // every queue: nothing pending fits either.
      ++counters_.cancelledPrefetches;
      for (auto& [number, other] : queues_) {
        counters_.cancelledPrefetches += other.pending.size();
        other.pending.clear();
      }
      pendingCount_ = 0;
      notifyIfIdleLocked();
      continue;
    }
    std::vector<BatchedLoad> batch;
    batch.push_back({startLoadLocked(request.key, /*pins=*/0), queue});
    markWantedLocked(*batch[0].entry, queue);
    if (readHints_.coalesceMaxBytes > 0) coalesceLocked(batch);
    lock.unlock();
    std::vector<std::error_code> errors(batch.size());
    if (batch.size() == 1)
      errors[0] = load(*batch[0].entry);
    else
      loadBatch(batch, errors);
    lock.lock();
    const bool callback = bool(loadCallback_);
    // The cache is not idle until the callbacks have returned (waitIdle).
    if (callback) ++callbacksRunning_;
    for (std::size_t i = 0; i < batch.size(); ++i)
      finishLoadLocked(*batch[i].entry, errors[i], /*prefetch=*/true);
    if (!callback) continue;
    const auto call = loadCallback_;  // a copy: it may be replaced while it runs
    lock.unlock();
    for (std::size_t i = 0; i < batch.size(); ++i) call(batch[i].entry->key, errors[i]);
    lock.lock();
    --callbacksRunning_;
    notifyIfIdleLocked();
  }
}

void BrickCache::coalesceLocked(std::vector<BatchedLoad>& batch) {
  auto rank = [](float p) { return std::isnan(p) ? -std::numeric_limits<float>::infinity() : p; };
  const BrickInfo& head = *store_->find(batch[0].entry->key);
  const std::uint64_t maxBytes = readHints_.coalesceMaxBytes;
  const std::uint64_t gap = readHints_.coalesceGapBytes;
  // Candidates: pending requests for bricks not yet loaded whose payloads lie
  // within reach of the head's (no span can reach further than maxBytes).
  struct Candidate {
    std::uint64_t offset, end;
    std::uint64_t queue;
    PrefetchRequest request;
  };
  std::vector<Candidate> candidates;
  const std::uint64_t reachLo = head.payloadOffset > maxBytes ? head.payloadOffset - maxBytes : 0;
  const std::uint64_t reachHi = head.payloadOffset + maxBytes;
  for (const auto& [number, q] : queues_)
    for (const PrefetchRequest& r : q.pending) {
      const BrickInfo* info = store_->find(r.key);
      if (!info || info->empty() || info->payloadOffset < reachLo ||
          info->payloadOffset >= reachHi || entries_.count(r.key) || failures_.count(r.key))
        continue;
      candidates.push_back(
          {info->payloadOffset, info->payloadOffset + info->payloadSize, number, r});
    }
  if (candidates.empty()) return;

  // Budget: a candidate may join only if the room left holds it and every
  // pending request that ranks as high or higher (counted whether or not it is
  // resident already: a safe over-estimate), so that no brick the workers
  // would load before it is later refused for want of room.
  auto atOrAbove = [&](float priority) {
    const float p = rank(priority);
    std::uint64_t n = 0;
    for (const auto& [number, q] : queues_) {
      // pending is sorted by rank, ascending (back() is the highest).
      const auto it =
          std::partition_point(q.pending.begin(), q.pending.end(),
                               [&](const PrefetchRequest& r) { return rank(r.priority) < p; });
      n += std::uint64_t(q.pending.end() - it);
    }
    return n;
  };
  std::uint64_t need = 0;
  for (Candidate& c : candidates) need = std::max(need, atOrAbove(c.request.priority));
  const std::uint64_t freeBricks = counters_.bytesResident >= budgetBytes_
                                       ? 0
                                       : (budgetBytes_ - counters_.bytesResident) / brickBytes_;
  std::uint64_t room = freeBricks;
  // Bricks prefetch may evict count as room too; count no more than needed.
  for (auto it = lru_.begin(); it != lru_.end() && room < need; ++it)
    if (!wantedLocked(**it)) ++room;
  std::erase_if(candidates,
                [&](const Candidate& c) { return atOrAbove(c.request.priority) > room; });
  if (candidates.empty()) return;

  // Grow one span around the head, nearest payloads first on either side;
  // payloads that overlap (a hostile index) end the span on that side.
  std::sort(candidates.begin(), candidates.end(),
            [](const Candidate& a, const Candidate& b) { return a.offset < b.offset; });
  std::uint64_t first = head.payloadOffset, end = head.payloadOffset + head.payloadSize;
  auto right = std::lower_bound(candidates.begin(), candidates.end(), end,
                                [](const Candidate& c, std::uint64_t at) { return c.offset < at; });
  auto left = std::make_reverse_iterator(right);
  std::vector<const Candidate*> chosen;
  for (bool grew = true; grew;) {
    grew = false;
    // A key requested twice (two queues, or twice in a list) is taken once.
    auto taken = [&](const Candidate& c) {
      return std::any_of(chosen.begin(), chosen.end(),
                         [&](const Candidate* o) { return o->request.key == c.request.key; }) ||
             c.request.key == batch[0].entry->key;
    };
    if (right != candidates.end() && right->offset >= end && right->offset - end <= gap &&
        right->end - first <= maxBytes) {
      if (!taken(*right)) chosen.push_back(&*right);
      end = std::max(end, right->end);
      ++right;
      grew = true;
    }
    if (left != candidates.rend() && left->end <= first && first - left->end <= gap &&
        end - left->offset <= maxBytes) {
      if (!taken(*left)) chosen.push_back(&*left);
      first = left->offset;
      ++left;
      grew = true;
    }
  }

  for (const Candidate* c : chosen) {
    if (makeRoomLocked(/*forPrefetch=*/true) != Room::kFits)
      break;  // (defensive: room was counted)
    // Take the request out of its queue: it is in flight now.
    auto& pending = queues_.at(c->queue).pending;
    const auto it = std::find_if(pending.begin(), pending.end(),
                                 [&](const PrefetchRequest& r) { return r.key == c->request.key; });
    VS_CHECK(it != pending.end());
    pending.erase(it);
    --pendingCount_;
    batch.push_back({startLoadLocked(c->request.key, /*pins=*/0), c->queue});
    markWantedLocked(*batch.back().entry, c->queue);
  }
  if (batch.size() > 1) {
    ++counters_.coalescedReads;
    counters_.coalescedBricks += batch.size() - 1;
  }
}

void BrickCache::loadBatch(const std::vector<BatchedLoad>& batch,
                           std::vector<std::error_code>& errors) const {
  std::vector<BrickKey> keys;
  std::vector<std::span<std::byte>> outs;
  std::vector<std::size_t> which;  // batch index of keys[j]
  for (std::size_t i = 0; i < batch.size(); ++i) {
    Entry& entry = *batch[i].entry;
    try {
      entry.voxels = std::make_unique_for_overwrite<std::byte[]>(brickBytes_);
    } catch (const std::bad_alloc&) {
      errors[i] = std::make_error_code(std::errc::not_enough_memory);
      continue;
    }
    keys.push_back(entry.key);
    outs.emplace_back(entry.voxels.get(), brickBytes_);
    which.push_back(i);
  }
  std::vector<std::error_code> results(keys.size());
  store_->readBricks(keys, codecs_, outs, results);
  for (std::size_t j = 0; j < keys.size(); ++j) errors[which[j]] = results[j];
}

}  // namespace volstream::brickstore
