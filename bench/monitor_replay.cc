// Replays the shear phase of recorded runs (timeseries.csv) through the steady-state monitor
// (not a test): for each file, the changes it detects, where its last steady part starts and
// which series alarmed, so that the monitor can be studied on real flows in seconds instead of
// re-running them. The monitored values are those a run feeds it (core/src/shear_run.cc): H,
// the central friction and solid fraction (bulk_*) and the kinetic energy.
//
//   build/bench/monitor_replay [--series height,friction,solid_fraction,kinetic_energy]
//                              [--detect SERIES] [--tolerance 0.005] [--rate 1e-3] FILE...
#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "shearcell/core/shear_run.h"
#include "shearcell/core/steady_state.h"

namespace {

using shearcell::SteadyStateMonitor;

// timeseries.csv's column (with its unit suffix) for each monitored series.
const std::map<std::string, std::string> kColumns = {{"height", "height[d]"},
                                                     {"friction", "bulk_friction"},
                                                     {"solid_fraction", "bulk_solid_fraction"},
                                                     {"kinetic_energy", "kinetic_energy[m*d^2/T^2]"}};

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream s(line);
  for (std::string cell; std::getline(s, cell, ',');) out.push_back(cell);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app("The steady-state monitor replayed on recorded time series");
  std::string series_list = "height,friction,solid_fraction,kinetic_energy";
  double tolerance = 0.005, rate = 1e-3;
  std::vector<std::string> files;
  app.add_option("--series", series_list, "monitored series, comma-separated")
      ->capture_default_str();
  std::string watch_list = "default";
  app.add_option("--detect", watch_list,
                 "the series that detect changes, comma-separated (default: as a run, all but "
                 "kinetic_energy)");
  app.add_option("--tolerance", tolerance, "relative tolerance of every series")
      ->capture_default_str();
  app.add_option("--rate", rate, "designed false alarms per 100 strain")->capture_default_str();
  app.add_option("files", files, "timeseries.csv files")->required();
  CLI11_PARSE(app, argc, argv);
  const std::vector<std::string> series = split(series_list);

  shearcell::SteadyStateConfig config =
      shearcell::shear_monitor_config(0.5, tolerance, 1.0, 10, rate);
  config.series.clear();
  const std::vector<std::string> watched = split(watch_list);
  for (const std::string& s : series) {
    if (!kColumns.count(s)) {
      std::fprintf(stderr, "error: --series %s: not one of height, friction, solid_fraction, "
                           "kinetic_energy\n", s.c_str());
      return 2;
    }
    const bool watch = watch_list == "default"
                           ? s != "kinetic_energy"  // as a run's monitor (shear_run.cc)
                           : std::find(watched.begin(), watched.end(), s) != watched.end();
    config.series.push_back({s, tolerance, watch});
  }
  long total_changes = 0;
  double total_strain = 0;
  std::printf("%-60s %8s %8s %10s %s\n", "file", "strain", "changes", "steady_at", "last_alarm");
  for (const std::string& file : files) {
    std::ifstream in(file);
    std::string line;
    if (!std::getline(in, line)) {
      std::fprintf(stderr, "error: %s: no header\n", file.c_str());
      return 1;
    }
    const std::vector<std::string> header = split(line);
    const auto index = [&](const std::string& name) {
      for (std::size_t k = 0; k < header.size(); ++k)
        if (header[k] == name) return static_cast<long>(k);
      return -1L;
    };
    const long phase = index("phase"), strain = index("shear_strain");
    std::vector<long> columns;
    for (const std::string& s : series) columns.push_back(index(kColumns.at(s)));
    if (phase < 0 || strain < 0) {
      std::fprintf(stderr, "error: %s: no phase or shear_strain column\n", file.c_str());
      return 1;
    }
    SteadyStateMonitor monitor(config);
    std::vector<double> values(series.size());
    double last = 0;
    while (std::getline(in, line)) {
      const std::vector<std::string> cells = split(line);
      if (cells.size() != header.size() || cells[phase] != "shear") continue;
      bool finite = true;
      for (std::size_t k = 0; k < columns.size(); ++k) {
        values[k] = columns[k] >= 0 ? std::stod(cells[columns[k]]) : NAN;
        finite = finite && std::isfinite(values[k]);
      }
      if (!finite) continue;
      last = std::stod(cells[strain]);
      monitor.add(last, values);
    }
    total_changes += static_cast<long>(monitor.changes_detected());
    total_strain += last;
    const auto& change = monitor.last_change();
    const std::string alarm =
        change ? change->series + " at " + std::to_string(change->alarm_strain) : "-";
    std::printf("%-60s %8.1f %8llu %10.1f %s\n", file.c_str(), last,
                static_cast<unsigned long long>(monitor.changes_detected()),
                monitor.steady() ? monitor.steady_since().value_or(NAN) : NAN, alarm.c_str());
  }
  std::printf("changes per 100 strain: %.3f (designed %.3g)\n",
              total_strain > 0 ? 100.0 * static_cast<double>(total_changes) / total_strain : 0.0,
              rate);
  return 0;
}
