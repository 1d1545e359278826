// The error of a correlated mean, the warm-up's end and the CUSUM threshold (core/statistics.h),
// checked on series whose statistics are known exactly.
#include "shearcell/core/statistics.h"
#include "ar1_noise.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

namespace shearcell::stats {
namespace {

// n samples of unit-variance AR(1) noise with correlation exp(-t / tau).
std::vector<double> ar1(std::size_t n, double tau, std::uint32_t seed) {
  testing::Ar1Noise noise(tau, seed);
  std::vector<double> x(n);
  for (double& v : x) v = noise.next();
  return x;
}

// Exact standard deviation of the mean of n samples of that AR(1).
double ar1_error(std::size_t n, double tau) {
  return std::sqrt(testing::ar1_mean_variance(tau, static_cast<double>(n)));
}

// The reported error of each single series lies within 20% of the exact one for correlation
// times of 1 to 100 samples (series 2000 tau long: the estimate's own scatter is about 4%, so
// the bound fails for a bias or a wrong formula, not for noise), and the mean over seeds within
// 7% (a bias of the estimator larger than that fails).
TEST(StatisticalInefficiency, ErrorOfAnAr1MeanIsWithinTwentyPercentOfTheExactOne) {
  for (double tau : {1.0, 3.0, 10.0, 30.0, 100.0}) {
    const std::size_t n = static_cast<std::size_t>(2000 * tau);
    const double exact = ar1_error(n, tau);
    double ratio_sum = 0;
    const int seeds = 6;
    for (int seed = 1; seed <= seeds; ++seed) {
      const std::vector<double> x = ar1(n, tau, 1000 * seed + static_cast<std::uint32_t>(tau));
      const Inefficiency e = statistical_inefficiency(x);
      EXPECT_TRUE(e.reliable) << "tau " << tau;
      const double ratio = e.error() / exact;
      EXPECT_NEAR(ratio, 1.0, 0.2) << "tau " << tau << " seed " << seed;
      ratio_sum += ratio;
    }
    EXPECT_NEAR(ratio_sum / seeds, 1.0, 0.07) << "tau " << tau;
  }
}

// White noise: g is 1 within its scatter, so the error is the familiar sigma / sqrt(n).
TEST(StatisticalInefficiency, WhiteNoiseHasInefficiencyOne) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> noise(5.0, 2.0);
  std::vector<double> x(20000);
  for (double& v : x) v = noise(rng);
  const Inefficiency e = statistical_inefficiency(x);
  EXPECT_NEAR(e.g, 1.0, 0.1);
  EXPECT_NEAR(e.mean, 5.0, 0.05);
  EXPECT_NEAR(e.variance, 4.0, 0.15);
  EXPECT_TRUE(e.reliable);
}

// A series only four correlation times long (about two effectively independent samples)
// cannot estimate its own error: at most 10% of such series claim a reliable one (6% measured
// over these 400 seeds; a criterion without the minimum of effective samples passes them all).
TEST(StatisticalInefficiency, ASeriesFewCorrelationTimesLongIsNotReliable) {
  int reliable = 0;
  for (std::uint32_t seed = 1; seed <= 400; ++seed)
    reliable += statistical_inefficiency(ar1(200, 50, seed)).reliable;
  EXPECT_LE(reliable, 40);
}

TEST(StatisticalInefficiency, ConstantSeriesHasZeroErrorAndEveryStep) {
  const std::vector<double> x(100, 2.5);
  const Inefficiency e = statistical_inefficiency(x);
  EXPECT_EQ(e.error(), 0.0);
  EXPECT_EQ(e.effective_samples, 100.0);
  EXPECT_TRUE(e.reliable);
}

std::vector<std::size_t> grid(std::size_t n, std::size_t every) {
  std::vector<std::size_t> c;
  for (std::size_t t = 0; t < n; t += every) c.push_back(t);
  return c;
}

// Stationary data: the warm-up detection discards little (on average below 10% over seeds,
// never more than half): the one-standard-error rule keeps noise in g from throwing data away.
TEST(WarmUp, StationaryDataIsKeptAlmostWhole) {
  double discarded = 0;
  const int seeds = 20;
  for (int seed = 1; seed <= seeds; ++seed) {
    const std::vector<double> x = ar1(2000, 5, static_cast<std::uint32_t>(seed));
    const WarmUp w = detect_warm_up(x, grid(x.size(), 20));
    EXPECT_LT(w.start, 1000u) << "seed " << seed;
    discarded += static_cast<double>(w.start) / 2000.0;
  }
  EXPECT_LT(discarded / seeds, 0.1);
}

// A relaxation of 10 standard deviations decaying over 200 samples (down to 0.5 sigma after
// 600) is cut: the start lies after most of it and the mean after it is unbiased.
TEST(WarmUp, ARelaxationIsLeftOut) {
  for (int seed = 1; seed <= 10; ++seed) {
    std::vector<double> x = ar1(4000, 5, 50u + static_cast<std::uint32_t>(seed));
    for (std::size_t i = 0; i < x.size(); ++i) x[i] += 10 * std::exp(-static_cast<double>(i) / 200);
    const WarmUp w = detect_warm_up(x, grid(x.size(), 20));
    EXPECT_GE(w.start, 300u) << "seed " << seed;
    EXPECT_LE(w.start, 2000u) << "seed " << seed;
    EXPECT_LT(std::abs(w.after.mean), 4 * w.after.error()) << "seed " << seed;
  }
}

TEST(WarmUp, NoCandidateLeavesEnoughSamples) {
  const std::vector<double> x = ar1(10, 1, 1);
  const std::size_t candidates[] = {0, 5};
  const WarmUp w = detect_warm_up(x, candidates, 16);
  EXPECT_EQ(w.start, x.size());
}

TEST(Cusum, ThresholdInvertsTheRunLength) {
  for (double arl : {10.0, 500.0, 1e6})
    EXPECT_NEAR(cusum_average_run_length(cusum_threshold(arl, 0.5), 0.5) / arl, 1.0, 1e-9);
  EXPECT_THROW(cusum_threshold(0.5, 0.5), std::invalid_argument);
}

// Siegmund's approximation, which sets the monitor's false-alarm rate, holds: on independent
// Gaussian data the mean run length of a one-sided CUSUM designed for 500 lies within 10% of
// 500 (2000 alarms: the mean's own scatter is 2%).
TEST(Cusum, MeanRunLengthOnGaussianNoiseIsTheDesignedOne) {
  const double k = 0.5, h = cusum_threshold(500, k);
  std::mt19937_64 rng(11);
  std::normal_distribution<double> noise;
  double total = 0;
  const int alarms = 2000;
  for (int a = 0; a < alarms; ++a) {
    double s = 0;
    int length = 0;
    do {
      s = std::max(0.0, s + noise(rng) - k);
      ++length;
    } while (s <= h);
    total += length;
  }
  EXPECT_NEAR(total / alarms / 500, 1.0, 0.1);
}


// Weighted least squares (the sweep's friction and dilatancy laws): exact data give the line
// back, and on Gaussian noise of known sigma the stated slope error covers the true slope in
// 68.3 % of 4000 fits (binomial sd 0.7 %: the band 0.65-0.71 fails with probability < 1e-4
// for an honest error).
TEST(WeightedLeastSquares, RecoversALineAndItsErrorsAreHonest) {
  const std::vector<double> x = {0.01, 0.03, 0.05, 0.08, 0.1, 0.15, 0.2};
  std::vector<std::vector<double>> design;
  for (double xi : x) design.push_back({1.0, xi});
  std::vector<double> exact;
  for (double xi : x) exact.push_back(0.25 + 1.1 * xi);
  const LinearFit f = weighted_least_squares(design, exact, std::vector<double>(x.size(), 0.01));
  ASSERT_TRUE(f.ok) << f.reason;
  EXPECT_NEAR(f.parameters[0], 0.25, 1e-12);
  EXPECT_NEAR(f.parameters[1], 1.1, 1e-12);
  EXPECT_NEAR(f.chi2, 0.0, 1e-20);

  std::mt19937_64 rng(11);
  std::vector<double> sigma;
  for (std::size_t i = 0; i < x.size(); ++i) sigma.push_back(0.002 * (1 + static_cast<double>(i % 3)));
  int covered_absolute = 0, covered_scaled = 0;
  const int trials = 4000;
  for (int t = 0; t < trials; ++t) {
    std::vector<double> y;
    for (std::size_t i = 0; i < x.size(); ++i)
      y.push_back(exact[i] + std::normal_distribution<double>(0, sigma[i])(rng));
    const LinearFit absolute = weighted_least_squares(design, y, sigma, false);
    const LinearFit scaled = weighted_least_squares(design, y, sigma, true);
    ASSERT_TRUE(absolute.ok && scaled.ok);
    covered_absolute += std::abs(absolute.parameters[1] - 1.1) < std::sqrt(absolute.covariance[1][1]);
    covered_scaled += std::abs(scaled.parameters[1] - 1.1) < std::sqrt(scaled.covariance[1][1]);
  }
  EXPECT_NEAR(covered_absolute / static_cast<double>(trials), 0.683, 0.03);
  // Scaled by chi2/dof (5 dof), the interval is a Student-t one read as Gaussian: narrower
  // coverage, t_5's P(|t| < 1) = 0.637.
  EXPECT_NEAR(covered_scaled / static_cast<double>(trials), 0.637, 0.03);

  // A design that cannot determine the line is refused, saying why.
  const LinearFit flat = weighted_least_squares(
      {{1.0, 0.1}, {1.0, 0.1}, {1.0, 0.1}}, {1, 2, 3}, {1, 1, 1});
  EXPECT_FALSE(flat.ok);
  EXPECT_NE(flat.reason.find("rank"), std::string::npos);
}


// A series with a slow mode it is too short to show: 90% of its variance decorrelates over
// 2 samples, 10% over 200, and it is 2000 samples long (10 slow times). Its own error misses
// the slow part; the scatter of independent replicas does not.
std::vector<double> with_slow_mode(std::uint32_t seed) {
  testing::Ar1Noise fast(2, seed), slow(200, seed + 7777777);
  std::vector<double> x(2000);
  for (double& v : x) v = std::sqrt(0.9) * fast.next() + std::sqrt(0.1) * slow.next();
  return x;
}

// Error rate bounded: the one-sigma interval of the combined mean (Student's t, k - 1 degrees
// of freedom) covers the true mean (0) in 68.3% of the sets of 4 replicas; over 600 sets the
// binomial scatter is 1.9%, so [0.62, 0.75] fails for a wrong formula (the plain s / sqrt(k)
// without t covers 58% at k = 4), not for noise. The replicas' own errors (Geyer) cover
// markedly less: that is what the replicas are for.
TEST(Replicas, TheirScatterCoversASlowModeThatEachRunsOwnErrorMisses) {
  int combined_covers = 0, single_covers = 0, singles = 0;
  const int sets = 600, k = 4;
  for (int set = 0; set < sets; ++set) {
    std::vector<double> means, errors;
    for (int r = 0; r < k; ++r) {
      const std::vector<double> x = with_slow_mode(static_cast<std::uint32_t>(1 + k * set + r));
      const Inefficiency e = statistical_inefficiency(x);
      means.push_back(e.mean);
      errors.push_back(e.reliable ? e.error() : std::nan(""));
      if (e.reliable) ++singles, single_covers += std::abs(e.mean) <= e.error();
    }
    const ReplicaCombination c = combine_replicas(means, errors);
    ASSERT_EQ(c.count, 4u);
    ASSERT_EQ(c.dof, 3);
    combined_covers += std::abs(c.mean) <= c.interval(0.6827);
  }
  const double combined = static_cast<double>(combined_covers) / sets;
  const double single = static_cast<double>(single_covers) / singles;
  std::printf("one-sigma coverage: combined %.3f, single runs' own errors %.3f\n", combined, single);
  EXPECT_GT(combined, 0.62);
  EXPECT_LT(combined, 0.75);
  EXPECT_LT(single, 0.62) << "the slow mode should escape the single-run error";
}

// Error rate bounded: with honest Gaussian errors the consistency test's p-value falls below
// 0.01 in 1% of the cases (20000 sets of 6: binomial scatter 0.07%, bounds 0.7-1.3%); with
// errors stated at half their size it does so in most (58% expected at k = 6).
TEST(Replicas, TheConsistencyTestFlagsErrorsTooSmallAtItsStatedRate) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> unit;
  int honest_flags = 0, halved_flags = 0;
  const int sets = 20000;
  for (int set = 0; set < sets; ++set) {
    std::vector<double> v, e, half;
    for (int r = 0; r < 6; ++r) {
      const double sigma = 0.5 + 0.25 * r;  // replicas of different lengths
      v.push_back(3.0 + sigma * unit(rng));
      e.push_back(sigma);
      half.push_back(0.5 * sigma);
    }
    const ReplicaCombination honest = combine_replicas(v, e), halved = combine_replicas(v, half);
    ASSERT_TRUE(honest.tested);
    honest_flags += honest.p_value < 0.01;
    halved_flags += halved.p_value < 0.01;
    EXPECT_NEAR(halved.scatter_over_errors, 2 * honest.scatter_over_errors, 1e-12);
  }
  EXPECT_NEAR(static_cast<double>(honest_flags) / sets, 0.01, 0.003);
  EXPECT_GT(static_cast<double>(halved_flags) / sets, 0.5);
}

// The bookkeeping: NaN values are left out with their errors, a missing error leaves the
// errors untested, fewer than two values give no error, and the t quantile is Student's
// (k = 2: t_1(0.84135) = 1.8373).
TEST(Replicas, MissingValuesAndErrorsAreLeftOutAndSaidSo) {
  const double nan = std::nan("");
  const std::vector<double> v{1.0, nan, 3.0}, e{0.5, 0.1, 0.5};
  const ReplicaCombination c = combine_replicas(v, e);
  EXPECT_EQ(c.count, 2u);
  EXPECT_DOUBLE_EQ(c.mean, 2.0);
  EXPECT_DOUBLE_EQ(c.error, 1.0);  // s = sqrt(2), / sqrt(2)
  EXPECT_NEAR(c.interval(0.6827), 1.8373, 2e-3);
  EXPECT_TRUE(c.tested);
  EXPECT_DOUBLE_EQ(c.chi2, 8.0);  // equal errors: the weighted mean is the mean
  const ReplicaCombination untested = combine_replicas(v, std::vector<double>{0.5, 0.1, nan});
  EXPECT_FALSE(untested.tested);
  EXPECT_EQ(untested.p_value, 1.0);
  const ReplicaCombination one = combine_replicas(std::vector<double>{nan, 4.0});
  EXPECT_EQ(one.count, 1u);
  EXPECT_EQ(one.mean, 4.0);
  EXPECT_EQ(one.error, 0.0);
  EXPECT_EQ(one.interval(0.6827), 0.0);
  EXPECT_THROW(combine_replicas(v, std::vector<double>{1.0}), std::invalid_argument);
}

}  // namespace
}  // namespace shearcell::stats
