// codec::WorkerPool: threads started once and reused, every index run once,
// the first exception rethrown, nested and concurrent calls served inline.
#include <volstream/codec/worker_pool.h>

#include <atomic>
#include <chrono>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace volstream::codec {
namespace {

TEST(WorkerPool, RunsEveryIndexOnceOnSeveralThreadsAndReusesThem) {
  WorkerPool pool(4);
  EXPECT_EQ(pool.threads(), 4);
  std::set<std::thread::id> seen;
  std::mutex m;
  for (int call = 0; call < 200; ++call) {
    std::vector<int> hits(1000, 0);
    pool.parallelFor(hits.size(), [&](std::size_t i) {
      ++hits[i];
      std::lock_guard lock(m);
      seen.insert(std::this_thread::get_id());
    });
    for (std::size_t i = 0; i < hits.size(); ++i) ASSERT_EQ(hits[i], 1) << call << " " << i;
  }
  // The same four threads across 200 calls (the caller and three workers).
  EXPECT_GE(seen.size(), 2u);
  EXPECT_LE(seen.size(), 4u);
}

TEST(WorkerPool, ChunksCoverTheRangeExactly) {
  WorkerPool pool(3);
  std::vector<std::atomic<int>> hits(10007);
  std::atomic<std::size_t> chunks{0};
  pool.parallelChunks(hits.size(), 64, [&](std::size_t begin, std::size_t end) {
    EXPECT_LE(end - begin, 64u);
    for (std::size_t i = begin; i < end; ++i) ++hits[i];
    ++chunks;
  });
  for (std::size_t i = 0; i < hits.size(); ++i) ASSERT_EQ(hits[i], 1) << i;
  EXPECT_EQ(chunks, (hits.size() + 63) / 64);
  pool.parallelChunks(0, 64, [&](std::size_t, std::size_t) { FAIL() << "empty range ran"; });
}

TEST(WorkerPool, TheFirstExceptionIsRethrownAndThePoolStaysUsable) {
  WorkerPool pool(4);
  std::atomic<int> ran{0};
  // The other indices take 10 us each (100000 of them: 0.25 s on 4 threads),
  // far longer than the throwing one needs to unwind, even under ASan: before,
  // trivial indices could all start while index 10 was still unwinding.
  EXPECT_THROW(pool.parallelFor(100000,
                                [&](std::size_t i) {
                                  ++ran;
                                  if (i == 10) throw std::runtime_error("index 10");
                                  std::this_thread::sleep_for(std::chrono::microseconds(10));
                                }),
               std::runtime_error);
  // No new index starts after the failure (a few already running may finish).
  EXPECT_LT(ran.load(), 100000);
  std::atomic<int> after{0};
  pool.parallelFor(50, [&](std::size_t) { ++after; });
  EXPECT_EQ(after, 50);
}

TEST(WorkerPool, NestedAndConcurrentCallsRunInlineWithoutDeadlock) {
  WorkerPool pool(3);
  std::atomic<int> inner{0};
  pool.parallelFor(8, [&](std::size_t) { pool.parallelFor(5, [&](std::size_t) { ++inner; }); });
  EXPECT_EQ(inner, 40);
  std::atomic<int> total{0};
  std::vector<std::jthread> callers;
  for (int t = 0; t < 4; ++t)
    callers.emplace_back([&] {
      for (int k = 0; k < 50; ++k) pool.parallelFor(20, [&](std::size_t) { ++total; });
    });
  callers.clear();
  EXPECT_EQ(total, 4 * 50 * 20);
}

TEST(WorkerPool, OneThreadRunsInOrderOnTheCaller) {
  WorkerPool pool(0);  // clamped to 1
  EXPECT_EQ(pool.threads(), 1);
  std::vector<std::size_t> order;
  const std::thread::id caller = std::this_thread::get_id();
  pool.parallelFor(5, [&](std::size_t i) {
    EXPECT_EQ(std::this_thread::get_id(), caller);
    order.push_back(i);
  });
  EXPECT_EQ(order, (std::vector<std::size_t>{0, 1, 2, 3, 4}));
}

}  // namespace
}  // namespace volstream::codec
