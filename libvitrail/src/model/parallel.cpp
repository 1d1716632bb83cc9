// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/parallel.h"

#include <algorithm>
#include <exception>
#include <vector>
#include <thread>

#ifdef _OPENMP
#include <omp.h>
#else
#include <condition_variable>
#include <cstdint>
#include <unistd.h>
#endif

namespace vitrail {

#ifndef _OPENMP
namespace {

// Builds without OpenMP (the portable wheel and Blender extension) keep their worker threads:
// starting threads on every call cost ~35 µs each, more than relighting a 64² window takes.
// One job at a time; a call that finds the pool busy (another caller thread, or a body that
// calls parallelFor) starts threads of its own, as before.
class WorkerPool {
 public:
  // The pool of this process: a forked child (a Dask worker) has none of its parent's threads,
  // so it gets a pool of its own (the parent's is left as it was, never destroyed).
  static WorkerPool& instance() {
    static std::mutex guard;
    static WorkerPool* pool = nullptr;
    std::lock_guard<std::mutex> lock(guard);
    if (!pool || pool->pid_ != ::getpid()) pool = new WorkerPool;
    return *pool;
  }

  // Runs job(t) for t in [0, n) at once, t = 0 on the calling thread; false if busy.
  bool run(int n, const std::function<void(int)>& job) {
    std::unique_lock<std::mutex> busy(busy_, std::try_to_lock);
    if (!busy.owns_lock()) return false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      for (int id = workers_ + 1; id < n; ++id, ++workers_) std::thread([this, id] { loop(id); }).detach();
      job_ = &job;
      wanted_ = n - 1;
      pending_ = n - 1;
      ++generation_;
    }
    wake_.notify_all();
    job(0);
    std::unique_lock<std::mutex> lock(mutex_);
    done_.wait(lock, [&] { return pending_ == 0; });
    job_ = nullptr;
    return true;
  }

 private:
  WorkerPool() : pid_(::getpid()) {}
  void loop(int id) {
    std::uint64_t seen = 0;
    for (;;) {
      const std::function<void(int)>* job = nullptr;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return generation_ != seen; });
        seen = generation_;
        if (id > wanted_) continue;  // not needed for this job
        job = job_;
      }
      (*job)(id);
      std::lock_guard<std::mutex> lock(mutex_);
      if (--pending_ == 0) done_.notify_one();
    }
  }

  const pid_t pid_;
  std::mutex busy_, mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(int)>* job_ = nullptr;
  int workers_ = 0, wanted_ = 0, pending_ = 0;
  std::uint64_t generation_ = 0;
};

}  // namespace
#endif

int resolveThreads(int threads) {
  require(threads >= 0, "threads must be >= 0 (0 = all cores), got ", threads);
  if (threads > 0) return threads;
#ifdef _OPENMP
  return omp_get_max_threads();
#else
  return int(std::max(1u, std::thread::hardware_concurrency()));
#endif
}

ProgressTracker::ProgressTracker(std::int64_t total, Progress callback)
    : total_(total > 0 ? total : 1), callback_(std::move(callback)) {}

void ProgressTracker::advance(std::int64_t n) {
  const std::int64_t done = done_.fetch_add(n, std::memory_order_relaxed) + n;
  if (!callback_) return;
  // Report at most ~200 times per job, and never concurrently.
  const std::int64_t step = total_ / 200 + 1;
  if (done - lastReported_.load(std::memory_order_relaxed) < step) return;
  std::unique_lock<std::mutex> lock(mutex_, std::try_to_lock);
  if (!lock.owns_lock()) return;
  // Re-read under the lock: another thread may have reported a later count meanwhile, and
  // the fractions a caller sees must never go backwards.
  const std::int64_t now = std::min(done_.load(std::memory_order_relaxed), total_);
  if (now <= lastReported_.load(std::memory_order_relaxed)) return;
  lastReported_.store(now, std::memory_order_relaxed);
  if (!callback_(double(now) / double(total_))) cancelled_.store(true);
}

void ProgressTracker::throwIfCancelled(const char* what) const {
  if (cancelled()) throw Cancelled(detail::concat(what, ": cancelled by the caller"));
}

void ProgressTracker::finish() {
  if (!callback_ || cancelled()) return;
  std::lock_guard<std::mutex> lock(mutex_);
  if (lastReported_.load() >= total_) return;  // 1.0 was already reported
  lastReported_.store(total_);
  if (!callback_(1.0)) cancelled_.store(true);
}

void parallelFor(std::int64_t begin, std::int64_t end, int threads,
                 const std::function<void(std::int64_t, int)>& body) {
  if (end <= begin) return;
  const int nt = int(std::min<std::int64_t>(resolveThreads(threads), end - begin));
  if (nt == 1) {  // no team to start or join: a small job (a 32² relight, ~15 µs) is all body
    for (std::int64_t i = begin; i < end; ++i) body(i, 0);
    return;
  }
  std::exception_ptr failure;
  std::atomic<bool> failed{false};
#ifdef _OPENMP
#pragma omp parallel for schedule(dynamic, 1) num_threads(nt)
  for (std::int64_t i = begin; i < end; ++i) {
    if (failed.load(std::memory_order_relaxed)) continue;
    try {
      body(i, omp_get_thread_num());
    } catch (...) {
#pragma omp critical(vitrail_parallel_failure)
      if (!failure) failure = std::current_exception();
      failed.store(true);
    }
  }
#else
  std::atomic<std::int64_t> next{begin};
  std::vector<std::thread> pool;
  auto worker = [&](int t) {
    for (std::int64_t i; !failed.load() && (i = next.fetch_add(1)) < end;) {
      try {
        body(i, t);
      } catch (...) {
        static std::mutex m;
        std::lock_guard<std::mutex> lock(m);
        if (!failure) failure = std::current_exception();
        failed.store(true);
      }
    }
  };
  const std::function<void(int)> job = worker;
  if (!WorkerPool::instance().run(nt, job)) {
    for (int t = 1; t < nt; ++t) pool.emplace_back(worker, t);
    worker(0);
    for (auto& th : pool) th.join();
  }
#endif
  if (failure) std::rethrow_exception(failure);
}

}  // namespace vitrail
