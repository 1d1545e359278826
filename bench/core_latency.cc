// What a thread of the step pays to talk to another core (not a test): the one-way latency of
// a cache line between two cores (an atomic flag bounced between them), and the cost of one
// fork-join of the step's own thread team (core/src/thread_team.h) on an empty stage. On a
// machine whose cores share a cache both are tens of nanoseconds; where they are hundreds,
// every grain column one thread writes and the other reads costs a transfer each step, and
// the threaded step does not pay (docs/performance.md, Threads).
//
//   build/bench/core_latency [--cores 0,1] [--rounds 200000]
#include <pthread.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <memory>
#include <thread>
#include <vector>

#include "thread_team.h"

namespace {

void pin_to(int core) {
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(core, &set);
  pthread_setaffinity_np(pthread_self(), sizeof set, &set);
}

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

/// Median over `repeats` of the round-trip time of a flag between cores a and b, halved.
double one_way_latency_ns(int a, int b, int rounds, int repeats) {
  std::vector<double> samples;
  for (int r = 0; r < repeats; ++r) {
    alignas(64) std::atomic<int> flag{0};
    std::thread echo([&] {
      pin_to(b);
      for (int k = 0; k < rounds; ++k) {
        while (flag.load(std::memory_order_acquire) != 2 * k + 1) {
        }
        flag.store(2 * k + 2, std::memory_order_release);
      }
    });
    pin_to(a);
    const auto start = std::chrono::steady_clock::now();
    for (int k = 0; k < rounds; ++k) {
      flag.store(2 * k + 1, std::memory_order_release);
      while (flag.load(std::memory_order_acquire) != 2 * k + 2) {
      }
    }
    samples.push_back(seconds_since(start) / rounds / 2 * 1e9);
    echo.join();
  }
  std::sort(samples.begin(), samples.end());
  return samples[samples.size() / 2];
}

/// Median over `repeats` of one ThreadTeam::run of two threads on an empty stage; with
/// `asleep` other teams of two asleep in the process (as a daemon's other runs would be).
double team_join_ns(int rounds, int repeats, int asleep = 0) {
  std::vector<std::unique_ptr<shearcell::detail::ThreadTeam>> others;
  for (int k = 0; k < asleep; ++k) {
    others.push_back(std::make_unique<shearcell::detail::ThreadTeam>(2));
    others.back()->run(2, [](int, std::size_t, std::size_t) {});
  }
  if (asleep > 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));  // they sleep
  shearcell::detail::ThreadTeam team(2);
  std::vector<double> samples;
  std::atomic<std::size_t> sink{0};
  for (int r = 0; r < repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    for (int k = 0; k < rounds; ++k)
      team.run(2, [&](int, std::size_t begin, std::size_t) {
        sink.fetch_add(begin, std::memory_order_relaxed);
      });
    samples.push_back(seconds_since(start) / rounds * 1e9);
  }
  std::sort(samples.begin(), samples.end());
  return samples[samples.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Core-to-core latency and the thread team's join cost"};
  std::vector<int> cores{0, 1};
  int rounds = 200000, repeats = 5;
  app.add_option("--cores", cores, "The two cores")->expected(2)->delimiter(',');
  app.add_option("--rounds", rounds, "Round trips per measurement")->check(CLI::PositiveNumber);
  app.add_option("--repeats", repeats, "Measurements (the median is kept)")
      ->check(CLI::PositiveNumber);
  CLI11_PARSE(app, argc, argv);
  if (std::thread::hardware_concurrency() < 2) {
    std::fprintf(stderr, "error: needs two cores, this machine has %u\n",
                 std::thread::hardware_concurrency());
    return 2;
  }
  // The team first: its worker inherits the creating thread's affinity, which the latency
  // measurement then pins.
  std::printf("thread team of 2, one fork-join of an empty stage: %.0f ns (median of %d)\n",
              team_join_ns(rounds / 10, repeats), repeats);
  // libstdc++'s std::atomic::notify shares its count of sleepers among all the atomics of
  // the process: a team that notified at every round made a system call each time another
  // team slept (docs/performance.md, Threads). Eight others make a shared entry likely.
  std::printf("the same with 8 other teams asleep in the process: %.0f ns (median of %d)\n",
              team_join_ns(rounds / 10, repeats, 8), repeats);
  std::printf("one-way cache-line latency, core %d <-> core %d: %.0f ns (median of %d)\n",
              cores[0], cores[1], one_way_latency_ns(cores[0], cores[1], rounds, repeats),
              repeats);
}
