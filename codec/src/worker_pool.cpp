#include <volstream/codec/worker_pool.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <exception>
#include <mutex>
#include <thread>
#include <utility>
#include <vector>

namespace volstream::codec {

// One job at a time: the caller publishes it under `m` with a new generation,
// every worker takes part once (runs indices until none are left) and checks
// out; the caller returns when all have. So no worker can miss a generation.
struct WorkerPool::Impl {
  int threads = 1;
  std::mutex call;  // held by the thread whose job is running
  std::mutex m;
  std::condition_variable wake, finished;
  std::uint64_t generation = 0;
  bool stopping = false;
  int busy = 0;  // workers not yet checked out of the current job
  const std::function<void(std::size_t)>* fn = nullptr;
  std::size_t count = 0;
  std::atomic<std::size_t> next{0};
  std::exception_ptr error;
  std::vector<std::thread> workers;

  void runIndices() {
    for (std::size_t i; (i = next.fetch_add(1)) < count;) {
      try {
        (*fn)(i);
      } catch (...) {
        std::lock_guard lock(m);
        if (!error) error = std::current_exception();
        next = count;
      }
    }
  }

  void workerLoop() {
    std::uint64_t seen = 0;
    for (;;) {
      {
        std::unique_lock lock(m);
        wake.wait(lock, [&] { return stopping || generation != seen; });
        if (stopping) return;
        seen = generation;
      }
      runIndices();
      std::lock_guard lock(m);
      if (--busy == 0) finished.notify_one();
    }
  }
};

WorkerPool::WorkerPool(int threads) : impl_(std::make_unique<Impl>()) {
  impl_->threads = std::max(1, threads);
  for (int t = 1; t < impl_->threads; ++t)
    impl_->workers.emplace_back([impl = impl_.get()] { impl->workerLoop(); });
}

WorkerPool::~WorkerPool() {
  {
    std::lock_guard lock(impl_->m);
    impl_->stopping = true;
  }
  impl_->wake.notify_all();
  for (std::thread& t : impl_->workers) t.join();
}

int WorkerPool::threads() const {
  return impl_->threads;
}

void WorkerPool::parallelFor(std::size_t count, const std::function<void(std::size_t)>& fn) {
  Impl& p = *impl_;
  std::unique_lock call(p.call, std::try_to_lock);
  if (p.workers.empty() || count <= 1 || !call.owns_lock()) {
    for (std::size_t i = 0; i < count; ++i) fn(i);
    return;
  }
  {
    std::lock_guard lock(p.m);
    p.fn = &fn;
    p.count = count;
    p.next = 0;
    p.error = nullptr;
    p.busy = int(p.workers.size());
    ++p.generation;
  }
  p.wake.notify_all();
  p.runIndices();
  std::unique_lock lock(p.m);
  p.finished.wait(lock, [&] { return p.busy == 0; });
  p.fn = nullptr;
  if (std::exception_ptr error = std::exchange(p.error, nullptr)) std::rethrow_exception(error);
}

void WorkerPool::parallelChunks(std::size_t count, std::size_t chunk,
                                const std::function<void(std::size_t, std::size_t)>& fn) {
  chunk = std::max<std::size_t>(chunk, 1);
  parallelFor((count + chunk - 1) / chunk,
              [&](std::size_t c) { fn(c * chunk, std::min(count, (c + 1) * chunk)); });
}

}  // namespace volstream::codec
