// A fork-join team for the stages of one simulation's step: `threads - 1` workers plus the
// calling thread, each taking one contiguous chunk of [0, count). Chunk k of n items is the
// same for any run, so work split this way is deterministic (the step uses its own ranges,
// which may be any: the force stage sums every grain's force in pair order whatever the
// split, see contact_forces.cc).
//
// Why not OpenMP: its workers spin between regions, which on a shared machine (a daemon
// next to other runs, a loaded 2-core box) makes every region wait for a descheduled thread;
// and its wait policy is read from the environment once per process. Here a worker spins
// while its waits stay short (a step has several stages in quick succession), then yields,
// then sleeps on a futex (std::atomic::wait), so an idle or starved team costs nothing.
#pragma once

#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <thread>
#include <type_traits>
#include <vector>

namespace shearcell::detail {

class ThreadTeam {
 public:
  explicit ThreadTeam(int threads);
  ~ThreadTeam();
  ThreadTeam(const ThreadTeam&) = delete;
  ThreadTeam& operator=(const ThreadTeam&) = delete;

  int size() const { return static_cast<int>(workers_.size()) + 1; }

  /// Runs body(chunk, begin, end) for the `size()` chunks of [0, count); returns when all
  /// are done. Not reentrant. The body is called through a plain function pointer, never
  /// copied: no allocation per call (std::function would allocate for most lambdas).
  template <typename Body>
  void run(std::size_t count, Body&& body) {
    using B = std::remove_reference_t<Body>;
    run_erased(count, static_cast<const void*>(&body),
               [](const void* b, int chunk, std::size_t begin, std::size_t end) {
                 (*static_cast<B*>(const_cast<void*>(b)))(chunk, begin, end);
               });
  }

  /// Wake-up calls (futex notifies) made so far, for tests: one only when a thread of this
  /// team sleeps.
  std::uint64_t wakeups() const { return wakeups_.load(std::memory_order_relaxed); }

  /// Chunk k of [0, count) split in `chunks` parts.
  static std::pair<std::size_t, std::size_t> chunk(std::size_t count, int chunks, int k) {
    const std::size_t base = count / chunks, extra = count % chunks;
    const std::size_t kk = static_cast<std::size_t>(k);
    const std::size_t begin = kk * base + std::min(kk, extra);
    return {begin, begin + base + (kk < extra ? 1 : 0)};
  }

 private:
  using Erased = void (*)(const void*, int, std::size_t, std::size_t);
  void run_erased(std::size_t count, const void* body, Erased call);
  void work(int index);

  std::vector<std::thread> workers_;
  // What the caller and the workers touch at every round, on one cache line of its own: a
  // round then moves one line from core to core each way (a line shared with the caller's
  // own spin_ cost 300-400 ns more per round, bench/core_latency).
  alignas(64) const void* body_ = nullptr;
  Erased call_ = nullptr;
  std::size_t count_ = 0;
  std::atomic<std::uint32_t> generation_{0};  // bumped to start a round
  std::atomic<int> pending_{0};               // workers still busy in this round
  // Threads of this team asleep on generation_ (workers) or pending_ (the caller). A notify
  // is a system call only when one is: libstdc++'s std::atomic::notify counts the sleepers of
  // a table shared by every atomic of the process, so with another team asleep in the
  // process it made a futex call at each start and join (41 907 calls instead of 87 in one
  // benchmark, 2 threads 10-15% slower with the cores far apart).
  std::atomic<int> sleeping_workers_{0};
  std::atomic<bool> caller_sleeping_{false};
  std::atomic<bool> stopping_{false};
  // How long a thread spins before it yields (thread_team.cc): at most spin_longest_ (read
  // by all, written never), and spin_ for the caller at a join (the caller's alone).
  alignas(64) const std::chrono::nanoseconds spin_longest_;
  std::atomic<std::uint64_t> wakeups_{0};
  alignas(64) std::chrono::nanoseconds spin_;
};

}  // namespace shearcell::detail
