// The steady-state monitor on synthetic series whose truth is known: stationary correlated
// noise is called steady and stays steady (the false-alarm rate is the one designed, or
// below), its error is the exact one, a step change is detected within a stated number of
// blocks and the steady part restarts after it, a relaxation is left out, a blip does not
// discard the average, memory stays bounded and a checkpoint resumes exactly.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "../../core/src/byte_stream.h"  // the checkpoint's checksum, to write a format 3
#include "shearcell/core/checkpoint.h"
#include "shearcell/core/steady_state.h"
#include "ar1_noise.h"

namespace shearcell {
namespace {

constexpr double kStrainStep = 0.05;             // the runs' default sampling
constexpr int kSamplesPerBlock = 10;             // default block of 0.5

SteadyStateConfig config_for(std::vector<std::string> names) {
  SteadyStateConfig config;
  for (auto& name : names) config.series.push_back({std::move(name)});
  return config;
}

using Ar1 = testing::Ar1Noise;
using testing::ar1_mean_variance;

// Feeds samples number first .. last - 1 of `value(i)` at strain i * kStrainStep.
template <typename Value>
void feed(SteadyStateMonitor& monitor, long first, long last, Value&& value) {
  for (long i = first; i < last; ++i)
    monitor.add(static_cast<double>(i) * kStrainStep, std::array<double, 1>{value(i)});
}

// 10,000 blocks (5000 strain) of stationary AR(1) noise with correlation times of 1, 5 and
// 20 samples (0.05 to 1 strain): the monitor turns steady within the first 40 strain and
// never raises an alarm. The default false_alarm_rate (1e-3 per 100 strain) predicts 0.05
// alarms per series here, so a run with one fails; the rate measured at a higher design rate
// is below (next test).
TEST(SteadyState, StationaryNoiseStaysSteadyOverTenThousandBlocks) {
  for (const double tau : {1.0, 5.0, 20.0}) {
    SteadyStateMonitor monitor(config_for({"x"}));
    Ar1 noise(tau, 7);
    feed(monitor, 0, 40 * 20, [&](long) { return noise.next(); });
    ASSERT_TRUE(monitor.steady()) << "tau " << tau;
    feed(monitor, 40 * 20, 10000 * kSamplesPerBlock, [&](long) { return noise.next(); });
    EXPECT_TRUE(monitor.steady()) << "tau " << tau;
    EXPECT_EQ(monitor.changes_detected(), 0u) << "tau " << tau;
    EXPECT_LE(monitor.stored_samples(), SteadyStateMonitor::kMaxStoredSamples);
  }
}

// The false-alarm rate, measured where it is large enough to count: designed for 0.5 alarms
// per 100 strain (h = 4.8), 100,000 blocks give about 240 expected alarms. Measured
// (bench/monitor_rates): 0.08, 0.05, 0.01 and 0.00 of the designed count at tau = 1, 5, 20 and
// 50 samples (0.30, 0.25, 0.07, 0.03 with the bound g (1 + 2 r)): the rate is at most the
// designed one (the bound on g and the reference's error make the detector conservative); it
// fails if the measured count exceeds the design's Poisson 99.9% upper quantile (about 290).
TEST(SteadyState, MeasuredFalseAlarmRateIsAtMostTheDesignedOne) {
  SteadyStateConfig config = config_for({"x"});
  config.false_alarm_rate = 0.5;
  for (const double tau : {1.0, 5.0}) {
    SteadyStateMonitor monitor(config);
    Ar1 noise(tau, 3);
    long steady_blocks = 0;
    for (long i = 0; i < 100000L * kSamplesPerBlock; ++i) {
      monitor.add(static_cast<double>(i) * kStrainStep, std::array<double, 1>{noise.next()});
      if (i % kSamplesPerBlock == 0 && monitor.steady()) ++steady_blocks;
    }
    const double expected = static_cast<double>(steady_blocks) * config.false_alarm_rate / 200;
    EXPECT_GT(steady_blocks, 90000) << "tau " << tau;
    EXPECT_LT(static_cast<double>(monitor.changes_detected()), expected + 3.1 * std::sqrt(expected))
        << "tau " << tau << ": " << monitor.changes_detected() << " alarms, " << expected
        << " designed";
  }
}

// Error rate bounded, early in a run: in its first 100 strain a series is judged against a
// short reference whose g is underestimated (statistics.h), which the detector's upper bound
// on g, g (1 + 4 r) with r g's relative uncertainty, must cover. Over 100 stationary runs
// (default rate, 1e-3 per 100 strain) at a correlation of 1 strain, at most 1 run alarms;
// at 2.5 strain, at most 8 (measured 0 and 5; with the bound g (1 + 2 r), 2 and 11 in
// bench/monitor_rates): slower series need a longer reference than 100 strain holds.
TEST(SteadyState, EarlyAlarmsOnSlowlyCorrelatedNoiseAreBounded) {
  for (const auto& [tau, at_most] : {std::pair{20.0, 1}, std::pair{50.0, 8}}) {
    int alarmed = 0;
    for (int run = 0; run < 100; ++run) {
      SteadyStateMonitor monitor(config_for({"x"}));
      Ar1 noise(tau, 100 + run);
      feed(monitor, 0, 2000, [&](long) { return noise.next(); });
      alarmed += monitor.changes_detected() > 0;
    }
    std::printf("tau %g samples: %d of 100 runs alarmed within 100 strain\n", tau, alarmed);
    EXPECT_LE(alarmed, at_most) << "tau " << tau;
  }
}

// The steady mean's error is the exact error of the mean of that many AR(1) samples, within
// 20%, for correlation times of 1 to 100 samples (series 4000 tau long, so that the
// estimate's own scatter, about 5%, is well inside the bound).
TEST(SteadyState, ErrorOfTheSteadyMeanIsTheExactOne) {
  for (const double tau : {1.0, 10.0, 100.0}) {
    SteadyStateMonitor monitor(config_for({"x"}));
    Ar1 noise(tau, 11);
    const long n = static_cast<long>(4000 * tau);
    feed(monitor, 0, n, [&](long) { return noise.next(); });
    ASSERT_TRUE(monitor.steady()) << "tau " << tau;
    const SeriesStatus& s = monitor.series_status()[0];
    ASSERT_TRUE(s.reliable);
    // The stored series may be coarsened (pairs averaged beyond 8192): compare with the exact
    // error of the raw samples after the start, which is what it estimates.
    const double kept = (static_cast<double>(n) * kStrainStep - s.start_strain) / kStrainStep;
    const double exact = std::sqrt(ar1_mean_variance(tau, kept));
    EXPECT_NEAR(s.error / exact, 1.0, 0.2) << "tau " << tau;
    // tau itself, resolved down to the stored samples' spacing (pairs averaged beyond 8192).
    const double resolution = kStrainStep * static_cast<double>(n / 8192 + 1);
    EXPECT_GE(s.correlation_strain, 0.8 * tau * kStrainStep) << "tau " << tau;
    EXPECT_LE(s.correlation_strain, 1.2 * tau * kStrainStep + resolution) << "tau " << tau;
  }
}

// A step of 3 standard deviations of a block mean (at the long-run variance, which is what
// correlated blocks are judged by) after 100 strain of steady noise is detected within 12
// blocks (mean delay designed (h + 1.17) / (3 - 0.5) = 4.9 blocks for independent blocks;
// measured 5.4 at tau = 1 and 5.9 at tau = 5 over 100 seeds, at most 10 and 11), the change
// point is put within 5 strain of the truth (the alarming excursion may have begun a few
// blocks before the change by chance: 0.7 to 1.1 strain off on average), and the steady part
// then restarts after it.
TEST(SteadyState, AStepOfThreeStandardDeviationsIsDetectedAndTheSteadyPartRestarts) {
  for (const double tau : {1.0, 5.0}) {
    for (std::uint64_t seed = 1; seed <= 5; ++seed) {
      SteadyStateMonitor monitor(config_for({"x"}));
      Ar1 noise(tau, seed);
      const long change = 200 * kSamplesPerBlock;
      const double phi = std::exp(-1 / tau);
      const double step = 3 * std::sqrt((1 + phi) / (1 - phi) / kSamplesPerBlock);
      feed(monitor, 0, change, [&](long) { return noise.next(); });
      ASSERT_TRUE(monitor.steady());
      long detected_at = -1;
      for (long i = change; i < change + 40 * kSamplesPerBlock && detected_at < 0; ++i) {
        monitor.add(static_cast<double>(i) * kStrainStep, std::array<double, 1>{noise.next() + step});
        if (monitor.changes_detected() > 0) detected_at = i;
      }
      ASSERT_GE(detected_at, 0) << "tau " << tau << " seed " << seed;
      EXPECT_LE(detected_at - change, 12 * kSamplesPerBlock) << "tau " << tau << " seed " << seed;
      ASSERT_TRUE(monitor.last_change());
      EXPECT_NEAR(monitor.last_change()->change_strain, change * kStrainStep, 5.0);
      EXPECT_EQ(monitor.last_change()->series, "x");
      // The steady part never reaches back before the estimated change.
      if (monitor.steady()) {
        EXPECT_GE(*monitor.steady_since(), monitor.last_change()->change_strain);
      }
      const long end = change + 200 * kSamplesPerBlock;
      feed(monitor, detected_at + 1, end, [&](long) { return noise.next() + step; });
      ASSERT_TRUE(monitor.steady());
      EXPECT_GE(*monitor.steady_since(), monitor.last_change()->change_strain);
      EXPECT_NEAR(monitor.series_status()[0].mean, step, 4 * monitor.series_status()[0].error);
    }
  }
}

// One block 5 standard deviations off (a collision burst) raises the CUSUM by 4.5 of its 11:
// no alarm, the steady part and its average are kept.
TEST(SteadyState, ASingleBlockBlipDoesNotDiscardTheAverage) {
  SteadyStateMonitor monitor(config_for({"x"}));
  Ar1 noise(1.0, 5);
  const double blip = 5 * std::sqrt(ar1_mean_variance(1.0, kSamplesPerBlock));
  feed(monitor, 0, 2000, [&](long) { return noise.next(); });
  ASSERT_TRUE(monitor.steady());
  const double since = *monitor.steady_since();
  feed(monitor, 2000, 2010, [&](long) { return noise.next() + blip; });
  feed(monitor, 2010, 3000, [&](long) { return noise.next(); });
  EXPECT_TRUE(monitor.steady());
  EXPECT_EQ(*monitor.steady_since(), since);
  EXPECT_EQ(monitor.changes_detected(), 0u);
}

// A relaxation of 10 standard deviations with a decay strain of 2 is left out of the steady
// part as far as it biases the mean: the steady mean is the stationary one within 4 of its
// errors, and some of the start is left out (the start measured 1.5 to 7 over these seeds: a
// relaxation that the onset's 8 blocks cannot resolve from the noise may be left in, as a
// bias below the error).
TEST(SteadyState, ARelaxationIsLeftOutOfTheSteadyPart) {
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    SteadyStateMonitor monitor(config_for({"x"}));
    Ar1 noise(5.0, 20 + seed);
    feed(monitor, 0, 3000, [&](long i) {
      return noise.next() + 10 * std::exp(-static_cast<double>(i) * kStrainStep / 2);
    });
    ASSERT_TRUE(monitor.steady()) << "seed " << seed;
    EXPECT_GT(*monitor.steady_since(), 0.5) << "seed " << seed;
    const SeriesStatus& s = monitor.series_status()[0];
    EXPECT_LT(std::abs(s.mean), 4 * s.error) << "seed " << seed;
  }
}

// A series that takes part in the onset only (detect_changes false, the runs' kinetic
// energy): its warm-up holds the verdict back as any series' does, but once steady a step of
// 10 standard deviations in it raises no alarm, while the same step in a detecting series
// does (within 12 blocks, as above).
TEST(SteadyState, ASeriesThatDoesNotDetectChangesTakesPartInTheOnsetOnly) {
  const double phi = std::exp(-1.0);
  const double sd_block = std::sqrt((1 + phi) / (1 - phi) / kSamplesPerBlock);
  for (const bool detects : {false, true}) {
    SteadyStateConfig config = config_for({"H", "E"});
    config.series[1].detect_changes = detects;
    SteadyStateMonitor monitor(config);
    Ar1 h(1.0, 41), e(1.0, 42);
    const auto add = [&](long i, double shift) {
      // E relaxes from 20 sd with a decay strain of 3: the onset waits for it.
      const double relaxation = 20 * sd_block * std::exp(-static_cast<double>(i) * kStrainStep / 3);
      monitor.add(static_cast<double>(i) * kStrainStep,
                  std::array<double, 2>{h.next(), e.next() + relaxation + shift});
    };
    for (long i = 0; i < 2000; ++i) add(i, 0);
    ASSERT_TRUE(monitor.steady()) << "detects " << detects;
    EXPECT_GT(*monitor.steady_since(), 3.0) << "E's relaxation is left out";
    for (long i = 2000; i < 2000 + 12 * kSamplesPerBlock; ++i) add(i, 10 * sd_block);
    if (detects) {
      EXPECT_EQ(monitor.changes_detected(), 1u);
      ASSERT_TRUE(monitor.last_change());
      EXPECT_EQ(monitor.last_change()->series, "E");
    } else {
      EXPECT_EQ(monitor.changes_detected(), 0u);
      EXPECT_TRUE(monitor.steady());
      EXPECT_EQ(monitor.series_status()[1].cusum, 0.0);
    }
  }
}

// A series still drifting (a ramp of 0.2 sd a strain, 10 sd over the run) is reported as a
// sequence of changes naming it: at least two over 50 strain, and no steady part longer than
// 25 strain (the CUSUM of a drift against the mean before it needs 10 to 23 strain here to
// gather h).
// A series that detects no changes but varies slowly (E correlated over 20 strain, as a run's
// kinetic energy at I_g = 0.3) holds the verdict for want of effective samples at most 10
// strain after a start. Before this rule such runs stayed transient to their cap: 14 of 17
// runs of the standard scene at I_g = 0.3 in docs/accuracy.md's map, 4 with the rule
// replayed on the same series (bench/monitor_replay).
TEST(SteadyState, ASlowSeriesThatDetectsNoChangesHoldsTheVerdictAtMostTenStrain) {
  for (const std::uint32_t seed : {52u, 53u, 54u}) {
    SteadyStateConfig config = config_for({"H", "E"});
    config.series[1].detect_changes = false;
    SteadyStateMonitor monitor(config);
    Ar1 h(1.0, seed + 100), e(400.0, seed);
    for (long i = 0; i < 25 * 20; ++i)  // 25 strain
      monitor.add(static_cast<double>(i) * kStrainStep, std::array<double, 2>{h.next(), e.next()});
    ASSERT_TRUE(monitor.steady()) << "seed " << seed;
    EXPECT_LE(*monitor.steady_since(), 15.0) << "seed " << seed;
  }
}

TEST(SteadyState, ALinearDriftIsReportedAsChangesOfThatSeries) {
  SteadyStateConfig config = config_for({"drifting", "H"});
  SteadyStateMonitor monitor(config);
  Ar1 a(5.0, 1), b(5.0, 2);
  double longest = 0;
  for (long i = 0; i < 1000; ++i) {
    const double strain = static_cast<double>(i) * kStrainStep;
    monitor.add(strain, std::array<double, 2>{a.next() + 10 * strain / 50, 3 + b.next()});
    if (monitor.steady()) longest = std::max(longest, strain - *monitor.steady_since());
  }
  EXPECT_GE(monitor.changes_detected(), 2u);
  EXPECT_LE(longest, 25.0);
  ASSERT_TRUE(monitor.last_change());
  EXPECT_EQ(monitor.last_change()->series, "drifting");
}

TEST(SteadyState, ResetForgetsEverythingAndRestartsDetectionAfterTheBurnIn) {
  SteadyStateConfig config = config_for({"x"});
  config.burn_in_strain = 1.0;
  SteadyStateMonitor monitor(config);
  Ar1 noise(1.0, 9);
  feed(monitor, 0, 2000, [&](long) { return noise.next(); });
  ASSERT_TRUE(monitor.steady());
  monitor.reset(100.0);
  EXPECT_EQ(monitor.verdict(), SteadyVerdict::unknown);
  EXPECT_EQ(monitor.stored_samples(), 0u);
  EXPECT_EQ(monitor.detection_start(), 101.0);
  EXPECT_TRUE(monitor.series_status().empty());
  EXPECT_THROW(monitor.add(99.0, std::array<double, 1>{0.0}), std::invalid_argument);
  feed(monitor, 2000, 4000, [&](long) { return 3 + noise.next(); });
  ASSERT_TRUE(monitor.steady());
  EXPECT_GE(*monitor.steady_since(), 101.0);
  EXPECT_NEAR(monitor.series_status()[0].mean, 3.0, 0.2);
}

// A 0.01% drift of a very quiet series is physically irrelevant: relative_tolerance keeps it
// from being a change (and without it, it is one).
TEST(SteadyState, RelativeToleranceIgnoresAnIrrelevantShift) {
  for (const double tolerance : {0.0, 1e-3}) {
    SteadyStateConfig config;
    config.series.push_back({"H", tolerance});
    SteadyStateMonitor monitor(config);
    Ar1 noise(1.0, 4);
    feed(monitor, 0, 2000, [&](long) { return 30 + 1e-4 * noise.next(); });
    ASSERT_TRUE(monitor.steady());
    feed(monitor, 2000, 4000, [&](long) { return 30.003 + 1e-4 * noise.next(); });
    EXPECT_EQ(monitor.changes_detected(), tolerance > 0 ? 0u : 1u) << "tolerance " << tolerance;
  }
}

TEST(SteadyState, ConstantSeriesIsSteady) {
  SteadyStateMonitor monitor(config_for({"x"}));
  feed(monitor, 0, 400, [](long) { return 0.25; });
  EXPECT_TRUE(monitor.steady());
  EXPECT_EQ(monitor.series_status()[0].error, 0.0);
}

std::string saved(const SteadyStateMonitor& monitor) {
  std::ostringstream out;
  monitor.save(out);
  return out.str();
}

TEST(SteadyState, SavedAndLoadedMonitorContinuesExactlyLikeOneThatNeverStopped) {
  // A relaxation then a step: stopped while unknown, transient, steady and after a change,
  // and once the stored samples have been coarsened.
  SteadyStateConfig config = config_for({"H", "mu_star"});
  config.series[0].relative_tolerance = 1e-3;
  std::vector<std::array<double, 2>> values;
  Ar1 a(2.0, 19), b(4.0, 20);
  const long total = 24000;
  for (long n = 0; n < total; ++n) {
    const double strain = static_cast<double>(n) * kStrainStep;
    values.push_back({30 + a.next(), 0.3 + 10 * std::exp(-strain / 2) + b.next() +
                                         (n >= 5000 ? 3.0 : 0.0)});
  }
  SteadyStateMonitor straight(config);
  long n = 0;
  for (const double stop : {0.33, 2.27, 150.11, 251.3, 1100.7}) {
    for (; static_cast<double>(n) * kStrainStep < stop; ++n)
      straight.add(static_cast<double>(n) * kStrainStep, values[n]);
    const std::string bytes = saved(straight);
    std::istringstream in(bytes);
    SteadyStateMonitor restored = SteadyStateMonitor::load(in);
    EXPECT_EQ(saved(restored), bytes);
    SteadyStateMonitor continued = straight;
    for (long m = n; m < std::min(total, n + 3000); ++m) {
      const double strain = static_cast<double>(m) * kStrainStep;
      continued.add(strain, values[m]);
      restored.add(strain, values[m]);
    }
    EXPECT_EQ(saved(restored), saved(continued)) << "stopped at " << stop;
  }
  EXPECT_GE(straight.changes_detected(), 1u);
  EXPECT_TRUE(straight.steady());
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
  other_version[8] = 2;
  EXPECT_THROW(load(other_version), CheckpointError);
  other_version[8] = 5;
  EXPECT_THROW(load(other_version), CheckpointError);
  EXPECT_THROW(load("SHEARCKP" + bytes.substr(8)), CheckpointError);
  EXPECT_NO_THROW(load(bytes));
}

// A checkpoint of format 3 (written before series could stay out of change detection) is
// still read, every series detecting changes as it did then: the state continues exactly as
// that of the same monitor saved in format 4.
TEST(SteadyState, AFormatThreeCheckpointResumesWithEverySeriesDetectingChanges) {
  SteadyStateMonitor monitor(config_for({"H", "mu_star"}));
  Ar1 a(2.0, 7), b(3.0, 8);
  for (long n = 0; n < 3000; ++n)
    monitor.add(static_cast<double>(n) * kStrainStep, std::array<double, 2>{a.next(), b.next()});
  const std::string v4 = saved(monitor);
  // Frame: magic, u32 version, u64 size, payload, u64 checksum. Payload: four doubles, u64
  // series count, then per series u64 length, name, double tolerance and (format 4) a bool.
  std::string payload = v4.substr(20, v4.size() - 28);
  std::size_t at = 4 * 8 + 8;
  for (int k = 0; k < 2; ++k) {
    std::uint64_t length = 0;
    std::memcpy(&length, payload.data() + at, 8);
    at += 8 + length + 8;
    ASSERT_EQ(payload[at], 1) << "detect_changes of series " << k;
    payload.erase(at, 1);
  }
  std::string v3 = v4.substr(0, 8);
  const std::uint32_t version = 3;
  const std::uint64_t size = payload.size(), sum = bytes::checksum(payload);
  v3.append(reinterpret_cast<const char*>(&version), 4);
  v3.append(reinterpret_cast<const char*>(&size), 8);
  v3 += payload;
  v3.append(reinterpret_cast<const char*>(&sum), 8);
  std::istringstream in(v3);
  const SteadyStateMonitor restored = SteadyStateMonitor::load(in);
  EXPECT_EQ(saved(restored), v4);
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
  expect_rejected(with([](auto& c) { c.series.clear(); }), "series");
  expect_rejected(with([](auto& c) { c.series[1].name = "H"; }), "series[1].name");
  expect_rejected(with([](auto& c) { c.series[0].relative_tolerance = -1; }),
                  "series[0].relative_tolerance");
  expect_rejected(with([](auto& c) { c.min_effective_samples = 2; }), "min_effective_samples");
  expect_rejected(with([](auto& c) { c.false_alarm_rate = 0; }), "false_alarm_rate");
  expect_rejected(with([](auto& c) { c.false_alarm_rate = 1; }), "false_alarm_rate");
  expect_rejected(with([](auto& c) { c.burn_in_strain = -1; }), "burn_in_strain");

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

TEST(SteadyStateBurnIn, TheRelaxationAfterAStartIsNeverStored) {
  // A sharp dip right after the start (the affine start's relaxation): with the burn-in it
  // is not even stored, so no start can include it.
  SteadyStateConfig config = config_for({"nu"});
  config.burn_in_strain = 1.0;
  SteadyStateMonitor monitor(config);
  Ar1 noise(2.0, 5);
  feed(monitor, 0, 1000, [&](long i) {
    const double g = static_cast<double>(i) * kStrainStep;
    return noise.next() + (g < 1.0 ? -50.0 : 0.0);
  });
  ASSERT_TRUE(monitor.steady());
  EXPECT_GE(*monitor.steady_since(), 1.0);
  EXPECT_LT(std::abs(monitor.series_status()[0].mean), 4 * monitor.series_status()[0].error);
}

}  // namespace
}  // namespace shearcell
