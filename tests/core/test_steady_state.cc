// The steady-state monitor on synthetic series whose truth is known: stationary noise (white
// and correlated) is called steady from the first window, drifts and relaxations are called
// transient until the drift is below the noise, the false-alarm rate matches the level the
// Student-t critical value promises, memory stays bounded, and a checkpoint resumes exactly.
#include <gtest/gtest.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <optional>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "shearcell/core/checkpoint.h"
#include "shearcell/core/steady_state.h"

namespace shearcell {
namespace {

constexpr double kStrainStep = 0.01;  // 50 samples per default block of 0.5

SteadyStateConfig config_for(std::vector<std::string> names) {
  SteadyStateConfig config;
  for (auto& name : names) config.series.push_back({std::move(name)});
  return config;
}

// Correlated noise with <x(g) x(g + d)> = sigma^2 exp(-d / correlation_strain), sampled
// every kStrainStep of strain.
class Ar1Noise {
 public:
  Ar1Noise(double sigma, double correlation_strain)
      : phi_(std::exp(-kStrainStep / correlation_strain)), sigma_(sigma) {}
  double next(std::mt19937_64& rng) {
    value_ = phi_ * value_ + std::sqrt(1 - phi_ * phi_) * sigma_ * normal_(rng);
    return value_;
  }
  void start(std::mt19937_64& rng) { value_ = sigma_ * normal_(rng); }

 private:
  double phi_, sigma_, value_ = 0;
  std::normal_distribution<double> normal_;
};

// Feeds samples at strains first, first + step, ... below `until`; returns the next strain.
template <typename Values>
double feed(SteadyStateMonitor& monitor, double first, double until, Values&& values) {
  long n = 0;
  double strain = first;
  for (; strain < until; strain = first + static_cast<double>(++n) * kStrainStep) {
    const auto v = values(strain);
    monitor.add(strain, v);
  }
  return strain;
}

// A window of three stationary series is called transient with probability about 2% (three
// times the per-window false-alarm rate), so this holds for 98% of seeds; the seed is fixed.
TEST(SteadyState, StationarySeriesAreSteadyFromTheFirstFullWindow) {
  SteadyStateMonitor monitor(config_for({"white", "quiet", "correlated"}));
  ASSERT_EQ(monitor.window_blocks(), 8u);
  std::mt19937_64 rng(11);
  std::normal_distribution<double> normal;
  Ar1Noise correlated(0.5, 0.1);
  correlated.start(rng);
  std::vector<std::array<double, 4>> samples;  // strain, values
  auto values = [&](double strain) {
    std::array<double, 3> v{5 + normal(rng), -2 + 0.3 * normal(rng), 1 + correlated.next(rng)};
    samples.push_back({strain, v[0], v[1], v[2]});
    return v;
  };
  // Blocks start at the first sample (0.01); the 8th block closes with the sample at 4.01.
  double next = feed(monitor, 0.01, 4.0, values);
  EXPECT_EQ(monitor.verdict(), SteadyVerdict::unknown);
  EXPECT_EQ(monitor.blocks_seen(), 7u);
  EXPECT_FALSE(monitor.steady_since());
  next = feed(monitor, next, 4.015, values);
  EXPECT_EQ(monitor.blocks_seen(), 8u);
  ASSERT_EQ(monitor.verdict(), SteadyVerdict::steady);
  EXPECT_EQ(monitor.steady_since(), 0.01);
  EXPECT_TRUE(monitor.drifting_series().empty());
  for (const SeriesDrift& d : monitor.drift()) EXPECT_LE(d.excess(), 1.0);

  // The steady average is the plain mean of the samples at strain >= steady_since.
  feed(monitor, next, 10.0, values);
  ASSERT_TRUE(monitor.steady());
  const SteadyAverage average = monitor.steady_average();
  std::array<double, 3> sum{};
  std::uint64_t count = 0;
  for (const auto& s : samples) {
    if (!monitor.in_steady_part(s[0])) continue;
    ++count;
    for (int k = 0; k < 3; ++k) sum[k] += s[k + 1];
  }
  EXPECT_EQ(average.samples, count);
  const std::array<double, 3> truth{5, -2, 1};
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(average.mean[k], sum[k] / static_cast<double>(count), 1e-12);
    EXPECT_GT(average.standard_error[k], 0.0);
    EXPECT_NEAR(average.mean[k], truth[k], 4 * average.standard_error[k]);
  }
}

TEST(SteadyState, LinearDriftIsTransientAndTheDriftingSeriesIsNamed) {
  // "H" drifts by 2 noise standard deviations per window (about 11 standard errors of the
  // fitted trend); "nu" is stationary.
  SteadyStateMonitor monitor(config_for({"H", "nu"}));
  std::mt19937_64 rng(12);
  std::normal_distribution<double> normal;
  const double rate = 2.0 / monitor.config().window_strain;
  int windows = 0, nu_named = 0;
  double strain = 0;
  for (long n = 0; strain < 30; strain = static_cast<double>(++n) * kStrainStep) {
    const std::uint64_t before = monitor.blocks_seen();
    monitor.add(strain, std::array<double, 2>{10 + rate * strain + normal(rng), 0.8 + normal(rng)});
    if (monitor.blocks_seen() == before || monitor.blocks_seen() < monitor.window_blocks())
      continue;
    ++windows;
    ASSERT_EQ(monitor.verdict(), SteadyVerdict::transient) << "at strain " << strain;
    const std::vector<std::string> drifting = monitor.drifting_series();
    ASSERT_FALSE(drifting.empty());
    EXPECT_EQ(drifting.front(), "H") << "at strain " << strain;
    nu_named += drifting.size() > 1;
    EXPECT_FALSE(monitor.steady_since());
    EXPECT_GT(monitor.drift()[0].excess(), 1.0);
    // The fitted trend has a standard error of about 0.17 sigma here.
    EXPECT_NEAR(monitor.drift()[0].trend, 2.0, 0.9);
  }
  EXPECT_GE(windows, 50);
  // "nu" is named only by false alarms: about 0.5% of windows.
  EXPECT_LE(nu_named, 3);
}

TEST(SteadyState, ExponentialRelaxationBecomesSteadyOnceBelowTheNoise) {
  // x = x_inf + A exp(-strain / 2) + noise, A = 20 sigma: the decay per window falls below the
  // trend's noise threshold (about 0.9 sigma here) near strain 6.
  SteadyStateMonitor monitor(config_for({"mu_star"}));
  std::mt19937_64 rng(13);
  std::normal_distribution<double> normal;
  std::optional<double> first_steady_since;
  bool first_window_seen = false;
  double strain = 0;
  for (long n = 0; strain < 30; strain = static_cast<double>(++n) * kStrainStep) {
    const std::uint64_t before = monitor.blocks_seen();
    monitor.add(strain, std::array<double, 1>{0.3 + 20 * std::exp(-strain / 2) + normal(rng)});
    if (monitor.blocks_seen() == before) continue;
    if (monitor.blocks_seen() == monitor.window_blocks()) {
      first_window_seen = true;
      EXPECT_EQ(monitor.verdict(), SteadyVerdict::transient);
      EXPECT_EQ(monitor.drifting_series(), std::vector<std::string>{"mu_star"});
    }
    if (monitor.steady() && !first_steady_since) first_steady_since = monitor.steady_since();
  }
  EXPECT_TRUE(first_window_seen);
  ASSERT_TRUE(first_steady_since);
  std::printf("relaxation: steady since strain %.2f\n", *first_steady_since);
  EXPECT_GE(*first_steady_since, 3.0);
  EXPECT_LE(*first_steady_since, 12.0);
  EXPECT_TRUE(monitor.steady());
}

TEST(SteadyState, ResetAfterAStepChangeForgetsThePastAndFindsTheNewSteadyState) {
  SteadyStateMonitor kept(config_for({"E_c"}));
  SteadyStateMonitor reset(config_for({"E_c"}));
  std::mt19937_64 rng(14);
  std::normal_distribution<double> normal;
  double strain = 0;
  long n = 0;
  for (; strain < 10; strain = static_cast<double>(++n) * kStrainStep) {
    const std::array<double, 1> v{normal(rng)};
    kept.add(strain, v);
    reset.add(strain, v);
  }
  ASSERT_TRUE(kept.steady());
  ASSERT_TRUE(reset.steady());

  // The setpoint changes at strain 10: the mean jumps by 3 sigma (about 20 standard errors).
  const double step_strain = strain;
  reset.reset(step_strain);
  EXPECT_EQ(reset.verdict(), SteadyVerdict::unknown);
  EXPECT_EQ(reset.blocks_seen(), 0u);
  EXPECT_EQ(reset.buffered_blocks(), 0u);
  EXPECT_TRUE(reset.drift().empty());
  EXPECT_FALSE(reset.steady_since());
  EXPECT_EQ(reset.steady_average().samples, 0u);
  EXPECT_THROW(reset.add(step_strain - 0.5, std::array<double, 1>{3.0}), std::invalid_argument);

  bool kept_saw_transient = false;
  std::optional<double> first_steady_since;
  for (; strain < 30; strain = static_cast<double>(++n) * kStrainStep) {
    const std::array<double, 1> v{3 + normal(rng)};
    kept.add(strain, v);
    reset.add(strain, v);
    kept_saw_transient = kept_saw_transient || kept.verdict() == SteadyVerdict::transient;
    if (strain < step_strain + 4) {
      EXPECT_EQ(reset.verdict(), SteadyVerdict::unknown);
    }
    if (reset.steady() && !first_steady_since) first_steady_since = reset.steady_since();
    if (reset.steady()) {
      EXPECT_GE(*reset.steady_since(), step_strain);
    }
  }
  // Without the reset the step shows as a transient; with it, the new state is steady from
  // the reset on (a later false alarm, 0.5% per window, may move steady_since forward).
  EXPECT_TRUE(kept_saw_transient);
  EXPECT_EQ(first_steady_since, step_strain);
  ASSERT_TRUE(reset.steady());
  EXPECT_NEAR(reset.steady_average().mean[0], 3.0, 0.1);
}

TEST(SteadyState, MemoryStaysAtOneWindowOfBlocksWhateverTheRunLength) {
  SteadyStateMonitor monitor(config_for({"H", "mu_star", "nu", "E_c"}));
  std::mt19937_64 rng(15);
  std::normal_distribution<double> normal;
  constexpr long kSamples = 1000000;
  constexpr double kStep = 1e-3;  // 500 samples per block, 2000 blocks
  std::vector<std::array<double, 4>> values(kSamples);
  for (auto& v : values) v = {20 + normal(rng), 0.4 + normal(rng), 0.8 + normal(rng), normal(rng)};
  std::size_t largest = 0;
  const auto start = std::chrono::steady_clock::now();
  for (long n = 0; n < kSamples; ++n) {
    monitor.add(static_cast<double>(n) * kStep, values[n]);
    largest = std::max(largest, monitor.buffered_blocks());
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("1e6 samples of 4 series: %.1f ns per sample\n", seconds / kSamples * 1e9);
  EXPECT_EQ(monitor.blocks_seen(), 1999u);  // the last block is still open
  EXPECT_EQ(monitor.buffered_blocks(), monitor.window_blocks());
  EXPECT_EQ(largest, monitor.window_blocks());
}

// Fraction of windows called transient on stationary series with 8 blocks, z = 3. Each test
// (trend, shift) has false-alarm probability 2 (1 - Phi(3)) = 0.27% on independent Gaussian
// block means, so a window has at most 0.54% (union bound).
double false_alarm_rate(bool correlated, int series, int windows_per_series, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal;
  long windows = 0, transient = 0;
  for (int i = 0; i < series; ++i) {
    SteadyStateMonitor monitor(config_for({"x"}));
    Ar1Noise ar1(1.0, 0.1);
    ar1.start(rng);
    const std::uint64_t last_block = monitor.window_blocks() + windows_per_series - 1;
    double strain = 0;
    for (long n = 0; monitor.blocks_seen() < last_block;
         strain = static_cast<double>(++n) * kStrainStep) {
      const std::uint64_t before = monitor.blocks_seen();
      monitor.add(strain, std::array<double, 1>{correlated ? ar1.next(rng) : normal(rng)});
      if (monitor.blocks_seen() == before || monitor.blocks_seen() < monitor.window_blocks())
        continue;
      ++windows;
      if (monitor.verdict() == SteadyVerdict::transient) ++transient;
    }
  }
  EXPECT_EQ(windows, static_cast<long>(series) * windows_per_series);
  return static_cast<double>(transient) / static_cast<double>(windows);
}

TEST(SteadyState, FalseAlarmRateOnWhiteNoiseIsWithinTheStudentBound) {
  // 1000 series x 41 windows (the first plus 40 more blocks). Overlapping windows are
  // correlated, so the count has a spread of about 0.1% around its mean; 1% leaves room
  // above the 0.54% union bound and would catch a test at the raw z (3.9% per window when
  // measured over 820000 windows).
  const double rate = false_alarm_rate(false, 1000, 41, 16);
  std::printf("false-alarm rate, white noise: %.3f%%\n", 100 * rate);
  EXPECT_LT(rate, 0.01);
}

TEST(SteadyState, FalseAlarmRateOnCorrelatedNoiseStaysSmall) {
  // AR(1) noise with correlation strain 0.1 = block / 5: adjacent block means keep a
  // correlation of about 0.1, which the tests do not model, so allow 2%.
  const double rate = false_alarm_rate(true, 1000, 41, 17);
  std::printf("false-alarm rate, correlated noise: %.3f%%\n", 100 * rate);
  EXPECT_LT(rate, 0.02);
}

TEST(SteadyState, CriticalValueIsTheStudentQuantileAtTheGaussianLevelOfZ) {
  // References: Student-t tables (two-sided 95%: 12.7062 for 1 dof, 2.44691 for 6 dof), and
  // 4.90406 for 6 dof at the 3-sigma level (mpmath betainc).
  SteadyStateConfig config = config_for({"x"});
  config.z = 1.959963984540054;
  EXPECT_NEAR(SteadyStateMonitor(config).critical_value(), 2.446912, 1e-5);
  config.window_strain = 1.5;  // 3 blocks, 1 dof
  EXPECT_NEAR(SteadyStateMonitor(config).critical_value(), 12.706205, 1e-5);
  config.z = 3;
  config.window_strain = 4;
  EXPECT_NEAR(SteadyStateMonitor(config).critical_value(), 4.904065, 1e-5);
  config.window_strain = 500;  // 1000 blocks: almost Gaussian
  EXPECT_NEAR(SteadyStateMonitor(config).critical_value(), 3.007532, 1e-5);
}

TEST(SteadyState, RelativeToleranceAcceptsAPhysicallyIrrelevantDrift) {
  // H = 100 drifting by 0.01 (1e-4 relative) per window with noise 1e-4: many standard errors,
  // yet below a 1e-3 relative tolerance.
  SteadyStateConfig strict = config_for({"H"});
  SteadyStateConfig tolerant = strict;
  tolerant.series[0].relative_tolerance = 1e-3;
  SteadyStateMonitor strict_monitor(strict), tolerant_monitor(tolerant);
  std::mt19937_64 rng(18);
  std::normal_distribution<double> normal;
  double strain = 0;
  for (long n = 0; strain < 12; strain = static_cast<double>(++n) * kStrainStep) {
    const std::array<double, 1> v{100 + 0.01 * strain / 4 + 1e-4 * normal(rng)};
    strict_monitor.add(strain, v);
    tolerant_monitor.add(strain, v);
  }
  EXPECT_EQ(strict_monitor.verdict(), SteadyVerdict::transient);
  EXPECT_EQ(tolerant_monitor.verdict(), SteadyVerdict::steady);
  EXPECT_NEAR(tolerant_monitor.drift()[0].trend_threshold, 0.1, 1e-3);
}

TEST(SteadyState, ConstantSeriesIsSteady) {
  // Block means of a constant differ only by rounding; that is not a drift.
  SteadyStateMonitor monitor(config_for({"nu", "zero"}));
  double strain = 0;
  for (long n = 0; strain < 6; strain = static_cast<double>(++n) * kStrainStep)
    monitor.add(strain, std::array<double, 2>{0.1, 0.0});
  EXPECT_TRUE(monitor.steady());
}

TEST(SteadyState, SamplesSparserThanABlockSkipEmptyBlocks) {
  // One sample every 0.7 strain with blocks of 0.5: every block holds one sample or none, and
  // the window is the last 8 blocks that hold samples (5.6 strain, not 4).
  SteadyStateMonitor monitor(config_for({"nu"}));
  std::mt19937_64 rng(20);
  std::normal_distribution<double> normal;
  for (int n = 0; n < 8; ++n) monitor.add(0.7 * n, std::array<double, 1>{0.8 + normal(rng)});
  EXPECT_EQ(monitor.blocks_seen(), 7u);
  EXPECT_EQ(monitor.verdict(), SteadyVerdict::unknown);
  monitor.add(0.7 * 8, std::array<double, 1>{0.8 + normal(rng)});
  EXPECT_EQ(monitor.blocks_seen(), 8u);
  EXPECT_EQ(monitor.verdict(), SteadyVerdict::steady);
  EXPECT_EQ(monitor.steady_since(), 0.0);
  EXPECT_EQ(monitor.steady_average().samples, 9u);
}

std::string saved(const SteadyStateMonitor& monitor) {
  std::ostringstream out;
  monitor.save(out);
  return out.str();
}

TEST(SteadyState, SavedAndLoadedMonitorContinuesExactlyLikeOneThatNeverStopped) {
  // A relaxing series, stopped in the middle of a block: once while the verdict is unknown,
  // once while transient, once while steady.
  SteadyStateConfig config = config_for({"H", "mu_star"});
  config.series[0].relative_tolerance = 1e-3;
  SteadyStateMonitor straight(config);
  std::mt19937_64 rng(19);
  std::normal_distribution<double> normal;
  std::vector<std::array<double, 2>> values;
  for (long n = 0; n < 3000; ++n) {
    const double strain = static_cast<double>(n) * kStrainStep;
    values.push_back({30 + normal(rng), 0.3 + 10 * std::exp(-strain / 2) + normal(rng)});
  }
  std::vector<std::string> verdicts_at_stop;
  long n = 0;
  for (const double stop : {2.33, 5.27, 22.11}) {
    for (; static_cast<double>(n) * kStrainStep < stop; ++n)
      straight.add(static_cast<double>(n) * kStrainStep, values[n]);
    const std::string bytes = saved(straight);
    std::istringstream in(bytes);
    SteadyStateMonitor restored = SteadyStateMonitor::load(in);
    EXPECT_EQ(saved(restored), bytes);
    EXPECT_EQ(restored.verdict(), straight.verdict());
    verdicts_at_stop.push_back(std::to_string(static_cast<int>(straight.verdict())));

    SteadyStateMonitor continued = straight;
    for (long m = n; m < 3000; ++m) {
      const double strain = static_cast<double>(m) * kStrainStep;
      continued.add(strain, values[m]);
      restored.add(strain, values[m]);
      ASSERT_EQ(restored.verdict(), continued.verdict()) << "at strain " << strain;
      ASSERT_EQ(restored.steady_since(), continued.steady_since()) << "at strain " << strain;
    }
    EXPECT_EQ(saved(restored), saved(continued));
    EXPECT_EQ(restored.steady_average().mean, continued.steady_average().mean);
    EXPECT_TRUE(continued.steady());
  }
  EXPECT_EQ(verdicts_at_stop, (std::vector<std::string>{"0", "1", "2"}));
}

TEST(SteadyState, DamagedCheckpointsAreRefused) {
  SteadyStateMonitor monitor(config_for({"H"}));
  for (long n = 0; n < 700; ++n)
    monitor.add(static_cast<double>(n) * kStrainStep, std::array<double, 1>{1.0 * (n % 7)});
  const std::string bytes = saved(monitor);
  const auto load = [](const std::string& b) {
    std::istringstream in(b);
    return SteadyStateMonitor::load(in);
  };
  EXPECT_THROW(load(bytes.substr(0, bytes.size() - 1)), CheckpointError);
  std::string flipped = bytes;
  flipped[bytes.size() / 2] ^= 0x10;
  EXPECT_THROW(load(flipped), CheckpointError);
  std::string other_version = bytes;
  other_version[8] = 1;
  EXPECT_THROW(load(other_version), CheckpointError);
  EXPECT_THROW(load("SHEARCKP" + bytes.substr(8)), CheckpointError);
  EXPECT_NO_THROW(load(bytes));
}

// Expects std::invalid_argument whose message contains `field`.
template <typename F>
void expect_rejected(F&& f, const std::string& field) {
  try {
    f();
    ADD_FAILURE() << "accepted; expected an error naming " << field;
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(field), std::string::npos)
        << "message '" << e.what() << "' does not name " << field;
  }
}

TEST(SteadyState, BadConfigurationsAndSamplesAreRejectedNamingTheField) {
  const auto with = [](auto change) {
    SteadyStateConfig config = config_for({"H", "nu"});
    change(config);
    return [config] { SteadyStateMonitor monitor(config); };
  };
  expect_rejected(with([](auto& c) { c.block_strain = 0; }), "block_strain");
  expect_rejected(with([](auto& c) { c.block_strain = -0.5; }), "block_strain");
  expect_rejected(with([](auto& c) { c.window_strain = 1.0; }), "window_strain");  // 2 blocks
  expect_rejected(with([](auto& c) { c.window_strain = 4.2; }), "window_strain");  // 8.4 blocks
  expect_rejected(with([](auto& c) { c.series.clear(); }), "series");
  expect_rejected(with([](auto& c) { c.series[1].name = "H"; }), "series[1].name");
  expect_rejected(with([](auto& c) { c.series[0].relative_tolerance = -1; }),
                  "series[0].relative_tolerance");
  expect_rejected(with([](auto& c) { c.z = 0; }), "z");

  SteadyStateMonitor monitor(config_for({"H", "nu"}));
  monitor.add(1.0, std::array<double, 2>{1, 2});
  expect_rejected([&] { monitor.add(1.1, std::array<double, 3>{1, 2, 3}); }, "values");
  expect_rejected([&] { monitor.add(1.1, std::array<double, 1>{1}); }, "values");
  expect_rejected([&] { monitor.add(0.9, std::array<double, 2>{1, 2}); }, "strain");
  expect_rejected([&] { monitor.add(1.1, std::array<double, 2>{1, NAN}); }, "'nu'");
  expect_rejected([&] { monitor.add(INFINITY, std::array<double, 2>{1, 2}); }, "strain");
  // A rejected sample leaves the monitor as it was.
  const std::string before = saved(monitor);
  EXPECT_THROW(monitor.add(0.5, std::array<double, 2>{1, 2}), std::invalid_argument);
  EXPECT_EQ(saved(monitor), before);
  monitor.add(1.0, std::array<double, 2>{1, 2});  // equal strain is allowed
}

}  // namespace
}  // namespace shearcell

namespace shearcell {
namespace {

TEST(SteadyStateBurnIn, TheRelaxationAfterAStartIsIgnoredSoTheDriftAfterItIsSeen) {
  // A sharp dip right after the start (the affine start's relaxation) followed by a slow
  // recovery, as nu does in a sheared layer. The dip's scatter hides the recovery from a
  // window that contains it; the burn-in leaves the dip out and the recovery is transient.
  std::mt19937_64 rng(5);
  std::normal_distribution<double> normal;
  auto value = [&](double g) {
    const double dip = g < 0.5 ? -20.0 * (g / 0.5) : -20.0 * std::exp(-(g - 0.5) / 0.1);
    return std::array{normal(rng) + dip + 2.0 * std::min(g, 4.0) / 4.0};
  };
  SteadyStateConfig config = config_for({"nu"});
  SteadyStateMonitor without(config);
  feed(without, 0.0, 4.01, value);
  EXPECT_EQ(without.verdict(), SteadyVerdict::steady);  // the dip hides the ramp
  config.burn_in_strain = 1.0;
  SteadyStateMonitor monitor(config);
  feed(monitor, 0.0, 5.01, value);
  EXPECT_EQ(monitor.verdict(), SteadyVerdict::transient);  // the ramp of 2 over [1, 5]
  feed(monitor, 5.01, 12.0, value);
  ASSERT_TRUE(monitor.steady());
  EXPECT_GE(*monitor.steady_since(), 1.0);
  config.burn_in_strain = -1;
  EXPECT_THROW(SteadyStateMonitor{config}, std::invalid_argument);
}

}  // namespace
}  // namespace shearcell
