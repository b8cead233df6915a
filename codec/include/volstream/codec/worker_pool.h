// A fixed set of worker threads, started once and reused by every parallel
// loop of a job (the builder's passes, a trainer's iterations).
#pragma once

#include <cstddef>
#include <functional>
#include <memory>

namespace volstream::codec {

class WorkerPool {
 public:
  /// `threads` is the parallelism including the calling thread: threads - 1
  /// workers are started now and joined by the destructor (at least 1).
  explicit WorkerPool(int threads);
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  int threads() const;

  /// Runs fn(i) for every i in [0, count) on the workers and the calling
  /// thread, and returns when all have finished. Indices are handed out in
  /// order to whichever thread is free, so callers that need results
  /// independent of the thread count write them per index. After the first
  /// exception no new index starts; it is rethrown here. A call from inside
  /// fn, or while another thread's call runs, is served on the calling thread
  /// alone (no deadlock, same results).
  void parallelFor(std::size_t count, const std::function<void(std::size_t)>& fn);

  /// parallelFor over [0, count) in chunks of `chunk` indices: fn(begin, end).
  void parallelChunks(std::size_t count, std::size_t chunk,
                      const std::function<void(std::size_t, std::size_t)>& fn);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::codec
