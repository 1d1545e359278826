#include "byte_stream.h"
#include "shearcell/core/steady_state.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <istream>
#include <limits>
#include <ostream>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <unordered_set>

#include "shearcell/core/checkpoint.h"
#include "shearcell/core/statistics.h"

namespace shearcell {

namespace {

constexpr char kMagic[8] = {'S', 'H', 'S', 'T', 'E', 'A', 'D', 'Y'};
// 3: warm-up detection and CUSUM; 4: which series detect changes (3 is read: all of them).
constexpr std::uint32_t kFormatVersion = 4;
constexpr std::uint64_t kMaxPayload = std::uint64_t{1} << 32;
// A standard deviation below this fraction of the series' magnitude is rounding: a constant
// series whose samples differ in the last bits would otherwise alarm on arbitrary z.
constexpr double kRoundingFloor = 1e-12;
// Warm-up candidates per test, and the fewest stored samples a candidate leaves after it.
constexpr std::size_t kCandidates = 32;
constexpr std::size_t kMinTail = 16;
// The onset's shift test: the halves after a start may differ by this many standard errors.
// A stationary series fails it 5% of the time, which only delays the verdict by a block.
constexpr double kOnsetShift = 2.0;
constexpr double kOnsetBlocks = 8;
// The longest a series that detects no changes may hold the onset back for want of effective
// samples, in strain (find_steady_start).
constexpr double kSlowSeriesWindow = 10;

// What a series' part after `start` is worth, from its statistical inefficiency; a verdict
// needs `enough` samples, an error to print `reliable` ones (statistics.h).
void describe(SeriesStatus& st, const stats::Inefficiency& e, double start, double spacing,
              double min_effective_samples) {
  st.start_strain = start;
  st.mean = e.mean;
  st.error = e.error();
  st.effective_samples = e.effective_samples;
  st.correlation_strain = 0.5 * e.g * spacing;
  st.reliable = e.reliable;
  // Steady needs the samples, not yet an error known to +-50% (that takes about 48
  // correlation times; the CUSUM bounds g for itself meanwhile).
  st.enough = e.resolved && e.effective_samples >= min_effective_samples;
}

double mean_of(std::span<const double> x) {
  double sum = 0;
  for (double v : x) sum += v;
  return x.empty() ? 0.0 : sum / static_cast<double>(x.size());
}

// Residuals of x about its least-squares line against the sample index.
std::vector<double> detrended(std::span<const double> x) {
  const double n = static_cast<double>(x.size()), centre = 0.5 * (n - 1);
  double mean = 0, sxy = 0, sxx = 0;
  for (double v : x) mean += v;
  mean /= n;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double d = static_cast<double>(i) - centre;
    sxy += d * (x[i] - mean), sxx += d * d;
  }
  const double slope = sxx > 0 ? sxy / sxx : 0.0;
  std::vector<double> r(x.size());
  for (std::size_t i = 0; i < x.size(); ++i)
    r[i] = x[i] - mean - slope * (static_cast<double>(i) - centre);
  return r;
}

std::string config_error(const std::string& field, const std::string& what) {
  return "SteadyStateConfig." + field + " " + what;
}

}  // namespace

SteadyStateMonitor::SteadyStateMonitor(SteadyStateConfig config) : config_(std::move(config)) {
  const SteadyStateConfig& c = config_;
  if (c.series.empty())
    throw std::invalid_argument(config_error("series", "is empty: monitor at least one series"));
  std::unordered_set<std::string> names;
  for (std::size_t s = 0; s < c.series.size(); ++s) {
    const std::string field = "series[" + std::to_string(s) + "]";
    if (c.series[s].name.empty())
      throw std::invalid_argument(config_error(field + ".name", "is empty"));
    if (!names.insert(c.series[s].name).second)
      throw std::invalid_argument(
          config_error(field + ".name", "'" + c.series[s].name + "' is used twice"));
    const double tolerance = c.series[s].relative_tolerance;
    if (!std::isfinite(tolerance) || tolerance < 0)
      throw std::invalid_argument(
          config_error(field + ".relative_tolerance", "must be finite and >= 0"));
  }
  if (!std::isfinite(c.block_strain) || c.block_strain <= 0)
    throw std::invalid_argument(config_error(
        "block_strain", "must be finite and > 0 (got " + std::to_string(c.block_strain) + ")"));
  if (!(c.burn_in_strain >= 0 && std::isfinite(c.burn_in_strain)))
    throw std::invalid_argument(config_error("burn_in_strain", "must be finite and >= 0"));
  if (!(c.min_effective_samples >= 4 && c.min_effective_samples <= 1e6))
    throw std::invalid_argument(config_error("min_effective_samples", "must be in [4, 1e6]"));
  if (!(c.false_alarm_rate > 0 && c.false_alarm_rate < 1))
    throw std::invalid_argument(config_error("false_alarm_rate", "must be in (0, 1)"));

  series_count_ = c.series.size();
  // One-sided charts: two per series that detects changes, 100 / block_strain blocks per 100
  // strain.
  const double detecting = static_cast<double>(std::count_if(
      c.series.begin(), c.series.end(), [](const SteadySeriesDef& d) { return d.detect_changes; }));
  const double charts = 2.0 * std::max(1.0, detecting);
  const double run_length = charts * (100.0 / c.block_strain) / c.false_alarm_rate;
  threshold_ = stats::cusum_threshold(std::max(1.0, run_length), kAllowance);
  open_sums_.assign(series_count_, 0.0);
  pending_sums_.assign(series_count_, 0.0);
  cusum_high_.assign(series_count_, 0.0);
  cusum_low_.assign(series_count_, 0.0);
  excursion_high_.assign(series_count_, 0.0);
  excursion_low_.assign(series_count_, 0.0);
  armed_.assign(series_count_, 0);
}

void SteadyStateMonitor::add(double strain, std::span<const double> values) {
  if (values.size() != series_count_)
    throw std::invalid_argument("sample has " + std::to_string(values.size()) +
                                " values, the monitor has " + std::to_string(series_count_) +
                                " series");
  if (!std::isfinite(strain)) throw std::invalid_argument("sample strain is not finite");
  for (std::size_t s = 0; s < series_count_; ++s)
    if (!std::isfinite(values[s]))
      throw std::invalid_argument("sample value of series '" + config_.series[s].name +
                                  "' is not finite");
  if (started_ && strain < last_strain_)
    throw std::invalid_argument("sample strain " + std::to_string(strain) +
                                " goes backwards (last strain " + std::to_string(last_strain_) +
                                ")");
  const double origin = started_ ? origin_ : strain;
  const double index = std::floor((strain - origin) / config_.block_strain);
  if (index > 0x1p62) throw std::invalid_argument("sample strain is too far from the block origin");
  if (!started_) floor_strain_ = origin + config_.burn_in_strain;
  started_ = true;
  origin_ = origin;
  last_strain_ = strain;
  if (strain < origin + config_.burn_in_strain) return;  // the relaxation after a start or reset

  const auto block = static_cast<std::int64_t>(index);
  if (open_count_ > 0 && block != open_index_) close_block();
  if (open_count_ == 0) {
    open_index_ = block;
    open_first_strain_ = strain;
  }
  ++open_count_;
  for (std::size_t s = 0; s < series_count_; ++s) open_sums_[s] += values[s];
  store(strain, values, 1);
}

void SteadyStateMonitor::store(double strain, std::span<const double> values,
                               std::uint64_t count) {
  pending_count_ += count;
  pending_strain_ += strain * static_cast<double>(count);
  for (std::size_t s = 0; s < series_count_; ++s)
    pending_sums_[s] += values[s] * static_cast<double>(count);
  if (pending_count_ < stride_) return;
  const double n = static_cast<double>(pending_count_);
  strain_.push_back(pending_strain_ / n);
  for (std::size_t s = 0; s < series_count_; ++s) values_.push_back(pending_sums_[s] / n);
  pending_count_ = 0;
  pending_strain_ = 0;
  std::fill(pending_sums_.begin(), pending_sums_.end(), 0.0);
  if (strain_.size() >= kMaxStoredSamples) coarsen();
}

void SteadyStateMonitor::coarsen() {
  const std::size_t k = series_count_, pairs = strain_.size() / 2;
  for (std::size_t i = 0; i < pairs; ++i) {
    strain_[i] = 0.5 * (strain_[2 * i] + strain_[2 * i + 1]);
    for (std::size_t s = 0; s < k; ++s)
      values_[i * k + s] = 0.5 * (values_[2 * i * k + s] + values_[(2 * i + 1) * k + s]);
  }
  const bool odd = strain_.size() % 2 == 1;
  const double last_strain = strain_.back();
  std::vector<double> last(values_.end() - static_cast<std::ptrdiff_t>(k), values_.end());
  strain_.resize(pairs);
  values_.resize(pairs * k);
  const std::uint64_t old_stride = stride_;
  stride_ *= 2;
  if (odd) store(last_strain, last, old_stride);  // half of a new stored sample
}

std::size_t SteadyStateMonitor::index_at(double strain) const {
  return static_cast<std::size_t>(std::lower_bound(strain_.begin(), strain_.end(), strain) -
                                  strain_.begin());
}

std::span<const double> SteadyStateMonitor::column(std::size_t series, std::size_t from,
                                                   std::size_t to) {
  scratch_.resize(to - from);
  for (std::size_t i = from; i < to; ++i)
    scratch_[i - from] = values_[i * series_count_ + series];
  return scratch_;
}

double SteadyStateMonitor::sample_spacing(std::size_t from, std::size_t to) const {
  if (to < from + 2) return 0;
  return (strain_[to - 1] - strain_[from]) / static_cast<double>(to - from - 1);
}

void SteadyStateMonitor::reset(double strain) {
  if (!std::isfinite(strain)) throw std::invalid_argument("reset strain is not finite");
  SteadyStateMonitor fresh(config_);
  fresh.started_ = true;
  fresh.origin_ = strain;
  fresh.last_strain_ = strain;
  fresh.floor_strain_ = strain + config_.burn_in_strain;
  *this = std::move(fresh);
}

std::optional<double> SteadyStateMonitor::steady_since() const {
  if (!steady()) return std::nullopt;
  return steady_since_;
}

std::optional<double> SteadyStateMonitor::best_start() const {
  if (!has_best_start_) return std::nullopt;
  return best_start_;
}

bool SteadyStateMonitor::in_steady_part(double strain) const {
  return steady() && strain >= steady_since_;
}

std::vector<std::string> SteadyStateMonitor::drifting_series() const {
  std::vector<std::string> names;
  if (verdict_ != SteadyVerdict::transient) return names;
  for (std::size_t s = 0; s < status_.size(); ++s)
    if (!status_[s].enough || !status_[s].stationary) names.push_back(config_.series[s].name);
  if (names.empty() && last_change_) names.push_back(last_change_->series);
  return names;
}

void SteadyStateMonitor::close_block() {
  std::vector<double> mean(series_count_);
  for (std::size_t s = 0; s < series_count_; ++s)
    mean[s] = open_sums_[s] / static_cast<double>(open_count_);
  const std::uint64_t count = open_count_;
  const double first = open_first_strain_;
  open_count_ = 0;
  std::fill(open_sums_.begin(), open_sums_.end(), 0.0);
  ++blocks_seen_;
  if (steady())
    follow_steady_state(mean, count, first);
  else
    find_steady_start();
}

void SteadyStateMonitor::find_steady_start() {
  const std::size_t lo = index_at(floor_strain_), n = strain_.size();
  if (n < lo + kMinTail) return;  // verdict stays as it is (unknown at first)
  // Candidates on a fixed grid of strain from the floor (block_strain doubled until at most
  // kCandidates fit), so that a start found stays a candidate as the run goes on.
  const double last_start = strain_[n - kMinTail];
  double every = config_.block_strain;
  while ((last_start - floor_strain_) / every >= static_cast<double>(kCandidates)) every *= 2;
  std::vector<std::size_t> candidates;
  // A verdict rests on at least kOnsetBlocks blocks: shorter stretches of correlated data
  // look stationary and uncorrelated by chance (statistics.h).
  const double latest = std::min(last_start, last_strain_ - kOnsetBlocks * config_.block_strain);
  for (double c = floor_strain_; c <= latest; c += every) {
    const std::size_t t = index_at(c) - lo;
    if (candidates.empty() || t != candidates.back()) candidates.push_back(t);
  }
  if (candidates.empty()) return;  // not yet kOnsetBlocks since the floor
  std::size_t start = 0;
  for (std::size_t s = 0; s < series_count_; ++s) {
    const stats::WarmUp w = stats::detect_warm_up(column(s, lo, n), candidates, kMinTail,
                                                  config_.min_effective_samples);
    start = std::max(start, w.start);
  }
  // The first candidate from the warm-up's start on after which every series has enough
  // effective samples and no shift between the halves of what follows it.
  const double spacing = sample_spacing(lo + start, n);
  bool found = false;
  std::vector<SeriesStatus> first;
  for (const std::size_t t : candidates) {
    if (t < start) continue;
    const std::size_t from = lo + t;
    std::vector<SeriesStatus> status(series_count_);
    bool all = true;
    for (std::size_t s = 0; s < series_count_; ++s) {
      const std::span<const double> x = column(s, from, n);
      const std::size_t half = (n - from) / 2;
      const stats::Inefficiency e =
          stats::statistical_inefficiency(x, config_.min_effective_samples);
      const double mean1 = mean_of(x.first(half)), mean2 = mean_of(x.subspan(half));
      const double long_run = e.variance * e.g;
      const double se = std::sqrt(long_run * (1.0 / static_cast<double>(half) +
                                              1.0 / static_cast<double>(x.size() - half)));
      const double shift = mean2 - mean1;
      const double accepted = std::max(config_.series[s].relative_tolerance * std::abs(e.mean),
                                       kRoundingFloor * std::abs(e.mean));
      SeriesStatus& st = status[s];
      describe(st, e, strain_[from], spacing, config_.min_effective_samples);
      st.shift = se > 0 ? shift / se : 0.0;
      st.stationary = std::abs(shift) <= std::max(kOnsetShift * se, accepted);
      // A series that detects no changes holds the verdict back while the halves after the
      // start differ (a relaxation), and while it has too few effective samples, but only
      // for kSlowSeriesWindow strain: its slow variations belong to the steady flow, and
      // knowing its error can take hundreds of strain (the kinetic energy at I_g = 0.3:
      // docs/coverage.md, Slow modes). Over that window a relaxation shows in the halves.
      const bool long_enough = last_strain_ - strain_[from] >= kSlowSeriesWindow;
      all = all && st.stationary &&
            (st.enough || (!config_.series[s].detect_changes && long_enough));
    }
    if (first.empty()) first = status;
    if (all) {
      status_ = std::move(status);
      found = true;
      break;
    }
  }
  if (!found) status_ = std::move(first);
  has_best_start_ = true;
  best_start_ = status_[0].start_strain;
  if (!found) {
    verdict_ = SteadyVerdict::transient;
    return;
  }
  verdict_ = SteadyVerdict::steady;
  steady_since_ = best_start_;
  std::fill(armed_.begin(), armed_.end(), 0);
  std::fill(cusum_high_.begin(), cusum_high_.end(), 0.0);
  std::fill(cusum_low_.begin(), cusum_low_.end(), 0.0);
}

void SteadyStateMonitor::follow_steady_state(const std::vector<double>& block_mean,
                                             std::uint64_t block_count,
                                             double block_first_strain) {
  const std::size_t s0 = index_at(steady_since_), n = strain_.size();
  const double spacing = sample_spacing(s0, n);
  std::size_t worst = series_count_;
  double worst_excess = 1;
  for (std::size_t s = 0; s < series_count_; ++s) {
    SeriesStatus& st = status_[s];
    if (!config_.series[s].detect_changes) {
      st.cusum = 0;
      st.stationary = true;
      describe(st,
               stats::statistical_inefficiency(column(s, s0, n), config_.min_effective_samples),
               steady_since_, spacing, config_.min_effective_samples);
      continue;
    }
    // The steady part before this block is the reference. Its mean's error persists from
    // block to block, so it adds to the CUSUM's drift: with var_ref <= var_block / 64 it adds
    // at most 0.125 sd a block (against k = 0.5). Only then is a running excursion left out of
    // the reference, which would otherwise be pulled towards a new state and hide it.
    struct Reference {
      double mean = 0, var_block = 0, var_ref = 0;
      bool ok = false;
    };
    const auto reference = [&](double end) {
      Reference r;
      const std::size_t b0 = index_at(end);
      if (b0 < s0 + kMinTail) return r;
      // The noise is measured about the reference's least-squares line: a slow drift would
      // otherwise count as noise (it makes the samples look strongly correlated) and widen the
      // detector's standard deviation until it could never see that drift.
      const std::span<const double> x = column(s, s0, b0);
      const stats::Inefficiency ref =
          stats::statistical_inefficiency(detrended(x), config_.min_effective_samples);
      // The detector is armed once the reference knows its g to +-50% (statistics.h): with a
      // g underestimated by a short reference, the CUSUM alarmed on 3 of 100 stationary runs
      // of AR(1) noise with a correlation strain of 1 within 100 strain, 13 at 2.5. It stays
      // armed: a change entering the reference makes its g look uncertain again.
      if (ref.reliable) armed_[s] = 1;
      if (!armed_[s]) return r;
      // A short reference underestimates g (statistics.h), and by more than its Madras-Sokal
      // uncertainty r says (Geyer's cut comes early on a slow tail): g (1 + 4 r) is used,
      // which tends to g itself as the steady part grows. With g (1 + 2 r), 11 of 100
      // stationary runs with a correlation of 2.5 strain alarmed within 100 strain, 5 with
      // 4 r (EarlyAlarmsOnSlowlyCorrelatedNoiseAreBounded), for about two blocks more delay
      // to a step of 3 sd (bench/monitor_rates).
      const double g_bound = ref.g * (1 + 4 * ref.relative_uncertainty(b0 - s0));
      const double long_run = ref.variance * g_bound * static_cast<double>(stride_);  // a sample
      r.mean = mean_of(x);  // of the samples themselves, not of the residuals
      r.var_block = long_run / static_cast<double>(block_count);
      r.var_ref = ref.variance * g_bound / static_cast<double>(b0 - s0);
      r.ok = true;
      return r;
    };
    Reference ref = reference(block_first_strain);
    double excursion = block_first_strain;
    if (cusum_high_[s] > 0) excursion = std::min(excursion, excursion_high_[s]);
    if (cusum_low_[s] > 0) excursion = std::min(excursion, excursion_low_[s]);
    if (ref.ok && excursion < block_first_strain && ref.var_ref <= ref.var_block / 64) {
      const Reference before = reference(excursion);
      if (before.ok && before.var_ref <= before.var_block / 64) ref = before;
    }
    if (ref.ok) {
      const double sd = std::sqrt(ref.var_block + ref.var_ref);
      const double magnitude = std::max(std::abs(ref.mean), std::abs(block_mean[s]));
      if (sd > kRoundingFloor * magnitude) {
        const double z = (block_mean[s] - ref.mean) / sd;
        const double k = std::max(
            kAllowance, config_.series[s].relative_tolerance * std::abs(ref.mean) / sd);
        if (cusum_high_[s] == 0 && z - k > 0) excursion_high_[s] = block_first_strain;
        if (cusum_low_[s] == 0 && -z - k > 0) excursion_low_[s] = block_first_strain;
        cusum_high_[s] = std::max(0.0, cusum_high_[s] + z - k);
        cusum_low_[s] = std::max(0.0, cusum_low_[s] - z - k);
      }
    }
    st.cusum = std::max(cusum_high_[s], cusum_low_[s]);
    st.stationary = st.cusum <= threshold_;
    describe(st, stats::statistical_inefficiency(column(s, s0, n), config_.min_effective_samples),
             steady_since_, spacing, config_.min_effective_samples);
    if (st.cusum / threshold_ > worst_excess) worst = s, worst_excess = st.cusum / threshold_;
  }
  if (worst == series_count_) return;

  // A change: what follows its estimated start is a new state to detect.
  const double change =
      cusum_high_[worst] >= cusum_low_[worst] ? excursion_high_[worst] : excursion_low_[worst];
  last_change_ = SteadyChange{block_first_strain, change, config_.series[worst].name};
  ++changes_;
  floor_strain_ = change;
  verdict_ = SteadyVerdict::transient;
  has_best_start_ = false;
  std::fill(cusum_high_.begin(), cusum_high_.end(), 0.0);
  std::fill(cusum_low_.begin(), cusum_low_.end(), 0.0);
  find_steady_start();
}

// Both directions list the state once, in the same order (the configuration goes first and
// is read separately, since it sizes the vectors).
template <typename Monitor, typename Io>
void SteadyStateMonitor::fields(Monitor& m, Io&& io) {
  io(m.threshold_);
  io(m.started_), io(m.origin_), io(m.last_strain_);
  io(m.open_index_), io(m.open_count_), io(m.open_first_strain_), io(m.open_sums_);
  io.bounded(m.strain_, kMaxStoredSamples);
  io.bounded(m.values_, kMaxStoredSamples * m.series_count_);
  if constexpr (!std::is_const_v<Monitor>) {
    if (m.values_.size() != m.strain_.size() * m.series_count_)
      throw CheckpointError("steady-state checkpoint is corrupt (stored samples)");
  }
  io(m.stride_), io(m.pending_count_), io(m.pending_strain_), io(m.pending_sums_);
  io(m.blocks_seen_), io(m.verdict_), io(m.floor_strain_), io(m.steady_since_);
  io(m.has_best_start_), io(m.best_start_);
  bool tested = !m.status_.empty();
  io(tested);
  if constexpr (!std::is_const_v<Monitor>) m.status_.assign(tested ? m.series_count_ : 0, {});
  for (auto& st : m.status_)
    io(st.start_strain), io(st.mean), io(st.error), io(st.effective_samples),
        io(st.correlation_strain), io(st.shift), io(st.reliable), io(st.enough), io(st.stationary),
        io(st.cusum);
  io(m.cusum_high_), io(m.cusum_low_), io(m.excursion_high_), io(m.excursion_low_), io(m.armed_);
  bool changed = m.last_change_.has_value();
  io(changed);
  if constexpr (!std::is_const_v<Monitor>) {
    if (changed) m.last_change_.emplace();
  }
  if (changed)
    io(m.last_change_->alarm_strain), io(m.last_change_->change_strain), io(m.last_change_->series);
  io(m.changes_);
}

void SteadyStateMonitor::save(std::ostream& out) const {
  bytes::Writer payload;
  payload(config_.block_strain), payload(config_.burn_in_strain);
  payload(config_.min_effective_samples), payload(config_.false_alarm_rate);
  payload(static_cast<std::uint64_t>(config_.series.size()));
  for (const SteadySeriesDef& s : config_.series)
    payload(s.name), payload(s.relative_tolerance), payload(s.detect_changes);
  fields(*this, payload);

  bytes::Writer frame;
  frame.raw(std::string_view(kMagic, sizeof kMagic));
  frame(static_cast<std::uint32_t>(kFormatVersion));
  frame(static_cast<std::uint64_t>(payload.bytes().size()));
  frame.raw(payload.bytes());
  frame(bytes::checksum(payload.bytes()));
  out.write(frame.bytes().data(), static_cast<std::streamsize>(frame.bytes().size()));
  if (!out) throw CheckpointError("could not write steady-state checkpoint");
}

SteadyStateMonitor SteadyStateMonitor::load(std::istream& in) {
  char magic[sizeof kMagic];
  if (!in.read(magic, sizeof magic)) throw CheckpointError("steady-state checkpoint is truncated");
  if (std::memcmp(magic, kMagic, sizeof kMagic) != 0)
    throw CheckpointError("not a steady-state checkpoint (bad magic)");
  bytes::Reader head(bytes::StreamSource(in), "steady-state checkpoint");
  std::uint32_t version = 0;
  std::uint64_t size = 0;
  head(version), head(size);
  if (version != kFormatVersion && version != 3)
    throw CheckpointError("steady-state checkpoint format version " + std::to_string(version) +
                          " is not supported (this build reads version " +
                          std::to_string(kFormatVersion) + ")");
  if (size > kMaxPayload) throw CheckpointError("steady-state checkpoint is corrupt (size)");
  std::string payload(static_cast<std::size_t>(size), '\0');
  if (!in.read(payload.data(), static_cast<std::streamsize>(size)))
    throw CheckpointError("steady-state checkpoint is truncated");
  std::uint64_t checksum = 0;
  head(checksum);
  if (checksum != bytes::checksum(payload))
    throw CheckpointError("steady-state checkpoint is corrupt (checksum mismatch)");

  // Vectors were sized from the configuration before the state is read: a length that
  // differs means the state does not belong to that configuration.
  bytes::Reader r(bytes::StringSource(payload), "steady-state checkpoint", /*fixed_vectors=*/true);
  SteadyStateConfig config;
  r(config.block_strain), r(config.burn_in_strain);
  r(config.min_effective_samples), r(config.false_alarm_rate);
  std::uint64_t series = 0;
  r(series);
  if (series > payload.size()) throw CheckpointError("steady-state checkpoint is truncated");
  config.series.resize(series);
  for (SteadySeriesDef& s : config.series) {
    r(s.name), r(s.relative_tolerance);
    if (version >= 4) r(s.detect_changes);
  }
  std::optional<SteadyStateMonitor> monitor;
  try {
    monitor.emplace(std::move(config));
  } catch (const std::invalid_argument& e) {
    throw CheckpointError(std::string("steady-state checkpoint has a bad configuration: ") +
                          e.what());
  }
  fields(*monitor, r);
  if (monitor->verdict_ > SteadyVerdict::steady)
    throw CheckpointError("steady-state checkpoint has an unknown verdict");
  if (!r.at_end()) throw CheckpointError("steady-state checkpoint has trailing bytes");
  return std::move(*monitor);
}

}  // namespace shearcell
