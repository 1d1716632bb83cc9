// parallelFor (model/parallel.h): every index once, thread ids unique and in range, the first
// exception rethrown, nested and concurrent calls. Built twice: with the library (OpenMP) and as
// vitrail_parallel_tests, parallel.cpp alone without OpenMP (its worker pool, as the portable
// wheel and the Blender extension run it).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>
#include <sys/wait.h>
#include <unistd.h>

#include "vitrail/model/parallel.h"

using vitrail::parallelFor;

TEST(ParallelFor, EveryIndexOnceWithThreadIdsInRange) {
  for (int threads : {1, 2, 3, 8}) {
    for (std::int64_t n : {0, 1, 5, 1000}) {
      std::vector<std::atomic<int>> hits(static_cast<std::size_t>(n + 1));
      std::vector<std::atomic<int>> byThread(static_cast<std::size_t>(threads));
      parallelFor(0, n, threads, [&](std::int64_t i, int t) {
        ASSERT_GE(t, 0);
        ASSERT_LT(t, threads);
        ++hits[std::size_t(i)];
        ++byThread[std::size_t(t)];
      });
      for (std::int64_t i = 0; i < n; ++i) ASSERT_EQ(hits[std::size_t(i)].load(), 1) << i;
      int total = 0;
      for (auto& c : byThread) total += c.load();
      EXPECT_EQ(total, n);
    }
  }
}

TEST(ParallelFor, TwoThreadsNeverShareAnId) {
  // Per-thread workspaces are indexed by the id: two bodies with one id at once would race.
  std::vector<std::atomic<int>> inside(4);
  std::atomic<bool> clash{false};
  for (int rep = 0; rep < 50; ++rep)
    parallelFor(0, 64, 4, [&](std::int64_t, int t) {
      if (inside[std::size_t(t)].fetch_add(1) != 0) clash = true;
      std::this_thread::sleep_for(std::chrono::microseconds(20));
      inside[std::size_t(t)].fetch_sub(1);
    });
  EXPECT_FALSE(clash.load());
}

TEST(ParallelFor, FirstExceptionIsRethrownAndLaterCallsWork) {
  EXPECT_THROW(parallelFor(0, 100, 2, [](std::int64_t i, int) {
                 if (i == 37) throw std::runtime_error("index 37");
               }),
               std::runtime_error);
  std::atomic<int> count{0};
  parallelFor(0, 100, 2, [&](std::int64_t, int) { ++count; });
  EXPECT_EQ(count.load(), 100);
}

TEST(ParallelFor, NestedAndConcurrentCallsComplete) {
  std::atomic<int> inner{0};
  parallelFor(0, 4, 2, [&](std::int64_t, int) { parallelFor(0, 10, 2, [&](std::int64_t, int) { ++inner; }); });
  EXPECT_EQ(inner.load(), 40);
  std::atomic<int> a{0}, b{0};
  std::thread other([&] {
    for (int r = 0; r < 200; ++r) parallelFor(0, 50, 2, [&](std::int64_t, int) { ++a; });
  });
  for (int r = 0; r < 200; ++r) parallelFor(0, 50, 2, [&](std::int64_t, int) { ++b; });
  other.join();
  EXPECT_EQ(a.load(), 200 * 50);
  EXPECT_EQ(b.load(), 200 * 50);
}

TEST(ParallelFor, WorksInAForkedChild) {
  // A forked process (multiprocessing's fork) may call in after its parent ran parallel work.
#ifdef _OPENMP
  GTEST_SKIP() << "libgomp's threads do not survive fork(): Dask workers are spawned, not forked";
#endif
  std::atomic<int> before{0};
  parallelFor(0, 10, 2, [&](std::int64_t, int) { ++before; });
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    std::atomic<int> count{0};
    parallelFor(0, 1000, 2, [&](std::int64_t, int) { ++count; });
    _exit(count.load() == 1000 ? 0 : 1);
  }
  int status = 0;
  const auto start = std::chrono::steady_clock::now();
  pid_t done = 0;
  while ((done = waitpid(pid, &status, WNOHANG)) == 0 &&
         std::chrono::steady_clock::now() - start < std::chrono::seconds(20))
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  if (done == 0) {
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
    FAIL() << "the forked child hung in parallelFor";
  }
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
}
