#include <volstream/render/page_table.h>

#include <fmt/format.h>

#include <volstream/codec/check.h>

namespace volstream::render {

using brickstore::BrickKey;

std::string PageKey::toString() const {
  return fmt::format("S{}:{}", store, brick.toString());
}

std::string PageTableCounters::toString() const {
  return fmt::format("resident {} hits {} misses {} uploads {} evictions {}", resident, hits,
                     misses, uploads, evictions);
}

PageTable::PageTable(std::uint32_t slotCount) : slots_(slotCount) {
  VS_CHECK_GE(slotCount, 1u);
  free_.reserve(slotCount);
  // Hand out low slots first (pop_back), so a small working set stays compact.
  for (std::uint32_t s = slotCount; s-- > 0;) free_.push_back(s);
}

void PageTable::grow(std::uint32_t slotCount) {
  const auto old = std::uint32_t(slots_.size());
  VS_CHECK_GE(slotCount, old);
  slots_.resize(slotCount);  // list iterators in the moved slots stay valid
  std::vector<std::uint32_t> free;
  free.reserve(free_.size() + (slotCount - old));
  for (std::uint32_t s = slotCount; s-- > old;) free.push_back(s);
  free.insert(free.end(), free_.begin(), free_.end());  // popped from the back: first
  free_ = std::move(free);
}

void PageTable::use(std::uint32_t slot) {
  Slot& s = slots_[slot];
  s.lastUsed = frame_;
  // Most recently used at the back: the LRU order is then also ordered by
  // lastUsed, so the front is pinned only when every slot is.
  lru_.splice(lru_.end(), lru_, s.lruPos);
}

std::optional<std::uint32_t> PageTable::acquire(const PageKey& key) {
  const auto slot = touch(key);
  ++(slot ? counters_.hits : counters_.misses);
  return slot;
}

std::optional<std::uint32_t> PageTable::touch(const PageKey& key) {
  const auto it = map_.find(key);
  if (it == map_.end()) return std::nullopt;
  use(it->second);
  return it->second;
}

std::optional<std::uint32_t> PageTable::find(const PageKey& key) const {
  const auto it = map_.find(key);
  if (it == map_.end()) return std::nullopt;
  return it->second;
}

bool PageTable::pinned(const PageKey& key) const {
  const auto it = map_.find(key);
  return it != map_.end() && slots_[it->second].lastUsed == frame_;
}

std::optional<PageTable::Insertion> PageTable::insert(const PageKey& key) {
  VS_CHECK(map_.find(key) == map_.end());
  Insertion result;
  if (!free_.empty()) {
    result.slot = free_.back();
    free_.pop_back();
    lru_.push_back(result.slot);
    slots_[result.slot].lruPos = std::prev(lru_.end());
  } else {
    const std::uint32_t victim = lru_.front();
    if (slots_[victim].lastUsed == frame_) return std::nullopt;  // all pinned
    result.slot = victim;
    result.evicted = slots_[victim].key;
    map_.erase(*slots_[victim].key);
    ++counters_.evictions;
  }
  slots_[result.slot].key = key;
  map_.emplace(key, result.slot);
  use(result.slot);
  ++counters_.uploads;
  return result;
}

void PageTable::erase(const PageKey& key) {
  const auto it = map_.find(key);
  if (it == map_.end()) return;
  Slot& s = slots_[it->second];
  lru_.erase(s.lruPos);
  s.key.reset();
  s.lastUsed = 0;
  free_.push_back(it->second);
  map_.erase(it);
}

PageTableCounters PageTable::counters() const {
  PageTableCounters c = counters_;
  c.resident = map_.size();
  return c;
}

std::string PageTable::checkConsistency() const {
  if (map_.size() + free_.size() != slots_.size())
    return fmt::format("{} mapped + {} free != {} slots", map_.size(), free_.size(), slots_.size());
  if (lru_.size() != map_.size())
    return fmt::format("LRU list has {} entries for {} resident bricks", lru_.size(), map_.size());
  for (const auto& [key, slot] : map_) {
    if (slot >= slots_.size())
      return fmt::format("{} maps to slot {} out of range", key.toString(), slot);
    if (slots_[slot].key != key)
      return fmt::format("{} maps to slot {} which holds another brick", key.toString(), slot);
  }
  std::vector<bool> seen(slots_.size(), false);
  std::uint64_t previous = 0;
  for (auto it = lru_.begin(); it != lru_.end(); ++it) {
    const std::uint32_t slot = *it;
    if (seen[slot]) return fmt::format("slot {} twice in the LRU list", slot);
    seen[slot] = true;
    const Slot& s = slots_[slot];
    if (!s.key) return fmt::format("free slot {} in the LRU list", slot);
    if (s.lruPos != it) return fmt::format("slot {} has a stale LRU position", slot);
    if (s.lastUsed < previous) return fmt::format("LRU list out of order at slot {}", slot);
    if (s.lastUsed > frame_) return fmt::format("slot {} used in a future frame", slot);
    previous = s.lastUsed;
  }
  for (const std::uint32_t slot : free_) {
    if (seen[slot]) return fmt::format("slot {} both free and occupied", slot);
    seen[slot] = true;
    if (slots_[slot].key) return fmt::format("free slot {} holds a brick", slot);
  }
  return {};
}

}  // namespace volstream::render
