// The steady-state monitor measured on AR(1) series (not a test): for each correlation time,
// the false alarms per 100 strain of stationary data against the designed rate, and the
// delay to detect a step of `--step` standard deviations of a block mean (at the long-run
// variance) after 100 strain of steady data, with how often the run alarmed before the step.
// Sampling as in a run: every 0.05 strain, blocks of 0.5.
//
//   build/bench/monitor_rates [--rate 0.5] [--blocks 100000] [--taus 1,5,20,50] [--step 3]
//                             [--trials 100]
#include <CLI/CLI.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <vector>

#include "shearcell/core/steady_state.h"
#include "ar1_noise.h"  // tests/core: the noise the tests use

namespace {

using shearcell::SteadyStateConfig;
using shearcell::SteadyStateMonitor;

constexpr double kStrainStep = 0.05;
constexpr int kPerBlock = 10;

using Ar1 = shearcell::testing::Ar1Noise;

SteadyStateConfig config(double rate) {
  SteadyStateConfig c;
  c.series = {{"x", 0}};
  c.false_alarm_rate = rate;
  return c;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app("False-alarm rate and detection delay of the steady-state monitor on AR(1) noise");
  double rate = 0.5, step = 3;
  long blocks = 100000;
  int trials = 100;
  std::vector<double> taus = {1, 5, 20, 50};
  app.add_option("--rate", rate, "designed false alarms per 100 strain (for the rate)")
      ->capture_default_str();
  app.add_option("--blocks", blocks, "stationary blocks per correlation time")->capture_default_str();
  app.add_option("--taus", taus, "correlation times, in samples")->delimiter(',');
  app.add_option("--step", step, "step, in long-run standard deviations of a block mean")
      ->capture_default_str();
  app.add_option("--trials", trials, "runs per correlation time for the delay")->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  std::printf("false alarms, designed %.3g per 100 strain (block 0.5, one series)\n", rate);
  std::printf("%8s %12s %10s %10s %8s\n", "tau", "steady_blocks", "alarms", "designed", "ratio");
  for (const double tau : taus) {
    SteadyStateMonitor m(config(rate));
    Ar1 noise(tau, 3);
    long steady = 0;
    for (long i = 0; i < blocks * kPerBlock; ++i) {
      m.add(static_cast<double>(i) * kStrainStep, std::array<double, 1>{noise.next()});
      if (i % kPerBlock == 0 && m.steady()) ++steady;
    }
    const double designed = static_cast<double>(steady) * rate / 200;  // 200 blocks: 100 strain
    std::printf("%8g %12ld %10llu %10.1f %8.2f\n", tau, steady,
                static_cast<unsigned long long>(m.changes_detected()), designed,
                static_cast<double>(m.changes_detected()) / designed);
  }

  std::printf("\nstep of %g sd after 100 strain, default rate 1e-3, %d runs each\n", step, trials);
  std::printf("%8s %9s %11s %10s %12s %16s\n", "tau", "detected", "mean_delay", "max_delay",
              "alarm_before", "change_point_err");
  for (const double tau : taus) {
    int detected = 0, before = 0;
    long worst = 0;
    double delay = 0, error = 0;
    for (int t = 0; t < trials; ++t) {
      SteadyStateMonitor m(config(1e-3));
      Ar1 noise(tau, 100 + static_cast<std::uint64_t>(t));
      const double phi = std::exp(-1 / tau);
      const double shift = step * std::sqrt((1 + phi) / (1 - phi) / kPerBlock);
      const long change = 200 * kPerBlock;
      for (long i = 0; i < change + 100 * kPerBlock; ++i) {
        const double x = noise.next() + (i >= change ? shift : 0.0);
        m.add(static_cast<double>(i) * kStrainStep, std::array<double, 1>{x});
        if (m.changes_detected() == 0) continue;
        if (i < change) {
          ++before;
        } else {
          const long d = (i - change) / kPerBlock;
          ++detected, delay += static_cast<double>(d), worst = std::max(worst, d);
          error += std::abs(m.last_change()->change_strain - change * kStrainStep);
        }
        break;
      }
    }
    std::printf("%8g %5d/%-3d %11.1f %10ld %12d %16.2f\n", tau, detected, trials,
                detected ? delay / detected : 0.0, worst, before, detected ? error / detected : 0.0);
  }
  return 0;
}
