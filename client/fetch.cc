// `shearcell fetch RUN --out DIR`: a daemon run's results in the files the offline runner
// writes (proto/OUTPUTS.md). The daemon serves them byte for byte (list_files/v1, get_file/v1),
// so a finished run's files are the offline runner's:
//
//   run.json         get/v1: the run resource (spec with the scene, status with observables)
//   summary.json     get_file/v1; a run that has not ended has none yet, and gets one derived
//                    from the run resource instead (format shearcell/fetch-summary/v1: the
//                    keys of summary/v2 that the resource holds)
//   timeseries.csv   get_file/v1: every row so far, the preparation rows included
//   profiles.csv     get_file/v1; before the run ends, made from profile/v1 (the latest
//                    time-averaged profile) in profiles.csv's columns
//   angular.csv      get_file/v1, once the run has ended (with observables.network)
//   snapshot.vtk     get_file/v1: the grains, walls and contacts (the final state of a run
//                    that has ended, else the grains now)
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <sstream>

#include "daemon_commands.h"
#include "output_writers.h"
#include "shearcell/proto/columns.h"
#include "run_view.h"
#include "shearcell/core/observables.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/run_outputs.h"

namespace shearcell::client {

namespace {

using nlohmann::json;
namespace fs = std::filesystem;

/// profiles.csv from a profile/v1 body, whose arrays are that file's columns (the one column
/// table, proto/columns.h): the same text the daemon writes when the run ends.
std::string profiles_csv(const json& profile) {
  const auto& table = proto::profile_columns();
  std::string out = proto::csv_header(table);
  const std::size_t rows = profile.value("y", json::array()).size();
  for (std::size_t i = 0; i < rows; ++i) {
    std::string line;
    for (const auto& c : table) {
      const json& column = profile.value(c.name, json::array());
      const json& value = i < column.size() ? column[i] : json();
      proto::Cell cell;
      cell.number = value.is_number() ? value.get<double>() : std::nan("");
      if (!line.empty()) line += ',';
      line += proto::cell_text(cell, c.format);
    }
    out += line + "\n";
  }
  return out;
}

/// The last row of timeseries.csv's text, as {height, solid_fraction, wall_pressure,
/// wall_shear_stress, wall_velocity, contacts} (null where absent), as summary.json's "final"
/// says them.
json last_sample(const std::string& series) {
  json out = {{"height", json()},
              {"solid_fraction", json()},
              {"wall_pressure", json()},
              {"wall_shear_stress", json()},
              {"wall_velocity", json()},
              {"contacts", json()}};
  std::string text = series;
  while (!text.empty() && text.back() == '\n') text.pop_back();
  const std::size_t start = text.rfind('\n');
  if (start == std::string::npos) return out;  // the header alone
  const auto row = proto::parse_csv_line(proto::series_columns(),
                                         std::string_view(text).substr(start + 1));
  if (!row) return out;
  const auto finite = [](double v) { return std::isfinite(v) ? json(v) : json(); };
  out["height"] = finite(row->height);
  out["solid_fraction"] = finite(row->solid_fraction);
  out["wall_pressure"] = finite(row->wall_pressure);
  out["wall_shear_stress"] = finite(row->wall_shear_stress);
  out["wall_velocity"] = finite(row->wall_velocity);
  out["contacts"] = row->contacts;
  return out;
}

json derived_summary(const json& run, const std::string& series) {
  const json& status = run.value("status", json::object());
  const std::string state = status.value("state", "");
  const std::string outcome = state == "SUCCEEDED"   ? "completed"
                              : state == "FAILED"    ? "failed"
                              : state == "CANCELLED" ? "cancelled"
                                                     : "running";
  const json steady = steady_condition(status);
  const std::string condition = steady.is_null() ? "Unknown" : steady.value("status", "Unknown");
  const std::optional<double> since_strain =
      steady.is_null() ? std::nullopt : number_at(steady, "since_strain");
  const json since = since_strain ? json(*since_strain) : json();
  const double strain = number_at(status, "strain").value_or(0);
  const json final_values = last_sample(series);
  json summary = {
      {"schema", "shearcell/fetch-summary/v1"},
      {"run", run.value("metadata", json::object()).value("id", "")},
      {"state", state},
      {"status", outcome},
      {"scene", run.value("spec", json::object()).value("scene", json::object())},
      {"control", run.value("spec", json::object()).value("control", json::object())},
      {"steps", status.value("step", json())},
      {"time", status.value("time", json())},
      {"shear_strain", strain},
      {"steps_per_second", status.value("steps_per_second", json())},
      {"start_time", status.value("start_time", json())},
      {"end_time", status.value("end_time", json())},
      {"final", final_values},
      {"steady_state",
       {{"verdict", condition == "True"    ? "steady"
                    : condition == "False" ? "transient"
                                           : "unknown"},
        {"steady_since", since},
        {"steady_strain", since.is_number() ? json(strain - since.get<double>()) : json()},
        {"reason", steady.is_null() ? json() : steady.value("reason", json())},
        {"message", steady.is_null() ? json() : steady.value("message", json())}}},
      {"observables", status.value("observables", json())},
  };
  if (status.contains("error")) summary["error"] = status["error"];
  return summary;
}

}  // namespace

int run_fetch(DaemonClient& client, const FetchOptions& options) {
  const std::string& id = options.run;
  const json run = client.request("get/v1", id, json::object()).body;
  const json listing = client.request("list_files/v1", id, json::object()).body;

  // What the daemon has now, byte for byte.
  std::map<std::string, std::string> files;
  for (const json& entry : listing.value("files", json::array())) {
    if (!entry.value("available", false)) continue;
    const std::string name = entry.value("name", "");
    try {
      const Message reply = client.request("get_file/v1", id, {{"name", name}});
      const std::size_t bytes = reply.body.value("bytes", std::size_t{0});
      if (reply.frames.size() != 1 || reply.frames[0].size() != bytes) {
        throw CommandError(kExitFailure, "file/v1 " + name + ": expected one frame of " +
                                             std::to_string(bytes) + " bytes");
      }
      files[name] = reply.frames[0];
    } catch (const DaemonError& e) {
      // Listed a moment ago, gone now (a run that was just deleted, or a summary not yet
      // written): said, and the rest still fetched.
      if (e.code() != "NOT_FOUND") throw;
      std::fprintf(stderr, "note: no %s: %s\n", name.c_str(), e.detail().c_str());
    }
  }

  // A run that has not ended: a summary and profiles made from what the daemon serves live.
  std::vector<std::string> derived;
  if (!files.count("summary.json")) {
    const auto series = files.find("timeseries.csv");
    files["summary.json"] =
        derived_summary(run, series == files.end() ? std::string() : series->second).dump(2) + "\n";
    derived.push_back("summary.json (from the run resource: the run has not ended)");
  }
  if (!files.count("profiles.csv")) {
    try {
      files["profiles.csv"] = profiles_csv(client.request("profile/v1", id, json::object()).body);
      derived.push_back("profiles.csv (from profile/v1, the latest average)");
    } catch (const DaemonError& e) {
      if (e.code() != "NOT_FOUND") throw;
      std::fprintf(stderr, "note: no profiles.csv: %s\n", e.detail().c_str());
    }
  }

  const fs::path out(options.out_dir);
  std::string list = "run.json";
  json written = json::array({"run.json"});
  try {
    fs::create_directories(out);
    write_json(out / "run.json", run);
    for (const auto& [name, content] : files) {
      write_file_atomically(out / name, content);
      list += "," + name;
      written.push_back(name);
    }
  } catch (const fs::filesystem_error& e) {
    throw CommandError(kExitIo, "cannot write " + out.string() + ": " + e.code().message());
  } catch (const std::runtime_error& e) {
    if (dynamic_cast<const CommandError*>(&e)) throw;
    throw CommandError(kExitIo, e.what());
  }
  if (options.output == "json") {
    std::printf("%s\n", json{{"run", id}, {"out", out.string()}, {"files", written},
                             {"derived", derived}}
                             .dump(2)
                             .c_str());
    return kExitOk;
  }
  std::printf("%s: wrote %s/{%s}\n", id.c_str(), out.c_str(), list.c_str());
  for (const std::string& what : derived) std::fprintf(stderr, "note: %s\n", what.c_str());
  return kExitOk;
}

}  // namespace shearcell::client
