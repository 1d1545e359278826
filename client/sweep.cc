// `shearcell sweep SWEEP.json`: a grid of scenes run on the daemon, tabulated.
//
//   {"name": "ig-scan",                          the sweep id: label sweep=<name>
//    "base": "../examples/standard.json",        a scene file (relative to the sweep file) or
//                                                a scene object
//    "set": {"run.shear_strain": 10},            optional: overrides for every point
//    "grid": {"control.inertial_number": [0.01, 0.02, 0.05, 0.1]},   key path -> values; the
//                                                points are the Cartesian product, in order
//    "labels": {"project": "rheology"},          optional: more labels on every run
//    "replicas": 4}                              optional: each point run with 4 seeds (the
//                                                base's seed and the next ones), combined
//
// Each point is submitted with the labels sweep=<name>, sweep-index=<i> and, where the value
// makes a valid label, one per grid key, and with a request id derived from the sweep's
// name, the index and the point's scene: running the same sweep again (after Ctrl-C, or to
// collect the table later) finds the runs already submitted instead of starting them anew.
// Progress is one line per run. When every run has ended, OUT/results.csv and
// OUT/results.md hold the bulk observables against the swept values, and, when the inertial
// number was swept, the fits of the paper's friction law mu* = mu_min + b I and dilatancy
// law nu = nu_max - a I (Sec. V; weighted least squares on the measured I, the errors
// floored at 0.002 as validation/analyze.py does, covariance scaled by chi2/dof).
//
// Replicas: a run's own error cannot include a fluctuation slower than the run can show
// (core/statistics.h, docs/coverage.md), and it says nothing of the sample-to-sample scatter
// of a finite cell. With "replicas": k every point is run with k seeds (a last grid axis,
// `seed`), and results.md and replicas.csv combine them: the mean of the replicas, its
// error s / sqrt(k) (k - 1 degrees of freedom), and how their scatter compares with the
// errors they printed (chi2 p-value; below 0.01, their single-run errors are too small).
// The fits then use the combined values.
//
// Headless, without a daemon (a Slurm job array): `--emit-slurm-array DIR` writes
// DIR/sweep.sbatch, whose task K runs `shearcell simulate SWEEP --index K --out
// DIR/points/KKK` (the point's scene and the outputs of an offline simulate, plus point.json:
// which point of which sweep); `--collect DIR` reads each DIR/points/KKK/summary.json and
// writes the same tables and fits from them (write_results, the one home of both).
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <thread>

#include "cli_output.h"
#include "daemon_commands.h"
#include "interrupt.h"
#include "output_writers.h"
#include "run_view.h"
#include "simulate.h"
#include "shearcell/session/resource_estimate.h"
#include "shearcell/core/statistics.h"
#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/run.h"
#include "shearcell/proto/scene.h"

namespace shearcell::client {

namespace {

using nlohmann::json;
using nlohmann::ordered_json;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr double kErrorFloor = 0.002;  // as validation/analyze.py's FLOOR for mu* and nu

struct Point {
  std::size_t index = 0;
  std::vector<std::pair<std::string, json>> values;  // grid key -> value, in grid order
  json scene;
  std::string request_id, id;
  json run;  // the latest resource
};

struct Sweep {
  std::string name;
  std::vector<std::string> keys;
  std::map<std::string, std::string> labels;  ///< on every run (sweep=<name> among them)
  std::vector<Point> points;
  std::size_t replicas = 0;  ///< seeds per point; 0: none (the grid's last key is "seed" else)
};

std::string read_text_file(const fs::path& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::string value_text(const json& v) { return v.is_string() ? v.get<std::string>() : v.dump(); }

bool valid_label_value(const std::string& v) {
  if (v.size() > 63) return false;
  for (const char c : v) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '_' && c != '.' && c != '-') {
      return false;
    }
  }
  return true;
}

/// FNV-1a of the point's scene: the request id changes when the scene does.
std::string scene_hash(const json& scene) {
  std::uint64_t h = 1469598103934665603ULL;
  for (const char c : scene.dump()) {
    h ^= static_cast<unsigned char>(c);
    h *= 1099511628211ULL;
  }
  char buf[20];
  std::snprintf(buf, sizeof buf, "%012llx", static_cast<unsigned long long>(h & 0xffffffffffffULL));
  return buf;
}

Sweep load_sweep(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw CommandError(kExitIo, "cannot read sweep " + path);
  ordered_json doc;
  try {
    std::ostringstream text;
    text << in.rdbuf();
    doc = proto::parse_ordered_json_text(text.str());
  } catch (const proto::JsonTextError& e) {
    throw CommandError(kExitBadArguments, "sweep " + path + ": " + e.what());
  }
  const auto fail = [&](const std::string& what) {
    throw CommandError(kExitBadArguments, "sweep " + path + ": " + what);
  };
  if (!doc.is_object()) fail("expected a JSON object");
  for (const auto& [key, value] : doc.items()) {
    if (key != "name" && key != "base" && key != "set" && key != "grid" && key != "labels" &&
        key != "replicas") {
      fail(key + ": unknown key; known keys: name, base, set, grid, labels, replicas");
    }
  }
  Sweep sweep;
  if (!doc.contains("name") || !doc["name"].is_string()) fail("name: required, a string");
  sweep.name = doc["name"];
  if (sweep.name.empty() || !valid_label_value(sweep.name) || sweep.name.size() > 40) {
    fail("name: 1 to 40 characters of [A-Za-z0-9_.-], got \"" + sweep.name + "\"");
  }

  json base;
  if (!doc.contains("base")) fail("base: required, a scene file or a scene object");
  if (doc["base"].is_string()) {
    fs::path file = doc["base"].get<std::string>();
    if (file.is_relative()) file = fs::path(path).parent_path() / file;
    std::ifstream scene_in(file);
    if (!scene_in) fail("base: cannot read " + file.string());
    try {
      std::ostringstream text;
      text << scene_in.rdbuf();
      base = proto::parse_json_text(text.str());
    } catch (const proto::JsonTextError& e) {
      fail("base: " + file.string() + ": " + e.what());
    }
  } else if (doc["base"].is_object()) {
    base = json::parse(doc["base"].dump());
  } else {
    fail("base: expected a scene file name or a scene object");
  }
  if (doc.contains("set")) {
    if (!doc["set"].is_object()) fail("set: expected an object of key paths and values");
    for (const auto& [key, value] : doc["set"].items()) {
      set_at_path(base, key, json::parse(value.dump()));
    }
  }

  std::map<std::string, std::string>& labels = sweep.labels;
  if (doc.contains("labels")) {
    if (!doc["labels"].is_object()) fail("labels: expected an object of strings");
    for (const auto& [key, value] : doc["labels"].items()) {
      if (!value.is_string()) fail("labels." + key + ": expected a string");
      labels[key] = value.get<std::string>();
    }
  }
  labels["sweep"] = sweep.name;

  if (!doc.contains("grid") || !doc["grid"].is_object() || doc["grid"].empty()) {
    fail("grid: required, an object of key paths and arrays of values");
  }
  std::vector<std::vector<json>> axes;
  for (const auto& [key, values] : doc["grid"].items()) {
    if (!values.is_array() || values.empty()) fail("grid." + key + ": expected a non-empty array");
    sweep.keys.push_back(key);
    std::vector<json> axis;
    for (const auto& v : values) axis.push_back(json::parse(v.dump()));
    axes.push_back(std::move(axis));
  }
  if (doc.contains("replicas")) {
    const json& r = doc["replicas"];
    if (!r.is_number_integer() || r.get<std::int64_t>() < 2 || r.get<std::int64_t>() > 100) {
      fail("replicas: an integer from 2 to 100 (seeds per point), got " + r.dump());
    }
    if (doc["grid"].contains("seed")) {
      fail("replicas and grid.seed exclude each other: replicas sweeps the seed itself");
    }
    if (base.contains("seed") && !base["seed"].is_number_unsigned()) {
      fail("base: seed must be an unsigned integer (the replicas take it and the next ones)");
    }
    sweep.replicas = r.get<std::size_t>();
    const std::uint64_t first = base.value("seed", std::uint64_t{1});
    if (first > std::numeric_limits<std::uint64_t>::max() - sweep.replicas) {
      fail("replicas: the base's seed " + std::to_string(first) + " leaves no room for " +
           std::to_string(sweep.replicas) + " seeds");
    }
    sweep.keys.push_back("seed");
    std::vector<json> seeds;
    for (std::size_t k = 0; k < sweep.replicas; ++k) seeds.push_back(first + k);
    axes.push_back(std::move(seeds));
  }
  std::size_t total = 1;
  for (const auto& axis : axes) total *= axis.size();
  if (total > 1000) fail("grid: " + std::to_string(total) + " points; at most 1000");

  for (std::size_t i = 0; i < total; ++i) {
    Point p;
    p.index = i;
    p.scene = base;
    std::size_t rest = i;
    for (std::size_t k = axes.size(); k-- > 0;) {  // the last key varies fastest
      const json& v = axes[k][rest % axes[k].size()];
      rest /= axes[k].size();
      p.values.insert(p.values.begin(), {sweep.keys[k], v});
    }
    for (const auto& [key, v] : p.values) {
      set_at_path(p.scene, key, v);
      // The drives of the wall (wall_velocity, inertial_number, shear_stress, stress_ratio)
      // exclude each other: the swept one wins.
      static const char* const kDrives[] = {"wall_velocity", "inertial_number", "shear_stress",
                                            "stress_ratio"};
      for (const char* drive : kDrives) {
        if (key != std::string("control.") + drive) continue;
        for (const char* other : kDrives)
          if (other != drive && p.scene["control"].contains(other)) p.scene["control"].erase(other);
      }
    }
    const std::string base_name = base.value("name", sweep.name);
    p.scene["name"] = base_name + "-" + std::to_string(i);
    try {
      (void)proto::parse_scene(p.scene);
    } catch (const proto::SceneError& e) {
      std::string where;
      for (const auto& [key, v] : p.values)
        where += (where.empty() ? "" : ", ") + key + "=" + value_text(v);
      fail("point " + std::to_string(i) + " (" + where + "): " + e.what());
    }
    p.request_id = "sweep-" + sweep.name + "-" + std::to_string(i) + "-" + scene_hash(p.scene);
    sweep.points.push_back(std::move(p));
  }
  // Labels checked once, on the first point's full set.
  std::map<std::string, std::string> first = labels;
  first.insert_or_assign("sweep-index", std::to_string(0));
  try {
    proto::check_labels(first);
  } catch (const proto::ProtoError& e) {
    fail(e.what());
  }
  return sweep;
}

std::map<std::string, std::string> point_labels(const Sweep& sweep, const Point& p) {
  std::map<std::string, std::string> labels = sweep.labels;
  labels["sweep-index"] = std::to_string(p.index);
  for (const auto& [key, v] : p.values) {
    std::string label_key;
    for (const char c : key)
      label_key += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    const std::string text = value_text(v);
    std::map<std::string, std::string> probe = labels;
    probe[label_key] = text;
    if (!valid_label_value(text) || probe.size() > 32) continue;
    try {
      proto::check_labels(probe);
      labels = probe;
    } catch (const proto::ProtoError&) {
    }
  }
  return labels;
}

std::string point_text(const Point& p) {
  std::string out;
  for (const auto& [key, v] : p.values) {
    const std::size_t dot = key.rfind('.');
    if (!out.empty()) out += ' ';
    out += key.substr(dot == std::string::npos ? 0 : dot + 1);
    out += '=';
    out += value_text(v);
  }
  return out;
}

std::string progress_line(const Sweep& sweep, const Point& p) {
  const json& status = p.run.value("status", json::object());
  char buf[96];
  std::snprintf(buf, sizeof buf, "[%zu/%zu] ", p.index + 1, sweep.points.size());
  std::string line = buf + p.id + "  " + point_text(p) + "  " + status.value("state", "?");
  if (status.value("phase", "") == "shear") {
    std::snprintf(buf, sizeof buf, "  strain %.2f", number_at(status, "strain").value_or(0));
    line += buf;
    if (const auto target = number_at(p.run, "spec.scene.run.shear_strain")) {
      std::snprintf(buf, sizeof buf, "/%g", *target);
      line += buf;
    }
    const json& obs = status.value("observables", json());
    line += "  mu* " + observable_text(obs, "bulk.friction");
    line += "  nu " + observable_text(obs, "bulk.solid_fraction");
    const std::string steady = steady_since_text(status);
    line += steady == "-" ? "" : steady == "transient" ? "  transient" : "  steady since " + steady;
  } else if (status.value("state", "") == "RUNNING") {
    line += "  preparing";
  }
  return line;
}

// ---------------------------------------------------------------------------------------------
// Fits

struct LineFit {
  bool ok = false;
  std::string reason;
  double intercept = 0, slope = 0, intercept_error = 0, slope_error = 0, chi2 = 0;
  int dof = 0;
};

/// y = p0 + sign p1 x, weighted by 1/sigma^2 with sigma floored; the covariance scaled by
/// chi2/dof when dof > 0 (validation/analyze.py's fit_line).
LineFit fit_line(const std::vector<double>& x, const std::vector<double>& y,
                 const std::vector<double>& sigma_in, double sign) {
  LineFit f;
  if (x.size() < 2) {
    f.reason = "too few points (" + std::to_string(x.size()) + ") for a fit";
    return f;
  }
  std::vector<std::vector<double>> design;
  std::vector<double> sigma;
  for (std::size_t i = 0; i < x.size(); ++i) {
    design.push_back({1.0, sign * x[i]});
    sigma.push_back(std::isfinite(sigma_in[i]) ? std::max(sigma_in[i], kErrorFloor) : kErrorFloor);
  }
  const stats::LinearFit fit = stats::weighted_least_squares(design, y, sigma);
  if (!fit.ok) {
    f.reason = fit.reason.find("rank") != std::string::npos
                   ? "the swept values of I do not differ"
                   : fit.reason;
    return f;
  }
  f.intercept = fit.parameters[0];
  f.slope = fit.parameters[1];
  f.intercept_error = std::sqrt(fit.covariance[0][0]);
  f.slope_error = std::sqrt(fit.covariance[1][1]);
  f.chi2 = fit.chi2;
  f.dof = fit.dof;
  f.ok = true;
  return f;
}

std::string csv_number(std::optional<double> v) {
  if (!v) return "";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.6g", *v);
  return buf;
}

/// The bulk value and error of a run, when measured.
std::pair<std::optional<double>, std::optional<double>> bulk(const json& run,
                                                             const std::string& key) {
  const json& obs = run.value("status", json::object()).value("observables", json());
  return {number_at(obs, "bulk." + key + ".value"), number_at(obs, "bulk." + key + ".error")};
}

/// A value the fits stand on: a point's bulk observables, or its replicas combined.
struct Measured {
  std::vector<std::pair<std::string, json>> values;  ///< the swept values, without the seed
  double inertial_number = NAN, friction = NAN, friction_error = NAN;
  double solid_fraction = NAN, solid_fraction_error = NAN;
};

std::vector<Measured> single_points(const Sweep& sweep) {
  std::vector<Measured> out;
  for (const Point& p : sweep.points) {
    if (p.run.value("status", json::object()).value("state", "") != "SUCCEEDED") continue;
    const auto [iv, ie] = bulk(p.run, "inertial_number");
    const auto [mv, me] = bulk(p.run, "friction");
    const auto [nv, ne] = bulk(p.run, "solid_fraction");
    if (!iv || !mv || !nv) continue;
    out.push_back({p.values, *iv, *mv, me.value_or(NAN), *nv, ne.value_or(NAN)});
  }
  return out;
}

/// The replicas of each combination of the other swept values, combined (core/statistics.h):
/// a section of results.md, OUT/replicas.csv, and the combined values for the fits.
std::vector<Measured> combine_replica_points(const Sweep& sweep, std::string& md,
                                             const fs::path& out) {
  static const std::pair<const char*, const char*> kObservables[] = {
      {"inertial_number", "I"}, {"friction", "mu*"}, {"solid_fraction", "nu"},
      {"coordination", "Z"}};
  std::vector<std::string> keys(sweep.keys.begin(), sweep.keys.end() - 1);  // "seed" last
  std::map<std::string, std::vector<const Point*>> groups;
  std::vector<std::string> order;
  for (const Point& p : sweep.points) {
    std::string group;
    for (std::size_t k = 0; k + 1 < p.values.size(); ++k)
      group += (group.empty() ? "" : ", ") + p.values[k].first + "=" + value_text(p.values[k].second);
    if (!groups.count(group)) order.push_back(group);
    groups[group].push_back(&p);
  }
  std::string csv;
  for (const std::string& key : keys) csv += key + ",";
  csv += "replicas,succeeded";
  for (const auto& [name, _] : kObservables)
    csv += std::string(",") + name + "," + name + "_error," + name + "_dof," + name +
           "_scatter_over_errors," + name + "_p_value";
  csv += "\n";
  md += "\n## Replicas combined\n\n"
        "Each row: the SUCCEEDED replicas (seeds) of one point, their mean and its error s / "
        "sqrt(k) (k - 1 degrees of freedom: multiply by Student's t for an interval). *own "
        "errors* compares their scatter with the errors they printed: sqrt(chi2/dof) and its "
        "p-value (below 0.01: the single runs' errors are too small, a slow fluctuation or "
        "the sample-to-sample scatter they cannot see).\n\n|";
  for (const std::string& key : keys) md += " " + key + " |";
  md += " replicas | I | mu* | nu | Z | own errors mu* | own errors nu |\n|";
  for (std::size_t k = 0; k < keys.size() + 7; ++k) md += "---|";
  md += "\n";
  std::vector<Measured> measured;
  for (const std::string& group : order) {
    const std::vector<const Point*>& points = groups[group];
    std::map<std::string, stats::ReplicaCombination> combined;
    std::size_t succeeded = 0;
    for (const auto& [name, _] : kObservables) {
      std::vector<double> values, errors;
      for (const Point* p : points) {
        if (p->run.value("status", json::object()).value("state", "") != "SUCCEEDED") continue;
        const json& obs = p->run["status"].value("observables", json());
        const std::string at = std::string(name) == "coordination" ? "network.coordination"
                                                                   : "bulk." + std::string(name);
        values.push_back(number_at(obs, at + ".value").value_or(NAN));
        errors.push_back(number_at(obs, at + ".error").value_or(NAN));
      }
      succeeded = values.size();
      combined[name] = stats::combine_replicas(values, errors);
    }
    const Point& first = *points.front();
    for (std::size_t k = 0; k + 1 < first.values.size(); ++k) {
      csv += value_text(first.values[k].second) + ",";
      md += (k == 0 ? "| " : " ") + value_text(first.values[k].second) + " |";
    }
    if (keys.empty()) md += "|";
    csv += std::to_string(points.size()) + "," + std::to_string(succeeded);
    md += " " + std::to_string(succeeded) + "/" + std::to_string(points.size()) + " |";
    const auto value_of = [](const stats::ReplicaCombination& c) {
      return c.count > 0 ? std::optional<double>(c.mean) : std::nullopt;
    };
    const auto error_of = [](const stats::ReplicaCombination& c) {
      return c.count > 1 ? std::optional<double>(c.error) : std::nullopt;
    };
    for (const auto& [name, _] : kObservables) {
      const stats::ReplicaCombination& c = combined[name];
      csv += "," + csv_number(value_of(c)) + "," + csv_number(error_of(c)) + "," +
             (c.count > 1 ? std::to_string(c.dof) : "") + "," +
             csv_number(c.tested ? std::optional<double>(c.scatter_over_errors) : std::nullopt) +
             "," + csv_number(c.tested ? std::optional<double>(c.p_value) : std::nullopt);
      md += " " + with_error(value_of(c), error_of(c)) + " |";
    }
    for (const char* name : {"friction", "solid_fraction"}) {
      const stats::ReplicaCombination& c = combined[name];
      md += c.tested ? " " + number_text(c.scatter_over_errors, "%.2g") + " (p " +
                           number_text(c.p_value, "%.2g") + (c.p_value < 0.01 ? ", too small" : "") +
                           ") |"
                     : std::string(" - |");
    }
    csv += "\n";
    md += "\n";
    const stats::ReplicaCombination &i = combined["inertial_number"], &mu = combined["friction"],
                                    &nu = combined["solid_fraction"];
    if (i.count > 0 && mu.count > 0 && nu.count > 0) {
      measured.push_back({std::vector<std::pair<std::string, json>>(first.values.begin(),
                                                                    first.values.end() - 1),
                          i.mean, mu.mean, mu.count > 1 ? mu.error : NAN, nu.mean,
                          nu.count > 1 ? nu.error : NAN});
    }
  }
  try {
    fs::create_directories(out);
    write_file_atomically(out / "replicas.csv", csv);
  } catch (const std::exception& e) {
    throw CommandError(kExitIo, "cannot write " + out.string() + ": " + e.what());
  }
  return measured;
}

void write_results(const Sweep& sweep, const fs::path& out) {
  // results.csv
  std::string csv = "index,run";
  for (const std::string& key : sweep.keys) csv += "," + key;
  csv +=
      ",state,strain,steady_since,inertial_number,inertial_number_error,friction,"
      "friction_error,solid_fraction,solid_fraction_error,coordination,coordination_error\n";
  std::string md = "# Sweep " + sweep.name + "\n\n| # | run |";
  for (const std::string& key : sweep.keys) md += " " + key + " |";
  md += " state | strain | steady since | I | mu* | nu | Z |\n|---|---|";
  for (std::size_t k = 0; k < sweep.keys.size(); ++k) md += "---|";
  md += "---|---|---|---|---|---|---|\n";
  for (const Point& p : sweep.points) {
    const json& status = p.run.value("status", json::object());
    const auto [i_value, i_error] = bulk(p.run, "inertial_number");
    const auto [mu_value, mu_error] = bulk(p.run, "friction");
    const auto [nu_value, nu_error] = bulk(p.run, "solid_fraction");
    const json& obs = status.value("observables", json());
    const auto z_value = number_at(obs, "network.coordination.value");
    const auto z_error = number_at(obs, "network.coordination.error");
    const std::string steady = steady_since_text(status);
    csv += std::to_string(p.index) + "," + p.id;
    for (const auto& [key, v] : p.values) {
      csv += ',';
      csv += value_text(v);
    }
    csv += ',';
    csv += status.value("state", "") + "," + csv_number(number_at(status, "strain")) + "," +
           (steady == "-" || steady == "transient" ? "" : steady) + "," + csv_number(i_value) +
           "," + csv_number(i_error) + "," + csv_number(mu_value) + "," + csv_number(mu_error) +
           "," + csv_number(nu_value) + "," + csv_number(nu_error) + "," + csv_number(z_value) +
           "," + csv_number(z_error) + "\n";
    md += "| " + std::to_string(p.index) + " | " + p.id + " |";
    for (const auto& [key, v] : p.values) {
      md += ' ';
      md += value_text(v);
      md += " |";
    }
    md += ' ';
    md += status.value("state", "") + " | " +
          number_text(number_at(status, "strain"), "%.2f") + " | " + steady + " | " +
          with_error(i_value, i_error) + " | " + with_error(mu_value, mu_error) + " | " +
          with_error(nu_value, nu_error) + " | " + with_error(z_value, z_error) + " |\n";
  }

  // What the fits stand on: each SUCCEEDED point, or with replicas each combination of the
  // other swept values, its replicas combined.
  std::vector<Measured> measured =
      sweep.replicas > 0 ? combine_replica_points(sweep, md, out) : single_points(sweep);

  // Fits against the measured I, per combination of the other swept values.
  const auto swept_i = std::find(sweep.keys.begin(), sweep.keys.end(), "control.inertial_number");
  if (swept_i != sweep.keys.end()) {
    std::map<std::string, std::vector<const Measured*>> groups;
    for (const Measured& m : measured) {
      std::string group;
      for (const auto& [key, v] : m.values) {
        if (key != "control.inertial_number")
          group += (group.empty() ? "" : ", ") + key + "=" + value_text(v);
      }
      groups[group].push_back(&m);
    }
    md += "\n## Fits against the measured I (Sec. V)\n\n"
          "Weighted least squares, errors floored at 0.002, covariance scaled by chi2/dof; " +
          std::string(sweep.replicas > 0 ? "the replicas' combined values."
                                         : "SUCCEEDED runs with bulk observables only.") +
          "\n\n| points | friction mu* = mu_min + b I | dilatancy nu = nu_max - a I |\n"
          "|---|---|---|\n";
    for (const auto& [group, points] : groups) {
      std::vector<double> x, mu, mu_e, nu, nu_e;
      for (const Measured* m : points) {
        x.push_back(m->inertial_number);
        mu.push_back(m->friction);
        mu_e.push_back(m->friction_error);
        nu.push_back(m->solid_fraction);
        nu_e.push_back(m->solid_fraction_error);
      }
      const LineFit friction = fit_line(x, mu, mu_e, +1), dilatancy = fit_line(x, nu, nu_e, -1);
      const auto describe = [](const LineFit& f, const char* a, const char* b) {
        if (!f.ok) return f.reason;
        return std::string(a) + " = " + with_error(f.intercept, f.intercept_error) + ", " + b +
               " = " + with_error(f.slope, f.slope_error) +
               (f.dof > 0 ? " (chi2/dof " + number_text(f.chi2 / f.dof, "%.2g") + ")" : "");
      };
      const std::string label =
          (group.empty() ? "all" : group) + " (" + std::to_string(x.size()) + ")";
      md += "| " + label + " | " + describe(friction, "mu_min", "b") + " | " +
            describe(dilatancy, "nu_max", "a") + " |\n";
    }
  }
  try {
    fs::create_directories(out);
    write_file_atomically(out / "results.csv", csv);
    write_file_atomically(out / "results.md", md);
  } catch (const std::exception& e) {
    throw CommandError(kExitIo, "cannot write " + out.string() + ": " + e.what());
  }
}

/// DIR/points/KKK: point K's directory (at most 1000 points: three digits). The batch script
/// names it the same way (printf %03d).
fs::path point_dir(const fs::path& root, std::size_t index) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%03zu", index);
  return root / "points" / buf;
}

std::string point_where(const Point& p) {
  std::string where;
  for (const auto& [key, v] : p.values)
    where += (where.empty() ? "" : ", ") + key + "=" + value_text(v);
  return where;
}

/// The fields of a run resource that write_results reads, from a point's summary.json, as the
/// daemon's status says them (server/run_engine.cc): completed, and stopped at
/// run.max_wall_seconds, are SUCCEEDED there; the SteadyState condition from the verdict.
json run_of_summary(const std::string& id, const json& summary) {
  const std::string status = summary.value("status", "");
  const std::string state = status == "completed" || status == "stopped" ? "SUCCEEDED"
                            : status == "failed"                        ? "FAILED"
                            : status == "interrupted"                   ? "INTERRUPTED"
                                                                        : "UNKNOWN";
  const json steady = summary.value("steady_state", json::object());
  const std::string verdict = steady.value("verdict", "unknown");
  json condition = {{"type", "SteadyState"},
                    {"status", verdict == "steady"      ? "True"
                               : verdict == "transient" ? "False"
                                                        : "Unknown"}};
  if (verdict == "steady") condition["since_strain"] = steady.value("steady_since", json());
  json st = {{"state", state},
             {"strain", summary.value("shear_strain", json())},
             {"observables", summary.value("observables", json())},
             {"conditions", json::array({condition})}};
  if (summary.contains("error")) st["error"] = summary["error"];
  return {{"metadata", {{"id", id}}}, {"status", st}};
}

/// A value written into the batch script verbatim: letters, digits and `extra` only.
void check_slurm_word(const std::string& option, const std::string& v, const std::string& extra,
                      const std::string& example) {
  bool ok = !v.empty();
  for (const char c : v)
    ok = ok && (std::isalnum(static_cast<unsigned char>(c)) || extra.find(c) != std::string::npos);
  if (!ok)
    throw CommandError(kExitBadArguments, option + ": letters, digits and \"" + extra +
                                              "\" only (e.g. " + example + "), got \"" + v + "\"");
}

/// Single-quoted for bash.
std::string shell_quote(const std::string& s) {
  std::string out = "'";
  for (const char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

/// Seconds as Slurm's D-HH:MM:SS, rounded up to the minute.
std::string slurm_time(double seconds) {
  const auto minutes = static_cast<long long>(std::ceil(seconds / 60));
  char buf[48];
  std::snprintf(buf, sizeof buf, "%lld-%02lld:%02lld:00", minutes / 1440, minutes / 60 % 24,
                minutes % 60);
  return buf;
}

/// `sbatch --parsable SCRIPT`: the job id, or CommandError with what sbatch said.
std::string submit_script(const fs::path& script) {
  const std::string command = "sbatch --parsable " + shell_quote(script.string()) + " 2>&1";
  FILE* pipe = ::popen(command.c_str(), "r");
  if (!pipe) throw CommandError(kExitFailure, "--submit: cannot run sbatch");
  std::string output;
  char buf[512];
  while (const std::size_t n = std::fread(buf, 1, sizeof buf, pipe)) output.append(buf, n);
  const int status = ::pclose(pipe);
  while (!output.empty() && std::isspace(static_cast<unsigned char>(output.back())))
    output.pop_back();
  const int code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  if (code == 127)
    throw CommandError(kExitFailure, "--submit: sbatch not found (is Slurm's client installed "
                                     "and on PATH?); the script is " + script.string());
  if (code != 0)
    throw CommandError(kExitFailure, "--submit: sbatch " + script.string() + " failed (exit " +
                                         std::to_string(code) + "): " + output);
  // --parsable: "jobid" or "jobid;cluster"
  return output.substr(0, output.find(';'));
}

int emit_slurm_array(const Sweep& sweep, const SweepOptions& options) {
  if (!options.out_dir.empty())
    throw CommandError(kExitBadArguments,
                       "--out: not with --emit-slurm-array (the points go to DIR/points, the "
                       "tables to --collect's --out)");
  if (!options.partition.empty())
    check_slurm_word("--partition", options.partition, "_.,-", "gpu,cpu");
  if (!options.account.empty()) check_slurm_word("--account", options.account, "_.-", "lab-42");
  if (!options.time_limit.empty())
    check_slurm_word("--time", options.time_limit, ":-", "02:00:00 or 1-00:00:00");
  if (!options.memory.empty()) check_slurm_word("--mem", options.memory, "", "2G or 500M");
  if (options.cpus_per_task < 0)
    throw CommandError(kExitBadArguments, "--cpus-per-task: at least 1, got " +
                                              std::to_string(options.cpus_per_task));
  // One script serves every task: the largest need of any point.
  session::ResourceEstimate need;
  for (const Point& p : sweep.points) {
    const session::ResourceEstimate e = session::estimate_resources(proto::parse_scene(p.scene));
    need.cpus = std::max(need.cpus, e.cpus);
    need.steps = std::max(need.steps, e.steps);
    need.seconds = std::max(need.seconds, e.seconds);
    need.memory_bytes = std::max(need.memory_bytes, e.memory_bytes);
  }
  const int cpus = options.cpus_per_task > 0 ? options.cpus_per_task : need.cpus;
  const std::string time_limit =
      options.time_limit.empty() ? slurm_time(need.seconds) : options.time_limit;
  const std::string memory =
      options.memory.empty()
          ? std::to_string((need.memory_bytes + (1u << 20) - 1) >> 20) + "M"
          : options.memory;

  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (ec)
    throw CommandError(kExitIo, "cannot find this shearcell binary (/proc/self/exe): " + ec.message());
  const fs::path root = fs::absolute(options.emit_dir).lexically_normal();
  const fs::path sweep_file = fs::absolute(options.sweep_path).lexically_normal();
  const fs::path script_path = root / "sweep.sbatch";
  const std::string collect_command =
      "shearcell sweep " + shell_quote(sweep_file.string()) + " --collect " + shell_quote(root.string());
  std::string script = "#!/bin/bash\n";
  script += "#SBATCH --job-name=shearcell-" + sweep.name + "\n";
  script += "#SBATCH --array=0-" + std::to_string(sweep.points.size() - 1) + "\n";
  // %A the array job, %a the task: one log per task, kept across resubmissions.
  script += "#SBATCH --output=" + (root / "logs" / "%A_%a.out").string() + "\n";
  script += "#SBATCH --cpus-per-task=" + std::to_string(cpus) + "\n";
  script += "#SBATCH --mem=" + memory + "\n";
  script += "#SBATCH --time=" + time_limit + "\n";
  if (!options.partition.empty()) script += "#SBATCH --partition=" + options.partition + "\n";
  if (!options.account.empty()) script += "#SBATCH --account=" + options.account + "\n";
  script += text_of(
      "# Written by `shearcell sweep --emit-slurm-array`: sweep %s, %zu points; task K runs point\n"
      "# K into %s/points/KKK. --mem and --time %s: at most %.3g steps per point\n"
      "# (session/resource_estimate.h). Locally, without Slurm: SLURM_ARRAY_TASK_ID=K bash %s\n"
      "# When the tasks have ended: %s\n",
      sweep.name.c_str(), sweep.points.size(), root.c_str(),
      options.time_limit.empty() || options.memory.empty() ? "estimated from the scenes"
                                                           : "given",
      need.steps, script_path.c_str(), collect_command.c_str());
  script +=
      "set -euo pipefail\n"
      ": \"${SLURM_ARRAY_TASK_ID:?not set: submit with sbatch, or set it to the point to run}\"\n"
      "out=" + shell_quote(root.string()) + "/points/$(printf %03d \"$SLURM_ARRAY_TASK_ID\")\n"
      "# A task requeued (preempted, its node lost) continues from its checkpoint.\n"
      "resume=()\n"
      "if [ -f \"$out/checkpoint.bin\" ]; then resume=(--resume); fi\n"
      "exec " + shell_quote(self.string()) + " simulate " + shell_quote(sweep_file.string()) +
      " --index \"$SLURM_ARRAY_TASK_ID\" --out \"$out\" --quiet \"${resume[@]}\"\n";
  try {
    // Slurm does not create the --output directory: without it every task fails unlogged.
    fs::create_directories(root / "logs");
    write_file_atomically(script_path, script);
    fs::permissions(script_path, fs::perms::owner_exec | fs::perms::group_exec,
                    fs::perm_options::add);
  } catch (const std::exception& e) {
    throw CommandError(kExitIo, "cannot write " + script_path.string() + ": " + e.what());
  }
  const std::string job = options.submit ? submit_script(script_path) : "";
  if (options.output == "json") {
    json reply = {{"sweep", sweep.name},
                  {"points", sweep.points.size()},
                  {"script", script_path.string()},
                  {"cpus_per_task", cpus},
                  {"mem", memory},
                  {"time", time_limit},
                  {"collect", collect_command}};
    if (options.submit) reply["job_id"] = job;
    else reply["submit"] = "sbatch " + shell_quote(script_path.string());
    std::printf("%s\n", reply.dump(2).c_str());
  } else {
    if (options.submit) std::printf("%s\n", job.c_str());
    else std::printf("sbatch %s\n", shell_quote(script_path.string()).c_str());
    std::fprintf(stderr,
                 "sweep %s: %zu points, %s: a job array of %zu tasks (%d CPUs, --mem %s, --time "
                 "%s each)%s; when they have ended: %s\n",
                 sweep.name.c_str(), sweep.points.size(), script_path.c_str(),
                 sweep.points.size(), cpus, memory.c_str(), time_limit.c_str(),
                 options.submit ? (", submitted as job " + job).c_str() : "",
                 collect_command.c_str());
  }
  return kExitOk;
}

int collect(Sweep& sweep, const SweepOptions& options) {
  const fs::path root(options.collect_dir);
  if (!fs::is_directory(root / "points"))
    throw CommandError(kExitIo, "--collect: " + (root / "points").string() +
                                    " is not a directory (no point of this sweep has run there)");
  std::vector<std::string> problems;
  for (Point& p : sweep.points) {
    const fs::path dir = point_dir(root, p.index);
    p.id = (fs::path("points") / dir.filename()).string();
    const std::string where = "point " + std::to_string(p.index) + " (" + point_where(p) + ")";
    const auto not_there = [&](const std::string& state, const std::string& why) {
      p.run = {{"metadata", {{"id", p.id}}}, {"status", {{"state", state}}}};
      problems.push_back(where + ": " + state + ": " + why);
    };
    // point.json names the scene the point ran: after a change of the sweep file (another
    // scene at this index) the old result must not be tabulated under the new values.
    std::ifstream point_in(dir / "point.json");
    if (!point_in) {
      not_there("MISSING", "no " + (dir / "point.json").string() +
                               " (the task has not started; its log is under " +
                               (root / "logs").string() + ")");
      continue;
    }
    try {
      const json point = json::parse(point_in);
      if (point.value("request_id", "") != p.request_id) {
        not_there("STALE", (dir / "point.json").string() + " is of another scene (" +
                               point.value("request_id", "?") + "; the sweep file now makes " +
                               p.request_id + "): run the point again");
        continue;
      }
    } catch (const json::exception& e) {
      not_there("UNREADABLE", (dir / "point.json").string() + ": " + e.what());
      continue;
    }
    std::ifstream summary_in(dir / "summary.json");
    if (!summary_in) {
      not_there("MISSING", "no " + (dir / "summary.json").string() +
                               " (the task is running, or died before its end; its log is under " +
                               (root / "logs").string() + ")");
      continue;
    }
    try {
      p.run = run_of_summary(p.id, json::parse(summary_in));
    } catch (const json::exception& e) {
      not_there("UNREADABLE", (dir / "summary.json").string() + ": " + e.what());
      continue;
    }
    const std::string state = string_at(p.run, "status.state");
    if (state != "SUCCEEDED") {
      const std::string error = string_at(p.run, "status.error");
      problems.push_back(where + ": " + state + (error.empty() ? "" : ": " + error) + " (" +
                         (dir / "summary.json").string() + ")");
    }
  }
  const fs::path out = options.out_dir.empty() ? root : fs::path(options.out_dir);
  write_results(sweep, out);
  if (options.output == "json") {
    json runs = json::array();
    for (const Point& p : sweep.points) runs.push_back(p.run);
    std::printf("%s\n",
                json{{"sweep", sweep.name}, {"runs", runs}, {"problems", problems}}.dump(2).c_str());
  } else {
    std::printf("%s", read_text_file(out / "results.md").c_str());
  }
  std::fprintf(stderr, "wrote %s/results.csv and %s/results.md\n", out.c_str(), out.c_str());
  for (const std::string& line : problems) std::fprintf(stderr, "%s\n", line.c_str());
  if (!problems.empty()) {
    print_error(text_of("%zu of %zu points did not succeed", problems.size(), sweep.points.size()),
                kExitRunFailed);
    return kExitRunFailed;
  }
  return kExitOk;
}

}  // namespace

int run_sweep_headless(const SweepOptions& options) {
  if (options.no_wait)
    throw CommandError(kExitBadArguments, "--no-wait: only for a sweep on the daemon");
  Sweep sweep = load_sweep(options.sweep_path);
  return options.emit_dir.empty() ? collect(sweep, options) : emit_slurm_array(sweep, options);
}

int run_sweep_point(const SimulateOptions& options) {
  Sweep sweep;
  try {
    sweep = load_sweep(options.scene_path);
  } catch (const CommandError& e) {
    print_error(e.what(), e.exit_code());
    return e.exit_code();
  }
  if (*options.index >= sweep.points.size()) {
    print_error(text_of("--index %zu: out of range; sweep %s (%s) has %zu points, 0 to %zu",
                        *options.index, sweep.name.c_str(), options.scene_path.c_str(),
                        sweep.points.size(), sweep.points.size() - 1),
                kExitBadArguments);
    return kExitBadArguments;
  }
  const Point& p = sweep.points[*options.index];
  const fs::path dir(options.out_dir);
  json values = json::object();
  for (const auto& [key, v] : p.values) values[key] = v;
  try {
    fs::create_directories(dir);
    write_file_atomically(dir / "scene.json", p.scene.dump(2) + "\n");
    write_file_atomically(dir / "point.json", json{{"sweep", sweep.name},
                                                   {"index", p.index},
                                                   {"values", values},
                                                   {"request_id", p.request_id}}
                                                      .dump(2) +
                                                  "\n");
  } catch (const std::exception& e) {
    print_error(text_of("cannot write %s: %s", dir.c_str(), e.what()), kExitIo);
    return kExitIo;
  }
  std::fprintf(stderr, "sweep %s point %zu of %zu (%s) -> %s\n", sweep.name.c_str(), p.index,
                 sweep.points.size(), point_where(p).c_str(), dir.c_str());
  SimulateOptions one = options;
  one.scene_path = (dir / "scene.json").string();
  one.index.reset();
  return run_simulate(one);
}

int run_sweep(DaemonClient& client, const SweepOptions& options) {
  Sweep sweep = load_sweep(options.sweep_path);
  install_interrupt_handler();

  std::size_t created = 0;
  for (Point& p : sweep.points) {
    if (interrupted()) throw CommandError(130, "interrupted while submitting");
    const json body = {
        {"scene", p.scene}, {"labels", point_labels(sweep, p)}, {"request_id", p.request_id}};
    const Message reply = client.request("submit/v1", std::nullopt, body, Retry::idempotent);
    p.run = reply.body.value("run", json::object());
    p.id = string_at(p.run, "metadata.id");
    created += reply.body.value("created", true) ? 1 : 0;
  }
  std::fprintf(stderr, "sweep %s: %zu runs (%zu new, %zu submitted before), label sweep=%s\n",
               sweep.name.c_str(), sweep.points.size(), created, sweep.points.size() - created,
               sweep.name.c_str());
  if (options.no_wait) {
    for (const Point& p : sweep.points)
      std::printf("%s\t%s\n", p.id.c_str(), point_text(p).c_str());
    return kExitOk;
  }

  const bool tty = ::isatty(STDERR_FILENO) != 0;
  int drawn = 0;
  std::map<std::string, std::string> shown;  // id -> last line printed (no terminal)
  while (true) {
    // One list/v1 per round for the whole sweep (label selector), paged.
    std::map<std::string, json> by_id;
    std::string token;
    do {
      json query = {{"label_selector", "sweep=" + sweep.name}, {"limit", 1000}};
      if (!token.empty()) query["page_token"] = token;
      const Message reply = client.request("list/v1", std::nullopt, query);
      for (const json& r : reply.body.value("runs", json::array()))
        by_id[string_at(r, "metadata.id")] = r;
      token = reply.body.value("next_page_token", "");
    } while (!token.empty());
    bool all_done = true;
    for (Point& p : sweep.points) {
      if (auto it = by_id.find(p.id); it != by_id.end()) p.run = it->second;
      all_done = all_done && is_terminal_state(string_at(p.run, "status.state"));
    }
    if (tty) {
      std::string frame = drawn > 0 ? "\x1b[" + std::to_string(drawn) + "A" : "";
      for (const Point& p : sweep.points)
        frame += "\r\x1b[2K" + progress_line(sweep, p).substr(0, 160) + "\n";
      std::fputs(frame.c_str(), stderr);
      drawn = static_cast<int>(sweep.points.size());
    } else {
      for (const Point& p : sweep.points) {
        const std::string state = string_at(p.run, "status.state");
        if (shown[p.id] != state) {
          std::fprintf(stderr, "%s\n", progress_line(sweep, p).c_str());
          shown[p.id] = state;
        }
      }
    }
    std::fflush(stderr);
    if (all_done) break;
    for (int i = 0; i < 10 && !interrupted(); ++i) std::this_thread::sleep_for(100ms);
    if (interrupted()) {
      throw CommandError(130, "interrupted: the runs go on; `shearcell sweep " +
                                  options.sweep_path + "` again finds them (same request ids)");
    }
  }

  const fs::path out =
      options.out_dir.empty() ? fs::path("sweep-" + sweep.name) : fs::path(options.out_dir);
  write_results(sweep, out);
  std::size_t failed = 0;
  for (const Point& p : sweep.points) failed += string_at(p.run, "status.state") != "SUCCEEDED";
  if (options.output == "json") {
    json runs = json::array();
    for (const Point& p : sweep.points) runs.push_back(p.run);
    std::printf("%s\n", json{{"sweep", sweep.name}, {"runs", runs}}.dump(2).c_str());
  } else {
    std::printf("%s", read_text_file(out / "results.md").c_str());
  }
  std::fprintf(stderr, "wrote %s/results.csv and %s/results.md\n", out.c_str(), out.c_str());
  if (failed > 0) {
    print_error(text_of("%zu of %zu runs did not succeed", failed, sweep.points.size()), kExitRunFailed);
    return kExitRunFailed;
  }
  return kExitOk;
}

}  // namespace shearcell::client
