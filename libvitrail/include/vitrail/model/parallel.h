// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Parallel loops, progress reporting and cancellation shared by the long jobs.
///
/// Rules: a `threads` argument of 0 means "all cores"; a `Progress` callback receives the
/// fraction done in [0, 1] from one thread at a time and returns false to cancel, after which
/// the job throws `vitrail::Cancelled` having lost nothing it had already written.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <mutex>

#include "vitrail/model/error.h"

namespace vitrail {

/// Progress callback: gets the fraction done, returns false to cancel.
using Progress = std::function<bool(double)>;

/// Number of threads a `threads` argument resolves to (0 = hardware concurrency).
int resolveThreads(int threads);

/// Tracks progress of `total` work items across threads and forwards it, throttled, to a
/// `Progress` callback; remembers a cancel request.
class ProgressTracker {
 public:
  ProgressTracker(std::int64_t total, Progress callback);
  /// Adds `n` finished items; may call the callback. Thread-safe.
  void advance(std::int64_t n);
  bool cancelled() const { return cancelled_.load(std::memory_order_relaxed); }
  /// Throws Cancelled if the callback asked to stop.
  void throwIfCancelled(const char* what) const;
  /// Reports completion (fraction 1) unless it was reported already; the callback may still
  /// cancel here, so call `throwIfCancelled` after it.
  void finish();

 private:
  std::int64_t total_;
  Progress callback_;
  std::atomic<std::int64_t> done_{0};
  std::atomic<std::int64_t> lastReported_{0};
  std::atomic<bool> cancelled_{false};
  std::mutex mutex_;
};

/// Runs `body(i, thread)` for i in [begin, end) with dynamic scheduling over `threads`
/// threads. Exceptions thrown by `body` are rethrown (the first one) on the calling thread.
void parallelFor(std::int64_t begin, std::int64_t end, int threads,
                 const std::function<void(std::int64_t, int)>& body);

}  // namespace vitrail
