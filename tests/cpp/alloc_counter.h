// SPDX-License-Identifier: Apache-2.0
// Counting the heap allocations of the calling thread, for the "solve() allocates nothing"
// tests of every solver. Eigen allocates through std::malloc (not operator new), so counting
// operator new would miss it: the test executable interposes malloc and forwards to glibc's.
//
// One header for all test files: each file that includes it emits the same weak malloc, the
// linker keeps one, and the counters are C++17 inline variables (one instance per program), so
// whichever copy wins counts for every file. Not under sanitizers, which interpose malloc
// themselves; there `vitrail::test::mallocCounterActive()` is false and the tests skip.
#pragma once

#include <cstddef>
#include <cstdlib>

#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
#define VITRAIL_TEST_COUNT_MALLOC 1
namespace vitrail::test {
inline thread_local bool tCountMalloc = false;
inline thread_local long tMallocCalls = 0;
}  // namespace vitrail::test

extern "C" void* __libc_malloc(std::size_t);
extern "C" __attribute__((weak)) void* malloc(std::size_t n) {
  if (vitrail::test::tCountMalloc) ++vitrail::test::tMallocCalls;
  return __libc_malloc(n);
}
#endif

namespace vitrail::test {

/// Counts this thread's malloc calls from construction to `count()`. Nests (restores the
/// previous state on destruction).
class AllocationCounter {
 public:
  AllocationCounter() {
#ifdef VITRAIL_TEST_COUNT_MALLOC
    start_ = tMallocCalls;
    previous_ = tCountMalloc;
    tCountMalloc = true;
#endif
  }
  ~AllocationCounter() {
#ifdef VITRAIL_TEST_COUNT_MALLOC
    tCountMalloc = previous_;
#endif
  }
  AllocationCounter(const AllocationCounter&) = delete;
  AllocationCounter& operator=(const AllocationCounter&) = delete;
  long count() const {
#ifdef VITRAIL_TEST_COUNT_MALLOC
    return tMallocCalls - start_;
#else
    return 0;
#endif
  }

 private:
  long start_ = 0;
  bool previous_ = false;
};

/// Whether the counter sees allocations in this build (probes with one malloc): false under
/// sanitizers or without glibc, where allocation tests should GTEST_SKIP.
inline bool mallocCounterActive() {
  AllocationCounter probe;
  void* volatile p = std::malloc(16);  // volatile: the pair must not be optimised away
  std::free(p);
  return probe.count() > 0;
}

}  // namespace vitrail::test
