#include "thread_team.h"

#include <chrono>

namespace shearcell::detail {

namespace {

// Waiting for the next stage: a few microseconds of pure spinning, then up to kYieldFor of
// spinning that yields the core at each turn, then sleep on the futex. On an idle machine
// yield returns at once, so the team catches the stages of a step without a system call (a
// futex wake-up costs tens of microseconds in a VM: 15% of a 64000-grain step with 8
// stages when the team slept between them). On a loaded one, yield hands the core to the
// thread being waited for instead of burning its time slice (4000 pure spins made
// test_threads 8 times slower on a loaded 2-core box).
constexpr int kSpins = 200;
constexpr auto kYieldFor = std::chrono::microseconds(200);

inline void relax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#endif
}

/// Spins, then yields, until ready() or kYieldFor has passed; ready() at the end.
template <typename Ready>
bool spin_then_yield(Ready&& ready) {
  for (int spin = 0; spin < kSpins; ++spin) {
    if (ready()) return true;
    relax();
  }
  const auto until = std::chrono::steady_clock::now() + kYieldFor;
  while (std::chrono::steady_clock::now() < until) {
    if (ready()) return true;
    std::this_thread::yield();
  }
  return ready();
}

}  // namespace

ThreadTeam::ThreadTeam(int threads) {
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
  generation_.fetch_add(1, std::memory_order_release);  // publishes body_ and count_
  generation_.notify_all();
  const auto [begin, end] = chunk(count, size(), 0);
  call(body, 0, begin, end);
  if (spin_then_yield([&] { return pending_.load(std::memory_order_acquire) == 0; })) return;
  for (int left = pending_.load(std::memory_order_acquire); left != 0;
       left = pending_.load(std::memory_order_acquire))
    pending_.wait(left, std::memory_order_acquire);
}

void ThreadTeam::work(int index) {
  std::uint32_t seen = 0;
  for (;;) {
    std::uint32_t now = seen;
    spin_then_yield([&] { return (now = generation_.load(std::memory_order_acquire)) != seen; });
    while (now == seen) {
      generation_.wait(seen, std::memory_order_acquire);
      now = generation_.load(std::memory_order_acquire);
    }
    seen = now;
    if (stopping_.load()) return;
    const auto [begin, end] = chunk(count_, size(), index);
    call_(body_, index, begin, end);
    if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) pending_.notify_one();
  }
}

}  // namespace shearcell::detail
