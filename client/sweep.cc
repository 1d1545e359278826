// `shearcell sweep SWEEP.json`: a grid of scenes run on the daemon, tabulated.
//
//   {"name": "ig-scan",                          the sweep id: label sweep=<name>
//    "base": "../examples/standard.json",        a scene file (relative to the sweep file) or
//                                                a scene object
//    "set": {"run.shear_strain": 10},            optional: overrides for every point
//    "grid": {"control.inertial_number": [0.01, 0.02, 0.05, 0.1]},   key path -> values; the
//                                                points are the Cartesian product, in order
//    "labels": {"project": "rheology"}}          optional: more labels on every run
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
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "cli_output.h"
#include "daemon_commands.h"
#include "interrupt.h"
#include "output_writers.h"
#include "run_view.h"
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
    if (key != "name" && key != "base" && key != "set" && key != "grid" && key != "labels") {
      fail(key + ": unknown key; known keys: name, base, set, grid, labels");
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
      // inertial_number and wall_velocity exclude each other: the swept one wins.
      if (key == "control.inertial_number" && p.scene["control"].contains("wall_velocity")) {
        p.scene["control"].erase("wall_velocity");
      }
      if (key == "control.wall_velocity" && p.scene["control"].contains("inertial_number")) {
        p.scene["control"].erase("inertial_number");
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

  // Fits against the measured I, per combination of the other swept values.
  const auto swept_i = std::find(sweep.keys.begin(), sweep.keys.end(), "control.inertial_number");
  if (swept_i != sweep.keys.end()) {
    const std::size_t ik = static_cast<std::size_t>(swept_i - sweep.keys.begin());
    std::map<std::string, std::vector<const Point*>> groups;
    for (const Point& p : sweep.points) {
      std::string group;
      for (std::size_t k = 0; k < p.values.size(); ++k) {
        if (k != ik)
          group += (group.empty() ? "" : ", ") + p.values[k].first + "=" +
                   value_text(p.values[k].second);
      }
      groups[group].push_back(&p);
    }
    md +=
        "\n## Fits against the measured I (Sec. V)\n\n"
        "Weighted least squares, errors floored at 0.002, covariance scaled by chi2/dof; "
        "SUCCEEDED runs with bulk observables only.\n\n"
        "| points | friction mu* = mu_min + b I | dilatancy nu = nu_max - a I |\n|---|---|---|\n";
    for (const auto& [group, points] : groups) {
      std::vector<double> x, mu, mu_e, nu, nu_e;
      for (const Point* p : points) {
        if (p->run.value("status", json::object()).value("state", "") != "SUCCEEDED") continue;
        const auto [iv, ie] = bulk(p->run, "inertial_number");
        const auto [mv, me] = bulk(p->run, "friction");
        const auto [nv, ne] = bulk(p->run, "solid_fraction");
        if (!iv || !mv || !nv) continue;
        x.push_back(*iv);
        mu.push_back(*mv);
        mu_e.push_back(me.value_or(NAN));
        nu.push_back(*nv);
        nu_e.push_back(ne.value_or(NAN));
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

}  // namespace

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
