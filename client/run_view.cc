#include "run_view.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

namespace shearcell::client {

using nlohmann::json;

namespace {

const json* find_path(const json& document, const std::string& path) {
  const json* at = &document;
  std::size_t start = 0;
  while (start <= path.size()) {
    const std::size_t dot = path.find('.', start);
    const std::string key =
        path.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    if (!at->is_object() || !at->contains(key)) return nullptr;
    at = &(*at)[key];
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  return at;
}

std::string format(const char* fmt, double value) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, value);
  return buf;
}

/// Display width of a UTF-8 string (code points; the CLI prints no wide characters).
std::size_t display_width(const std::string& s) {
  std::size_t n = 0;
  for (const unsigned char c : s) n += (c & 0xC0) != 0x80;
  return n;
}

}  // namespace

std::optional<double> number_at(const json& document, const std::string& path) {
  const json* at = find_path(document, path);
  if (!at || !at->is_number()) return std::nullopt;
  const double v = at->get<double>();
  if (!std::isfinite(v)) return std::nullopt;
  return v;
}

std::string string_at(const json& document, const std::string& path) {
  const json* at = find_path(document, path);
  return at && at->is_string() ? at->get<std::string>() : std::string();
}

bool utf8_terminal() {
  for (const char* name : {"LC_ALL", "LC_CTYPE", "LANG"}) {
    const char* value = std::getenv(name);
    if (value && *value) {
      std::string v(value);
      for (char& c : v) c = static_cast<char>(std::tolower(c));
      return v.find("utf-8") != std::string::npos || v.find("utf8") != std::string::npos;
    }
  }
  return false;
}

std::string with_error(std::optional<double> value, std::optional<double> error) {
  if (!value) return "-";
  // No error: too few effectively independent samples to estimate one (null in JSON).
  if (!error) return format("%.4g", *value) + (utf8_terminal() ? " ± ?" : " +- ?");
  if (!(*error > 0)) return format("%.4g", *value);
  const int decimals = std::clamp(1 - static_cast<int>(std::floor(std::log10(*error))), 0, 9);
  char buf[96];
  std::snprintf(buf, sizeof buf, "%.*f %s %.*f", decimals, *value, utf8_terminal() ? "±" : "+-",
                decimals, *error);
  return buf;
}

std::string number_text(std::optional<double> value, const char* fmt) {
  return value ? format(fmt, *value) : std::string("-");
}

std::string observable_text(const json& observables, const std::string& path) {
  return with_error(number_at(observables, path + ".value"),
                    number_at(observables, path + ".error"));
}

std::string duration_text(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "-";
  const long s = std::lround(seconds);
  char buf[32];
  if (s < 60) {
    std::snprintf(buf, sizeof buf, "%lds", s);
  } else if (s < 3600) {
    std::snprintf(buf, sizeof buf, "%ldm%02lds", s / 60, s % 60);
  } else {
    std::snprintf(buf, sizeof buf, "%ldh%02ldm", s / 3600, (s % 3600) / 60);
  }
  return buf;
}

std::string sparkline(const std::vector<double>& values, std::size_t width, bool unicode) {
  static const char* const kBlocks[] = {"▁", "▂", "▃", "▄", "▅", "▆", "▇", "█"};
  static const char kAscii[] = "_.-:=+*#";
  const std::size_t n = std::min(values.size(), width);
  if (n == 0) return "";
  const auto first = values.end() - static_cast<std::ptrdiff_t>(n);
  double lo = INFINITY, hi = -INFINITY;
  for (auto it = first; it != values.end(); ++it) {
    if (!std::isfinite(*it)) continue;
    lo = std::min(lo, *it);
    hi = std::max(hi, *it);
  }
  std::string out;
  for (auto it = first; it != values.end(); ++it) {
    if (!std::isfinite(*it)) {
      out += ' ';
      continue;
    }
    const int level =
        hi > lo ? std::clamp(static_cast<int>((*it - lo) / (hi - lo) * 7.999), 0, 7) : 3;
    if (unicode) {
      out += kBlocks[level];
    } else {
      out += kAscii[level];
    }
  }
  return out;
}

json steady_condition(const json& status) {
  if (!status.is_object() || !status.contains("conditions") || !status["conditions"].is_array()) {
    return nullptr;
  }
  for (const json& c : status["conditions"]) {
    if (c.is_object() && c.value("type", "") == "SteadyState") return c;
  }
  return nullptr;
}

std::string steady_since_text(const json& status) {
  const json c = steady_condition(status);
  if (c.is_null()) return "-";
  const std::string s = c.value("status", "Unknown");
  if (s == "True") return number_text(number_at(c, "since_strain"), "%.2f");
  if (s == "False") return "transient";
  return "-";
}

std::string render_table(const std::vector<std::string>& header,
                         const std::vector<std::vector<std::string>>& rows) {
  std::vector<std::size_t> widths(header.size(), 0);
  for (std::size_t k = 0; k < header.size(); ++k) widths[k] = display_width(header[k]);
  for (const auto& row : rows) {
    for (std::size_t k = 0; k < row.size() && k < widths.size(); ++k) {
      widths[k] = std::max(widths[k], display_width(row[k]));
    }
  }
  std::string out;
  const auto line = [&](const std::vector<std::string>& cells) {
    std::string text;
    for (std::size_t k = 0; k < cells.size(); ++k) {
      text += cells[k];
      if (k + 1 < cells.size()) text += std::string(widths[k] - display_width(cells[k]) + 2, ' ');
    }
    out += text + "\n";
  };
  line(header);
  for (const auto& row : rows) line(row);
  return out;
}

std::vector<std::string> run_table_header(bool wide) {
  std::vector<std::string> h = {"ID", "STATE", "STRAIN", "STEPS/S",
                                "I",  "MU*",   "NU",     "STEADY SINCE"};
  if (wide) h.insert(h.end(), {"NAME", "PHASE", "GEN", "LABELS", "CREATED"});
  return h;
}

std::vector<std::string> run_table_row(const json& run, bool wide) {
  const json& status = run.contains("status") ? run["status"] : json();
  const json& obs =
      status.is_object() && status.contains("observables") ? status["observables"] : json();
  std::string strain = number_text(number_at(status, "strain"), "%.2f");
  if (const auto target = number_at(run, "spec.scene.run.shear_strain")) {
    strain += "/" + format("%g", *target);
  }
  std::vector<std::string> row = {
      string_at(run, "metadata.id"),
      string_at(run, "status.state"),
      strain,
      number_at(status, "steps_per_second").value_or(0) > 0
          ? number_text(number_at(status, "steps_per_second"), "%.0f")
          : "-",
      observable_text(obs, "bulk.inertial_number"),
      observable_text(obs, "bulk.friction"),
      observable_text(obs, "bulk.solid_fraction"),
      steady_since_text(status),
  };
  if (wide) {
    std::string labels;
    if (run.contains("metadata") && run["metadata"].contains("labels") &&
        run["metadata"]["labels"].is_object()) {
      for (const auto& [k, v] : run["metadata"]["labels"].items()) {
        labels += (labels.empty() ? "" : ",") + k + "=" +
                  (v.is_string() ? v.get<std::string>() : v.dump());
      }
    }
    const auto generation = number_at(run, "metadata.generation");
    row.insert(row.end(),
               {string_at(run, "spec.scene.name").empty() ? "-" : string_at(run, "spec.scene.name"),
                string_at(run, "status.phase"), generation ? format("%.0f", *generation) : "-",
                labels.empty() ? "-" : labels, string_at(run, "metadata.create_time")});
  }
  for (std::string& cell : row) {
    if (cell.empty()) cell = "-";
  }
  return row;
}

bool stress_controlled(const json& control) {
  return number_at(control, "stress_ratio") || number_at(control, "shear_stress") ||
         (control.is_object() && control.contains("protocol") && control["protocol"].is_object());
}

std::string flow_text(const json& status, const json& sample) {
  const std::string flow = string_at(sample, "flow");
  if (flow == "flowing" || flow == "jammed") {
    std::string text = flow == "flowing" ? "Flowing" : "Jammed";
    text += " (I_w " + number_text(number_at(sample, "wall_inertial_number"), "%.3g");
    const auto creep = number_at(status, "statistics.flow.creep_inertial_number");
    if (flow == "jammed" && creep) text += ", creep " + number_text(creep, "%.2g");
    return text + ")";
  }
  const json* conditions = status.is_object() ? find_path(status, "conditions") : nullptr;
  if (!conditions || !conditions->is_array()) return "-";
  for (const json& c : *conditions) {
    if (!c.is_object() || c.value("type", "") != "Flowing") continue;
    const std::string s = c.value("status", "Unknown");
    if (s == "Unknown") return "unknown (" + c.value("reason", std::string("-")) + ")";
    std::string text = s == "True" ? "Flowing" : "Jammed";
    const auto wall_inertial = number_at(status, "statistics.flow.wall_inertial_number");
    if (wall_inertial) text += " (I_w " + number_text(wall_inertial, "%.3g") + ")";
    return text;
  }
  return "-";
}

std::string protocol_text(const json& status, const json& control, bool unicode) {
  const json* block = find_path(status, "statistics.protocol");
  const bool measured = block && block->is_object();
  if (!measured) block = find_path(control, "protocol");
  if (!block || !block->is_object()) return "";
  const json& p = *block;
  const std::string kind = p.value("kind", std::string("?"));
  std::string text = kind + " " + number_text(number_at(p, "from"), "%g") +
                     (unicode ? " → " : " -> ") + number_text(number_at(p, "to"), "%g");
  if (kind == "ramp") text += " at " + number_text(number_at(p, "rate"), "%g") + " per sqrt(m/P)";
  if (const auto hold = number_at(p, "hold"); hold && *hold > 0)
    text += ", hold " + number_text(hold, "%g");
  if (measured && p.contains("active") && p["active"].is_boolean() && !p["active"].get<bool>())
    text += " (ended)";
  if (!measured) return text;
  const auto resolution = number_at(p, "resolution");
  const auto threshold = [&](const char* key) {
    const auto value = number_at(p, key);
    if (!value) return std::string("-");
    std::string t = number_text(value, "%.4g");
    if (resolution) t += std::string(unicode ? " (± " : " (+- ") + number_text(resolution, "%.2g") + ")";
    return t;
  };
  return text + ": mu_start " + threshold("mu_start") + ", mu_stop " + threshold("mu_stop");
}

std::string precision_text(const json& status) {
  const json* precision = nullptr;
  if (status.is_object() && status.contains("statistics") && status["statistics"].is_object() &&
      status["statistics"].contains("precision"))
    precision = &status["statistics"]["precision"];
  if (!precision || !precision->is_object()) return "";
  const json targets = precision->value("targets", json::object());
  if (!targets.is_object() || targets.empty()) return "";
  std::string line = "target errors:";
  for (const auto& [name, t] : targets.items()) {
    line += " " + name + " " + number_text(number_at(t, "error"), "%.2g") + " / " +
            number_text(number_at(t, "target"), "%.2g") +
            (t.value("reached", false) ? " (reached)" : "") + ",";
  }
  line.pop_back();
  if (precision->value("reached", false)) {
    line += "; all reached";
  } else if (const auto needed = number_at(*precision, "strain_needed")) {
    line += "; about " + number_text(needed, "%.1f") + " strain to go";
  } else {
    line += "; strain to go not yet estimable (not steady, or errors not yet estimable)";
  }
  return line;
}

std::string run_result_text(const json& run) {
  const json& status = run.contains("status") ? run["status"] : json();
  std::ostringstream out;
  const std::string name = string_at(run, "spec.scene.name");
  out << string_at(run, "metadata.id") << (name.empty() ? "" : " (" + name + ")") << ": "
      << string_at(run, "status.state") << " at strain "
      << number_text(number_at(status, "strain"), "%.3f");
  if (const auto target = number_at(run, "spec.scene.run.shear_strain")) {
    out << " of " << format("%g", *target);
  }
  out << ", step " << number_text(number_at(status, "step"), "%.0f");
  if (const auto rate = number_at(status, "steps_per_second"); rate && *rate > 0) {
    out << " (" << format("%.0f", *rate) << " steps/s)";
  }
  out << "\n";
  if (!string_at(status, "error").empty()) out << "  error: " << string_at(status, "error") << "\n";

  const json steady = steady_condition(status);
  if (!steady.is_null()) {
    const std::string s = steady.value("status", "Unknown");
    out << "  steady state: ";
    if (s == "True") {
      out << "steady since strain " << number_text(number_at(steady, "since_strain"), "%.2f");
    } else {
      out << (s == "False" ? "transient" : "unknown");
      const std::string reason = steady.value("reason", "");
      const std::string message = steady.value("message", "");
      if (!reason.empty() || !message.empty()) {
        out << " (" << reason << (message.empty() ? "" : (reason.empty() ? "" : ": ") + message)
            << ")";
      }
    }
    out << "\n";
  }
  if (const std::string line = precision_text(status); !line.empty()) out << "  " << line << "\n";
  // Under stress control: the wall's condition, the S/P applied and the thresholds measured.
  const json* control = find_path(run, "spec.control");
  if (control && stress_controlled(*control)) {
    out << "  flow: " << flow_text(status, json()) << ", shear time "
        << number_text(number_at(status, "statistics.shear_time"), "%.0f");
    if (const auto max_time = number_at(run, "spec.scene.run.max_time"); max_time && *max_time > 0)
      out << " of " << format("%g", *max_time);
    out << "\n";
    if (const std::string p = protocol_text(status, *control, false); !p.empty())
      out << "  protocol: " << p << "\n";
  }

  const json& obs =
      status.is_object() && status.contains("observables") ? status["observables"] : json();
  if (!obs.is_object()) {
    out << "  no observables yet\n";
    return out.str();
  }
  out << "  averaged over strain " << number_text(number_at(obs, "from_strain"), "%.2f") << "-"
      << number_text(number_at(obs, "to_strain"), "%.2f") << " ("
      << number_text(number_at(obs, "samples"), "%.0f") << " samples"
      << (string_at(obs, "averaged_over").empty() ? "" : ", " + string_at(obs, "averaged_over"))
      << ")\n";
  if (obs.contains("bulk") && obs["bulk"].is_object()) {
    out << "  bulk: I = " << observable_text(obs, "bulk.inertial_number")
        << ", mu* = " << observable_text(obs, "bulk.friction")
        << ", nu = " << observable_text(obs, "bulk.solid_fraction") << "\n";
  } else {
    out << "  bulk: not measured (observables.profiles off)\n";
  }
  out << "  H = " << observable_text(obs, "height")
      << " d, P_w = " << observable_text(obs, "wall.pressure")
      << ", mu*_w = " << observable_text(obs, "wall.friction") << "\n";
  if (obs.contains("network") && obs["network"].is_object()) {
    out << "  network: Z = " << observable_text(obs, "network.coordination")
        << ", M = " << observable_text(obs, "network.mobilization")
        << ", fabric mu* = " << observable_text(obs, "network.fabric_friction") << "\n";
  }
  return out.str();
}

}  // namespace shearcell::client

namespace shearcell::client {

void EtaEstimator::observe(double strain, double now_seconds) {
  if (!first_strain_ || strain < last_strain_) {  // a restart of the statistics or the run
    first_strain_ = strain;
    first_time_ = now_seconds;
  }
  last_strain_ = strain;
  last_time_ = now_seconds;
}

std::optional<double> EtaEstimator::seconds_to(double target) const {
  if (!first_strain_ || last_time_ - *first_time_ < 0.2 || last_strain_ <= *first_strain_) {
    return std::nullopt;
  }
  const double rate = (last_strain_ - *first_strain_) / (last_time_ - *first_time_);
  return std::max(0.0, (target - last_strain_) / rate);
}

RunProgress RunProgress::of(const json& run, const json& status,
                            std::optional<double> sampled_strain) {
  RunProgress p;
  p.strain = number_at(status, "strain").value_or(0);
  if (sampled_strain && *sampled_strain > p.strain) p.strain = *sampled_strain;
  const auto positive = [](std::optional<double> v) { return v && *v > 0 ? v : std::nullopt; };
  p.target_strain = positive(number_at(run, "spec.scene.run.shear_strain"));
  p.max_time = positive(number_at(run, "spec.scene.run.max_time"));
  p.time = number_at(status, "statistics.shear_time");
  return p;
}

double RunProgress::fraction() const {
  double f = target_strain ? strain / *target_strain : 0.0;
  if (timed()) f = std::max(f, *time / *max_time);
  return std::clamp(f, 0.0, 1.0);
}

std::string RunProgress::text() const {
  std::string t = "strain " + format("%.2f", strain);
  if (target_strain) t += " / " + format("%g", *target_strain);
  if (timed()) t += ", time " + format("%.0f", *time) + " / " + format("%g", *max_time);
  return t;
}

void RunEta::observe(const RunProgress& p, double now_seconds) {
  strain_.observe(p.strain, now_seconds);
  if (p.time) time_.observe(*p.time, now_seconds);
}

std::optional<double> RunEta::seconds_left(const RunProgress& p) const {
  std::optional<double> left;
  if (p.target_strain) left = strain_.seconds_to(*p.target_strain);
  if (p.timed())
    if (const auto by_time = time_.seconds_to(*p.max_time); by_time && (!left || *by_time < *left))
      left = by_time;
  return left;
}

}  // namespace shearcell::client
