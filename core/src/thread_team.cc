#include "thread_team.h"

#include <sched.h>

#include <chrono>

namespace shearcell::detail {

namespace {

// Waiting for the next stage: pure spinning, then spinning that yields the core at each turn
// (to kYieldFor), then sleep on the futex. A step's stages come in quick succession, and a
// join waits for the slower thread by a few to tens of microseconds. On an idle machine the
// team should catch them spinning, without a system call: a futex wake-up costs tens of
// microseconds in a VM (15% of a 64000-grain step with 8 stages when the team slept between
// them), and yielding at each turn slowed the next stage as well (a 16 000-grain step on 2
// threads 9-12% slower with 4 us of spinning before the yields than with 50). On a loaded
// machine, or with more threads than cores, the thread waited for is often descheduled, and
// spinning burns the time slice it needs (4000 pure spins and no yield made test_threads 8
// times slower on a loaded 2-core box; 50 us made it 1.6 times slower and 4 times idle, with
// 3 threads on 2 cores). So each thread adapts its spin: kSpinLong while its waits end within
// it, kSpinShort after a wait that did not, and always kSpinShort in a team larger than the
// cores the process may run on.
constexpr auto kSpinShort = std::chrono::microseconds(4);
constexpr auto kSpinLong = std::chrono::microseconds(50);
constexpr auto kYieldFor = std::chrono::microseconds(200);
constexpr int kSpinsPerClockRead = 32;  // about 0.6 us of pause on an AMD EPYC

inline void relax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#endif
}

/// Spins for `spin`, then yields, until ready() or spin + kYieldFor has passed; ready() at
/// the end. `spin` becomes `longest` if the wait ended within it, else kSpinShort.
template <typename Ready>
bool spin_then_yield(Ready&& ready, std::chrono::nanoseconds& spin,
                     std::chrono::nanoseconds longest) {
  for (int turn = 0; turn < kSpinsPerClockRead; ++turn) {  // most waits end here
    if (ready()) return true;
    relax();
  }
  using Clock = std::chrono::steady_clock;
  const auto start = Clock::now();
  const auto ended = [&] {
    spin = Clock::now() - start <= longest ? longest : kSpinShort;
    return true;
  };
  while (Clock::now() - start < spin)
    for (int turn = 0; turn < kSpinsPerClockRead; ++turn) {
      if (ready()) return ended();
      relax();
    }
  while (Clock::now() - start < spin + kYieldFor) {
    if (ready()) return ended();
    std::this_thread::yield();
  }
  spin = kSpinShort;
  return ready();
}

/// The CPUs this process may run on.
int usable_cpus() {
  cpu_set_t set;
  if (sched_getaffinity(0, sizeof set, &set) != 0) return 1;
  return CPU_COUNT(&set);
}

}  // namespace

ThreadTeam::ThreadTeam(int threads)
    : spin_longest_(threads > usable_cpus() ? kSpinShort : kSpinLong), spin_(spin_longest_) {
  for (int k = 1; k < threads; ++k) workers_.emplace_back([this, k] { work(k); });
}

ThreadTeam::~ThreadTeam() {
  stopping_.store(true);
  generation_.fetch_add(1);
  generation_.notify_all();
  for (std::thread& t : workers_) t.join();
}

void ThreadTeam::run_erased(std::size_t count, const void* body, Erased call) {
  body_ = body;
  call_ = call;
  count_ = count;
  pending_.store(static_cast<int>(workers_.size()), std::memory_order_relaxed);
  // Publishes body_ and count_. Sequentially consistent, as the sleepers' count read next
  // and its increment before a sleep: either a worker about to sleep is counted here, or
  // its wait sees the new generation and does not sleep.
  generation_.fetch_add(1, std::memory_order_seq_cst);
  if (sleeping_workers_.load(std::memory_order_seq_cst) > 0) {
    wakeups_.fetch_add(1, std::memory_order_relaxed);
    generation_.notify_all();
  }
  const auto [begin, end] = chunk(count, size(), 0);
  call(body, 0, begin, end);
  if (spin_then_yield([&] { return pending_.load(std::memory_order_acquire) == 0; }, spin_,
                      spin_longest_))
    return;
  caller_sleeping_.store(true, std::memory_order_seq_cst);
  for (int left = pending_.load(std::memory_order_seq_cst); left != 0;
       left = pending_.load(std::memory_order_seq_cst))
    pending_.wait(left, std::memory_order_acquire);
  caller_sleeping_.store(false, std::memory_order_relaxed);
}

void ThreadTeam::work(int index) {
  std::uint32_t seen = 0;
  std::chrono::nanoseconds spin = spin_longest_;
  for (;;) {
    std::uint32_t now = seen;
    spin_then_yield([&] { return (now = generation_.load(std::memory_order_acquire)) != seen; },
                    spin, spin_longest_);
    if (now == seen) {
      sleeping_workers_.fetch_add(1, std::memory_order_seq_cst);
      while ((now = generation_.load(std::memory_order_seq_cst)) == seen)
        generation_.wait(seen, std::memory_order_acquire);
      sleeping_workers_.fetch_sub(1, std::memory_order_relaxed);
    }
    seen = now;
    if (stopping_.load()) return;
    const auto [begin, end] = chunk(count_, size(), index);
    call_(body_, index, begin, end);
    if (pending_.fetch_sub(1, std::memory_order_seq_cst) == 1 &&
        caller_sleeping_.load(std::memory_order_seq_cst)) {
      wakeups_.fetch_add(1, std::memory_order_relaxed);
      pending_.notify_one();
    }
  }
}

}  // namespace shearcell::detail
