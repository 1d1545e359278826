// How the CLI shows runs to people: the table of `list` and `get`, numbers with their error
// bars, the result of a finished run, durations and text sparklines. Reads the run resource
// (proto/run.schema.json) and state/v1 bodies as JSON, tolerating absent or null values
// (they print as "-"), since a PENDING run has no observables yet.
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

namespace shearcell::client {

/// The number at a dotted path ("status.strain"), or nullopt when absent, null or not a number.
std::optional<double> number_at(const nlohmann::json& document, const std::string& path);
/// The string at a dotted path, or "" when absent or not a string.
std::string string_at(const nlohmann::json& document, const std::string& path);

/// Whether the terminal's locale is UTF-8 (then "±" and block sparklines, else "+-" and ASCII).
bool utf8_terminal();

/// "0.3802 ± 0.0041": the error to two significant digits and the value to the same decimal
/// place; the value alone ("%.4g") without an error; "-" without a value.
std::string with_error(std::optional<double> value, std::optional<double> error);
/// "%.4g", or "-".
std::string number_text(std::optional<double> value, const char* format = "%.4g");
/// An observable {value, dispersion, error} at `path` inside `observables`.
std::string observable_text(const nlohmann::json& observables, const std::string& path);

/// "45s", "3m07s", "2h05m"; "-" for a negative or non-finite duration.
std::string duration_text(double seconds);

/// The last `width` values as a sparkline (" ▁▂▃▄▅▆▇█" or " .:-=+*#" without UTF-8), scaled to
/// their own range; "" when empty.
std::string sparkline(const std::vector<double>& values, std::size_t width, bool unicode);

/// The SteadyState condition of a status object ({type, status, since_strain, reason, ...}), or
/// null.
nlohmann::json steady_condition(const nlohmann::json& status);
/// "2.50" (True: the strain where the steady part began), "transient" (False), "-" (Unknown).
std::string steady_since_text(const nlohmann::json& status);
/// "target errors: friction 0.0061 / 0.005, ...; about 7.3 strain to go", from a run status's
/// statistics.precision; empty without run.target_error.
std::string precision_text(const nlohmann::json& status);

/// Whether a control document drives the moving wall by its stress (stress_ratio, shear_stress
/// or an S/P protocol) rather than by a velocity.
bool stress_controlled(const nlohmann::json& control);
/// The Flowing / Jammed condition of the moving wall (DAEMON.md, Conditions): "Flowing (I_w
/// 0.012)", "Jammed (I_w 3.1e-07, creep 2e-07)" or "unknown (WindowFilling)"; from `sample`
/// (an obs/v1 body or page row: flow, wall_inertial_number) when it knows the condition, else
/// from the status's Flowing condition and statistics.flow; "-" with neither.
std::string flow_text(const nlohmann::json& status, const nlohmann::json& sample);
/// The S/P protocol: status.statistics.protocol (summary.json's, with mu_start and mu_stop once
/// measured) or, before the status has one, the control's: "ramp 0.1 → 0.3 at 0.01 per
/// sqrt(m/P), hold 0.5: mu_start 0.22 (± 0.0025), mu_stop -" (" (ended)" once over);
/// "" without a protocol. ASCII "->" and "+-" without `unicode`.
std::string protocol_text(const nlohmann::json& status, const nlohmann::json& control,
                          bool unicode);

/// Left-aligned columns separated by two spaces, the header first (kubectl's style).
std::string render_table(const std::vector<std::string>& header,
                         const std::vector<std::vector<std::string>>& rows);

/// The columns of `list` and `get`: ID STATE STRAIN STEPS/S I MU* NU STEADY-SINCE, and with
/// `wide` NAME PHASE GEN LABELS CREATED too.
std::vector<std::string> run_table_header(bool wide);
std::vector<std::string> run_table_row(const nlohmann::json& run, bool wide);

/// The result of a run for people (submit --wait, the end of watch): its state, strain and
/// steps, why it stopped or failed, the steady-state verdict and the bulk observables with
/// their error bars (I, mu*, nu), H and the walls.
std::string run_result_text(const nlohmann::json& run);

}  // namespace shearcell::client

namespace shearcell::client {

/// The time left to reach a target strain, from the strain rate seen since the first shear
/// observation (wall clock).
class EtaEstimator {
 public:
  /// Feeds the strain at wall time `now_seconds` (any monotonic clock), while shearing.
  void observe(double strain, double now_seconds);
  /// Seconds to `target`, or nullopt before two observations with progress.
  std::optional<double> seconds_to(double target) const;

 private:
  std::optional<double> first_strain_, first_time_;
  double last_strain_ = 0, last_time_ = 0;
};

/// Where a shearing run stands against its end: run.shear_strain or, with run.max_time > 0,
/// that shear time (sqrt(m/P) since shearing began), whichever is reached first. Under stress
/// control a jammed wall shears no strain while its time goes on.
struct RunProgress {
  double strain = 0;
  std::optional<double> target_strain;  ///< run.shear_strain, when > 0
  std::optional<double> time;           ///< shear time (status.statistics.shear_time)
  std::optional<double> max_time;       ///< run.max_time, when > 0

  /// From a run resource's spec (targets) and a status (strain, statistics.shear_time);
  /// `sampled_strain`, an obs/v1 sample's, when it is ahead of the status.
  static RunProgress of(const nlohmann::json& run, const nlohmann::json& status,
                        std::optional<double> sampled_strain = std::nullopt);
  bool timed() const { return time && max_time; }
  /// Of the way to the first end, in [0, 1]; 0 without a target.
  double fraction() const;
  /// "strain 1.23 / 40, time 250 / 300" (the time part when timed; "strain 1.23" alone
  /// without a target).
  std::string text() const;
};

/// The wall seconds to a run's first end (RunProgress), from the rates of its strain and
/// shear time seen so far.
class RunEta {
 public:
  void observe(const RunProgress& p, double now_seconds);
  std::optional<double> seconds_left(const RunProgress& p) const;
  /// Seconds to reach `strain` (for the strain a target error still needs).
  std::optional<double> seconds_to_strain(double strain) const { return strain_.seconds_to(strain); }

 private:
  EtaEstimator strain_, time_;
};

}  // namespace shearcell::client
