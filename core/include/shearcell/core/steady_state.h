// Steady-state monitor: tells, while a run goes on, whether its measured series (H, mu* = S/P,
// nu, E_c ...) are still transient or steady, the shear strain at which steadiness began, and
// what the steady part is worth (da Cruz et al. 2005, Sec. IV.A: "we look for a steady flow,
// characterized by constant time-averaged quantities of the flowing layer"). The statistics
// themselves are in statistics.h.
//
// Two stages, re-run each time a block of `block_strain` closes.
//  1. Warm-up (verdict unknown or transient). Per series, the start t0 that maximises the
//     effectively independent samples after it (Chodera's equilibration detection); the steady
//     part begins at the latest of the series' starts, or at the first later candidate where
//     the verdict holds. The verdict turns steady once every series has at least
//     `min_effective_samples` effectively independent samples after the start, so that its
//     error can be estimated (statistics.h: fewer cannot tell their own error), and the two
//     halves after it differ by less than 2 standard errors (Chodera's rule maximises the data
//     kept; it does not test that the rest is stationary, and a relaxation or a drift that a
//     short series hides passes it), and the steady part spans at least 8 blocks (4 strain
//     by default): shorter stretches of correlated data look stationary by chance. The start
//     found is then kept: later samples lengthen the steady part, only a change ends it.
//     (Searching the start again as the steady part grew was tried: on the replicas of
//     validation/coverage.py it moved the start of stationary runs as far as 45 of 60 strain,
//     the latest of four noisy per-series starts, and made the errors worse.)
//  2. Change detection (verdict steady). Each new block mean is compared with the mean of the
//     steady part before it, z = (block mean - mean) / sd, sd^2 = var(block mean) +
//     var(steady mean) from the steady part's variance and statistical inefficiency, so
//     correlated samples are standardised by their long-run variance. A two-sided CUSUM with
//     allowance k = 0.5 sd (or relative_tolerance |mean| if larger: smaller changes are not
//     worth a verdict) accumulates z; its threshold h is set from Siegmund's run length so
//     that stationary data raise a false alarm at most `false_alarm_rate` times per 100 strain,
//     all series and both signs together. One block must exceed h + k standard deviations
//     to alarm on its own, so a blip does not discard the average; a persistent shift of
//     3 sd alarms within about (h + 1.17) / 2.5 blocks.
//     The detector is armed once the steady part before the block knows its g to +-50%.
//     On an alarm the verdict turns transient and stage 1 restarts on the data after the
//     estimated change point (where the alarming CUSUM last left zero): what came before
//     belongs to another state.
//     Measured on AR(1) series (bench/monitor_rates): over long stationary runs the alarms are
//     0.03-0.3 of the designed number; within the first 100 strain of a run, none of 100
//     runs alarmed for correlation strains up to 1, but 5 did at 2.5 and 7 at 5 (designed:
//     0.1): where the noise decorrelates slowly, the first steady stretch is too short to
//     know it (its g is estimated 3-7 times too small) and the stated rate does not hold.
//     Holding the detector until the steady part spans 30 strain still left 2 and 3 and
//     missed more steps; it was not kept.
//     A series may take part in stage 1 only (SteadySeriesDef::detect_changes): one whose
//     slow variations belong to the steady flow would otherwise alarm on them (a run's kinetic
//     energy did, 0.23 times per 100 strain at I_g = 0.3: bench/monitor_replay).
// reset() (a control change) forgets everything, as a new run would.
//
// Memory: the samples since the last reset, up to kMaxStoredSamples per series; beyond, pairs
// of stored samples are averaged (their mean keeps the long-run variance, so errors and
// starts stay right at half the resolution). Cost per closed block: O(n W) to follow a steady
// state, O(32 n W) per series during warm-up (n stored samples, W the correlation window).
#pragma once

#include <cstddef>
#include <cstdint>
#include <iosfwd>
#include <optional>
#include <span>
#include <string>
#include <vector>

namespace shearcell {

/// One monitored series.
struct SteadySeriesDef {
  std::string name;  ///< named in the verdict when it drifts ("H", "mu_star", "nu", "E_c" ...)
  /// A shift smaller than relative_tolerance * |mean| is never worth an alarm, so a very quiet
  /// series (H) is not called transient for a physically irrelevant 0.01% change. 0: none.
  double relative_tolerance = 0.0;
  /// False: the series takes part in the onset (its warm-up must be over) but not in change
  /// detection, for a series whose slow variations belong to the steady flow itself (the
  /// kinetic energy: da Cruz et al. 2005, Sec. V.C, "slow variations associated to the
  /// intermediate situations" between shear localised at either wall).
  bool detect_changes = true;
};

/// Plain definition of a monitor; checked by the SteadyStateMonitor constructor.
struct SteadyStateConfig {
  std::vector<SteadySeriesDef> series;  ///< K >= 1 series, unique non-empty names
  double block_strain = 0.5;            ///< cadence of the tests, unit of the change detector
  /// Samples less than this strain after the first sample (or a reset) are not kept: the sharp
  /// relaxation right after shear starts or a setpoint changes.
  double burn_in_strain = 0.0;
  double min_effective_samples = 10;  ///< per series, after the start, to call it steady (>= 4)
  /// False alarms per 100 strain of stationary data, all series and signs (0 < rate < 1).
  double false_alarm_rate = 1e-3;
};

enum class SteadyVerdict : std::uint8_t {
  unknown = 0,    ///< too few samples since construction, reset or change to test
  transient = 1,  ///< some series has fewer than min_effective_samples after the best start
  steady = 2,     ///< steady since steady_since(), no change detected after it
};

/// What the monitor knows of one series (its steady part once steady, else the best start).
struct SeriesStatus {
  double start_strain = 0;        ///< first strain of the part described
  double mean = 0;                ///< of that part
  double error = 0;               ///< standard error of the mean (correlation included)
  double effective_samples = 0;   ///< n / g
  double correlation_strain = 0;  ///< integrated autocorrelation time, g / 2 sample intervals
  bool enough = false;            ///< effective_samples >= min_effective_samples
  bool reliable = false;          ///< enough, and the error known to +-50% (statistics.h)
  /// At the onset: second half's mean minus the first half's, in standard errors; the part is
  /// stationary when it is within 2 (or within relative_tolerance |mean|).
  double shift = 0;
  bool stationary = false;
  double cusum = 0;               ///< max(S+, S-) in standard deviations; alarm above threshold
};

/// The last change detected while steady.
struct SteadyChange {
  double alarm_strain = 0;   ///< strain of the block that crossed the threshold
  double change_strain = 0;  ///< estimated start of the change
  std::string series;        ///< the series that alarmed
};

/// Incremental steady-state test of K named series against shear strain. Owns no threads and
/// does no I/O besides the checkpoint streams handed in; not thread-safe.
class SteadyStateMonitor {
 public:
  static constexpr std::size_t kMaxStoredSamples = 8192;
  static constexpr double kAllowance = 0.5;  ///< CUSUM k, in standard deviations

  /// Throws std::invalid_argument naming the bad field.
  explicit SteadyStateMonitor(SteadyStateConfig config);

  /// Adds one sample: the shear strain and one value per series, in config order. Strain must
  /// not decrease; throws std::invalid_argument on a wrong value count, a strain going backwards
  /// or a non-finite number (the monitor is then unchanged).
  void add(double strain, std::span<const double> values);

  /// Forgets everything (after a setpoint change): verdict unknown, blocks start at `strain`,
  /// later samples must not be below it. Throws std::invalid_argument if `strain` is not finite.
  void reset(double strain);

  SteadyVerdict verdict() const { return verdict_; }
  bool steady() const { return verdict_ == SteadyVerdict::steady; }
  /// Strain of the first sample of the steady part; empty unless steady.
  std::optional<double> steady_since() const;
  /// Where the best start found so far lies, steady or not (empty before any test): the part
  /// after it is what a not-yet-steady run should be averaged over.
  std::optional<double> best_start() const;
  /// Whether a sample at `strain` belongs to the steady part (steady and strain >= steady_since).
  bool in_steady_part(double strain) const;
  /// Strain at which detection (re)started: the first sample, the last reset or the last change.
  double detection_start() const { return floor_strain_; }

  /// Names of the series that keep the verdict from steady (empty when steady or unknown).
  std::vector<std::string> drifting_series() const;
  /// Per series, in config order; empty before the first test.
  const std::vector<SeriesStatus>& series_status() const { return status_; }
  const std::optional<SteadyChange>& last_change() const { return last_change_; }
  std::uint64_t changes_detected() const { return changes_; }
  /// The CUSUM threshold h, in standard deviations.
  double threshold() const { return threshold_; }

  std::uint64_t blocks_seen() const { return blocks_seen_; }  ///< closed since reset
  std::size_t stored_samples() const { return strain_.size(); }
  const SteadyStateConfig& config() const { return config_; }

  /// Writes the whole monitor: "SHSTEADY", version (u32), payload size (u64), payload,
  /// FNV-1a 64 of the payload; little-endian, doubles as their IEEE-754 bits, so a loaded
  /// monitor continues bit for bit. Throws CheckpointError if the stream fails.
  void save(std::ostream& out) const;
  /// Reads what save wrote; a truncated, corrupt or other-version stream throws CheckpointError
  /// (checkpoint.h).
  static SteadyStateMonitor load(std::istream& in);

 private:
  void store(double strain, std::span<const double> values, std::uint64_t count);
  void coarsen();
  void close_block();
  void find_steady_start();
  void follow_steady_state(const std::vector<double>& block_mean, std::uint64_t block_count,
                           double block_first_strain);
  std::size_t index_at(double strain) const;  // first stored sample at or after strain
  std::span<const double> column(std::size_t series, std::size_t from, std::size_t to);
  double sample_spacing(std::size_t from, std::size_t to) const;
  template <typename Monitor, typename Io>
  static void fields(Monitor& m, Io&& io);

  SteadyStateConfig config_;
  std::size_t series_count_ = 0;  // K
  double threshold_ = 0;          // h

  // Block grid and the open block.
  bool started_ = false;  // origin set (first sample or reset)
  double origin_ = 0;     // strain where block 0 starts
  double last_strain_ = 0;
  std::int64_t open_index_ = 0;  // grid index of the open block
  std::uint64_t open_count_ = 0;
  double open_first_strain_ = 0;
  std::vector<double> open_sums_;  // K

  // Stored samples: strain_[i], values_[i * K + s]; each the mean of stride_ raw samples.
  std::vector<double> strain_, values_;
  std::uint64_t stride_ = 1;
  std::uint64_t pending_count_ = 0;  // raw samples waiting to make a stored one
  double pending_strain_ = 0;
  std::vector<double> pending_sums_;  // K

  // Verdict.
  std::uint64_t blocks_seen_ = 0;
  SteadyVerdict verdict_ = SteadyVerdict::unknown;
  double floor_strain_ = 0;  // the start is never before it (reset or change point)
  double steady_since_ = 0;  // meaningful when steady
  bool has_best_start_ = false;
  double best_start_ = 0;
  std::vector<SeriesStatus> status_;
  std::vector<double> cusum_high_, cusum_low_;                  // K
  std::vector<double> excursion_high_, excursion_low_;          // K: strain each left zero
  std::vector<std::uint64_t> armed_;  // K: 1 once the reference knew its g (then for good)
  std::optional<SteadyChange> last_change_;
  std::uint64_t changes_ = 0;
  std::vector<double> scratch_;
};

}  // namespace shearcell
