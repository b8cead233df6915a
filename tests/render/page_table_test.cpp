// The GPU cache's bookkeeping without GL: LRU order, capacity, pinning by frame,
// counters, and consistency against a simple model under random operations.
#include <volstream/render/page_table.h>

#include <map>
#include <random>

#include <gtest/gtest.h>

namespace volstream::render {
namespace {

using brickstore::BrickKey;

BrickKey key(std::uint32_t n) {
  return BrickKey{n % 3, n, n / 2, n / 5};
}

TEST(PageTable, FillsFreeSlotsBeforeEvicting) {
  PageTable table(4);
  for (std::uint32_t n = 0; n < 4; ++n) {
    const auto ins = table.insert(key(n));
    ASSERT_TRUE(ins);
    EXPECT_FALSE(ins->evicted);
  }
  EXPECT_EQ(table.counters().resident, 4u);
  EXPECT_EQ(table.counters().evictions, 0u);
  EXPECT_EQ(table.checkConsistency(), "");
}

TEST(PageTable, GrowKeepsResidentBricksAndHandsOutTheNewSlotsInOrder) {
  PageTable table(2);
  ASSERT_TRUE(table.insert(key(0)));
  ASSERT_TRUE(table.insert(key(1)));
  table.beginFrame();
  ASSERT_TRUE(table.acquire(key(0)));  // key 1 is the least recently used
  EXPECT_EQ(table.freeCount(), 0u);
  table.grow(5);
  EXPECT_EQ(table.slotCount(), 5u);
  EXPECT_EQ(table.freeCount(), 3u);
  EXPECT_EQ(table.checkConsistency(), "");
  EXPECT_EQ(*table.find(key(0)), 0u);
  EXPECT_EQ(*table.find(key(1)), 1u);
  for (std::uint32_t n = 2; n < 5; ++n) {
    const auto ins = table.insert(key(n));
    ASSERT_TRUE(ins);
    EXPECT_EQ(ins->slot, n);
    EXPECT_FALSE(ins->evicted);
  }
  // Full again: the least recently used brick from before the growth goes first.
  table.beginFrame();
  const auto ins = table.insert(key(9));
  ASSERT_TRUE(ins && ins->evicted);
  EXPECT_EQ(*ins->evicted, key(1));
  EXPECT_EQ(table.checkConsistency(), "");
  table.grow(5);  // no change
  EXPECT_EQ(table.slotCount(), 5u);
  EXPECT_EQ(table.freeCount(), 0u);
}

TEST(PageTable, EvictsLeastRecentlyUsedFirst) {
  PageTable table(3);
  for (std::uint32_t n = 0; n < 3; ++n) ASSERT_TRUE(table.insert(key(n)));
  table.beginFrame();
  ASSERT_TRUE(table.acquire(key(0)));  // key 1 is now the least recently used
  table.beginFrame();
  const auto ins = table.insert(key(7));
  ASSERT_TRUE(ins);
  ASSERT_TRUE(ins->evicted);
  EXPECT_EQ(*ins->evicted, key(1));
  EXPECT_FALSE(table.find(key(1)));
  EXPECT_EQ(table.find(key(7)), ins->slot);
  EXPECT_EQ(table.counters().evictions, 1u);
}

TEST(PageTable, NeverEvictsABrickUsedThisFrame) {
  PageTable table(2);
  ASSERT_TRUE(table.insert(key(0)));
  ASSERT_TRUE(table.insert(key(1)));
  // Same frame: both pinned, so a third brick finds no slot.
  EXPECT_FALSE(table.insert(key(2)));
  table.beginFrame();
  ASSERT_TRUE(table.touch(key(1)));
  EXPECT_TRUE(table.pinned(key(1)));
  EXPECT_FALSE(table.pinned(key(0)));
  const auto ins = table.insert(key(2));
  ASSERT_TRUE(ins);
  EXPECT_EQ(*ins->evicted, key(0));
  EXPECT_FALSE(table.insert(key(3)));  // key 1 and key 2 pinned now
  EXPECT_EQ(table.checkConsistency(), "");
}

TEST(PageTable, CountsHitsMissesAndUploads) {
  PageTable table(2);
  EXPECT_FALSE(table.acquire(key(0)));
  ASSERT_TRUE(table.insert(key(0)));
  EXPECT_TRUE(table.acquire(key(0)));
  EXPECT_TRUE(table.touch(key(0)));  // not counted
  const auto c = table.counters();
  EXPECT_EQ(c.hits, 1u);
  EXPECT_EQ(c.misses, 1u);
  EXPECT_EQ(c.uploads, 1u);
}

TEST(PageTable, EraseFreesTheSlot) {
  PageTable table(1);
  const auto ins = table.insert(key(0));
  ASSERT_TRUE(ins);
  table.erase(key(0));
  EXPECT_FALSE(table.find(key(0)));
  const auto again = table.insert(key(1));  // same frame, but the slot is free
  ASSERT_TRUE(again);
  EXPECT_EQ(again->slot, ins->slot);
  EXPECT_FALSE(again->evicted);
  EXPECT_EQ(table.checkConsistency(), "");
}

// Thousands of random frames of acquires, inserts, touches and erases checked
// against a model that records each key's last-use frame.
TEST(PageTable, StaysConsistentWithAModelUnderRandomOperations) {
  constexpr std::uint32_t kSlots = 37;
  PageTable table(kSlots);
  std::map<BrickKey, std::uint64_t> model;  // resident key -> last frame used
  std::mt19937 rng(1234);
  std::uniform_int_distribution<std::uint32_t> pickKey(0, 120);
  for (int frame = 0; frame < 2000; ++frame) {
    table.beginFrame();
    const int ops = int(rng() % 12);
    for (int op = 0; op < ops; ++op) {
      const BrickKey k = key(pickKey(rng));
      const bool resident = model.count(k) > 0;
      switch (rng() % 4) {
        case 0:
        case 1:
          if (resident) {
            ASSERT_TRUE(table.acquire(k));
            model[k] = table.frame();
          } else {
            ASSERT_FALSE(table.acquire(k));
            std::optional<BrickKey> lru;
            std::uint64_t oldest = ~0ull;
            for (const auto& [mk, used] : model)
              if (used < oldest) oldest = used, lru = mk;
            const bool full = model.size() == kSlots;
            const auto ins = table.insert(k);
            if (full && oldest == table.frame()) {
              ASSERT_FALSE(ins) << "evicted a pinned brick";
              break;
            }
            ASSERT_TRUE(ins);
            if (full) {
              ASSERT_TRUE(ins->evicted);
              // Any brick last used in the oldest frame is a valid LRU victim.
              ASSERT_EQ(model.at(ins->evicted->brick), oldest);
              model.erase(ins->evicted->brick);
            } else {
              ASSERT_FALSE(ins->evicted);
            }
            model[k] = table.frame();
          }
          break;
        case 2:
          if (resident) model[k] = table.frame();
          ASSERT_EQ(table.touch(k).has_value(), resident);
          break;
        case 3:
          if (rng() % 4 == 0) {
            table.erase(k);
            model.erase(k);
          }
          break;
      }
    }
    ASSERT_EQ(table.counters().resident, model.size());
    for (const auto& [mk, used] : model) ASSERT_EQ(table.pinned(mk), used == table.frame());
    const std::string problem = table.checkConsistency();
    ASSERT_EQ(problem, "") << "after frame " << frame;
  }
  EXPECT_GT(table.counters().evictions, 100u);
}

}  // namespace
}  // namespace volstream::render
