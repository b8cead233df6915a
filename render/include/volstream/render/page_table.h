// The bookkeeping half of the GPU brick cache: which brick lives in which atlas
// slot, least-recently-used replacement by frame, pinning of the bricks the
// current frame uses, and the cache counters (DESIGN.md "GPU cache"; Hadwiger
// et al. 2012 virtual texturing). Pure CPU code, unit-testable without GL; the
// renderer pairs it with the 3D texture atlas whose slots it numbers.
#pragma once

#include <cstddef>
#include <cstdint>
#include <list>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include <volstream/brickstore/octree_layout.h>

namespace volstream::render {

/// A page-table key: a brick of one store. Stores whose bricks share an atlas
/// (GpuBrickCache) are told apart by `store`; a BrickKey alone converts to a
/// key of store 0 (one-store tables).
struct PageKey {
  std::uint32_t store = 0;
  brickstore::BrickKey brick;

  PageKey() = default;
  PageKey(const brickstore::BrickKey& b) : brick(b) {}  // NOLINT: implicit, store 0
  PageKey(std::uint32_t s, const brickstore::BrickKey& b) : store(s), brick(b) {}
  auto operator<=>(const PageKey&) const = default;
  /// "S1:L2(3,1,0)".
  std::string toString() const;
};

struct PageKeyHash {
  std::size_t operator()(const PageKey& key) const noexcept {
    return brickstore::BrickKeyHash{}(key.brick) ^ (std::size_t(key.store) * 0x9E3779B97F4A7C15ull);
  }
};

struct PageTableCounters {
  std::uint64_t hits = 0;       ///< acquire() found the brick resident
  std::uint64_t misses = 0;     ///< acquire() did not
  std::uint64_t uploads = 0;    ///< insert() assigned a slot
  std::uint64_t evictions = 0;  ///< insert() replaced a resident brick
  std::uint64_t resident = 0;   ///< slots holding a brick now
  /// "resident 12/64 hits 40 misses 3 uploads 15 evictions 0".
  std::string toString() const;
};

/// BrickKey -> slot for a fixed number of slots. A brick used in the current
/// frame (acquire, touch or insert since the last beginFrame) is pinned: it is
/// never evicted in that frame. Not thread-safe (it belongs to the render thread).
class PageTable {
 public:
  /// `slotCount` >= 1 (VS_CHECK).
  explicit PageTable(std::uint32_t slotCount);

  std::uint32_t slotCount() const { return std::uint32_t(slots_.size()); }
  std::uint64_t frame() const { return frame_; }
  /// Starts a new frame: every pin of the previous frame is released.
  void beginFrame() { ++frame_; }

  /// The slot of `key` if resident, marking it used (pinned) this frame; counts a
  /// hit or a miss.
  std::optional<std::uint32_t> acquire(const PageKey& key);
  /// Like acquire() but counts nothing (for a fallback ancestor drawn in place of
  /// a missing brick).
  std::optional<std::uint32_t> touch(const PageKey& key);
  /// The slot of `key` if resident; changes nothing.
  std::optional<std::uint32_t> find(const PageKey& key) const;
  bool pinned(const PageKey& key) const;
  /// The brick in `slot` (< slotCount()), if any.
  const std::optional<PageKey>& keyAt(std::uint32_t slot) const { return slots_.at(slot).key; }

  struct Insertion {
    std::uint32_t slot = 0;
    std::optional<PageKey> evicted;  ///< the brick that lost the slot
  };
  /// Gives `key` (not resident: VS_CHECK) a slot: a free one, else the least
  /// recently used slot whose brick is not pinned, evicting it. The key is
  /// pinned for this frame. nullopt (counting nothing) when every slot is pinned.
  std::optional<Insertion> insert(const PageKey& key);
  /// Frees the slot of `key` (e.g. its upload failed); no-op if not resident.
  void erase(const PageKey& key);
  /// Slots holding no brick.
  std::uint32_t freeCount() const { return std::uint32_t(free_.size()); }
  /// Adds free slots up to `slotCount` (>= slotCount(): VS_CHECK); every
  /// resident brick keeps its slot, and the new slots are handed out after
  /// the free ones there were, lowest first.
  void grow(std::uint32_t slotCount);

  PageTableCounters counters() const;
  /// Checks every invariant (map and slots agree, LRU order by last use, free
  /// list complete); returns the first violation, or an empty string.
  std::string checkConsistency() const;

 private:
  struct Slot {
    std::optional<PageKey> key;
    std::uint64_t lastUsed = 0;
    std::list<std::uint32_t>::iterator lruPos;  // valid when key is set
  };
  void use(std::uint32_t slot);

  std::vector<Slot> slots_;
  std::unordered_map<PageKey, std::uint32_t, PageKeyHash> map_;
  std::list<std::uint32_t> lru_;     // occupied slots; front = least recently used
  std::vector<std::uint32_t> free_;  // unoccupied slots
  std::uint64_t frame_ = 1;
  PageTableCounters counters_;
};

}  // namespace volstream::render
