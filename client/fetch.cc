// `shearcell fetch RUN --out DIR`: a daemon run's results in the files the offline runner
// writes (proto/OUTPUTS.md), as far as the ZeroMQ API serves them:
//
//   run.json         get/v1: the run resource (spec with the scene, status with observables)
//   summary.json     derived from the run resource (format shearcell/fetch-summary/v1): the
//                    keys of summary/v2 that the resource holds (scene, status, clocks, the
//                    steady-state verdict, observables, the last sample as "final"); the
//                    daemon serves no summary.json of its own over ZeroMQ
//   timeseries.csv   observables/v1, paged: the shear samples in timeseries.csv's columns;
//                    the daemon does not serve the preparation rows, the whole layer's solid
//                    fraction or the contact count (those cells read nan)
//   profiles.csv     profile/v1, in profiles.csv's columns
//   snapshot.vtk     get_snapshot/v1 (snapshot socket): the flowing grains as legacy VTK, as
//                    vtk_snapshot writes them but without wall grains and contacts (snapshot/v1
//                    carries neither)
//   angular.csv      not served by the daemon: left out, and said so
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <sstream>

#include "daemon_commands.h"
#include "output_writers.h"
#include "run_view.h"
#include "shearcell/core/observables.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/run_outputs.h"

namespace shearcell::client {

namespace {

using nlohmann::json;
namespace fs = std::filesystem;

std::string cell(const json& value) {
  if (value.is_number()) {
    const double v = value.get<double>();
    if (!std::isfinite(v)) return "nan";
    return value.dump();  // the shortest text that reads back as the same double
  }
  if (value.is_string()) return value.get<std::string>();
  return "nan";
}

/// "wall_pressure[m/tau^2]" -> "wall_pressure".
std::string bare_name(const std::string& header) { return header.substr(0, header.find('[')); }

std::vector<std::string> split_header(std::string line) {
  while (!line.empty() && (line.back() == '\n' || line.back() == '\r')) line.pop_back();
  std::vector<std::string> out;
  std::stringstream in(line);
  std::string item;
  while (std::getline(in, item, ',')) out.push_back(item);
  return out;
}

/// The offline time series' header, and for each of its columns the observables/v1 column
/// that holds it ("" when the daemon does not serve it).
std::string timeseries_csv(const json& columns) {
  static const std::map<std::string, std::string> kFrom = {
      {"step", "step"},
      {"time", "time"},
      {"shear_strain", "strain"},
      {"height", "height"},
      {"wall_pressure", "wall_pressure"},
      {"wall_shear_stress", "wall_shear_stress"},
      {"kinetic_energy", "kinetic_energy"},
      {"bulk_solid_fraction", "solid_fraction"},
      {"bulk_friction", "friction"},
      {"coordination", "coordination"},
      {"steady", "steady"},
  };
  const std::string header = proto::time_series_header();
  std::string out = header;
  const std::vector<std::string> names = split_header(header);
  const std::size_t rows = columns.value("step", json::array()).size();
  for (std::size_t i = 0; i < rows; ++i) {
    std::string line;
    for (std::size_t k = 0; k < names.size(); ++k) {
      const std::string name = bare_name(names[k]);
      std::string value = "nan";
      if (name == "phase") {
        value = "shear";  // observables/v1 serves the shear samples only
      } else if (const auto it = kFrom.find(name); it != kFrom.end()) {
        const json& column = columns.value(it->second, json::array());
        if (i < column.size()) value = cell(column[i]);
      }
      if (k) line += ',';
      line += value;
    }
    out += line + "\n";
  }
  return out;
}

std::string profiles_csv(const json& profile) {
  const std::string header = proto::profiles_csv(Observables{});  // the header line alone
  std::string out = header;
  const std::vector<std::string> names = split_header(header);
  const std::size_t rows = profile.value("y", json::array()).size();
  for (std::size_t i = 0; i < rows; ++i) {
    std::string line;
    for (std::size_t k = 0; k < names.size(); ++k) {
      const json& column = profile.value(bare_name(names[k]), json::array());
      if (k) line += ',';
      line += i < column.size() ? cell(column[i]) : std::string("nan");
    }
    out += line + "\n";
  }
  return out;
}

std::vector<double> column_of(const Message& reply, const std::string& name, std::size_t count) {
  const json& names = reply.body.value("columns", json::array());
  for (std::size_t k = 0; k < names.size() && k < reply.frames.size(); ++k) {
    if (names[k] != name) continue;
    const std::string& frame = reply.frames[k];
    if (frame.size() != count * sizeof(double)) {
      throw CommandError(kExitFailure, "snapshot/v1: column " + name + " has " +
                                           std::to_string(frame.size()) + " bytes, expected " +
                                           std::to_string(count * sizeof(double)));
    }
    std::vector<double> values(count);
    for (std::size_t i = 0; i < count; ++i) {  // little-endian binary64
      std::uint64_t bits = 0;
      for (int b = 7; b >= 0; --b) {
        bits = (bits << 8) | static_cast<unsigned char>(frame[i * 8 + static_cast<std::size_t>(b)]);
      }
      std::memcpy(&values[i], &bits, sizeof bits);
    }
    return values;
  }
  throw CommandError(kExitFailure, "snapshot/v1: no column " + name);
}

/// Legacy VTK in vtk_snapshot's layout (points, vertices, point data radius / velocity / omega
/// / kind, cell data normal_force / tangential_force / sliding), flowing grains only.
std::string vtk_from_snapshot(const Message& reply, double strain) {
  const std::size_t n = reply.body.value("count", std::size_t{0});
  const auto x = column_of(reply, "x", n), y = column_of(reply, "y", n),
             vx = column_of(reply, "vx", n), vy = column_of(reply, "vy", n),
             omega = column_of(reply, "omega", n), r = column_of(reply, "r", n);
  std::ostringstream out;
  out.precision(17);
  out << "# vtk DataFile Version 3.0\n"
      << "shearcell snapshot t=" << reply.header.value("sim_time", 0.0) << " strain=" << strain
      << " H=" << reply.body.value("height", 0.0) << " L=" << reply.body.value("cell_length", 0.0)
      << "\nASCII\nDATASET POLYDATA\n";
  out << "POINTS " << n << " double\n";
  for (std::size_t i = 0; i < n; ++i) out << x[i] << ' ' << y[i] << " 0\n";
  out << "VERTICES " << n << ' ' << 2 * n << '\n';
  for (std::size_t i = 0; i < n; ++i) out << "1 " << i << '\n';
  out << "POINT_DATA " << n << "\nSCALARS radius double 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << r[i] << '\n';
  out << "VECTORS velocity double\n";
  for (std::size_t i = 0; i < n; ++i) out << vx[i] << ' ' << vy[i] << " 0\n";
  out << "SCALARS omega double 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << omega[i] << '\n';
  out << "SCALARS kind int 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << "0\n";
  // Legacy VTK numbers cells vertices first; with no contacts there are only the vertices.
  out << "CELL_DATA " << n << '\n';
  for (const char* array : {"SCALARS normal_force double 1", "SCALARS tangential_force double 1",
                            "SCALARS sliding int 1"}) {
    out << array << "\nLOOKUP_TABLE default\n";
    for (std::size_t i = 0; i < n; ++i) out << "0\n";
  }
  return out.str();
}

json derived_summary(const json& run, const json& columns) {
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
  json final_values = json::object();
  const std::size_t rows = columns.value("step", json::array()).size();
  for (const char* key : {"height", "solid_fraction", "wall_pressure", "wall_shear_stress"}) {
    const json& column = columns.value(key, json::array());
    final_values[key] = rows > 0 && column.size() == rows ? column.back() : json();
  }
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

  // The time series, page by page.
  json columns = json::object();
  std::uint64_t since = 0;
  for (int page = 0; page < 10000; ++page) {
    const Message reply = client.request("observables/v1", id, {{"since_step", since}});
    const json& got = reply.body.value("columns", json::object());
    const std::size_t n = got.value("step", json::array()).size();
    for (const auto& [key, values] : got.items()) {
      if (!columns.contains(key)) columns[key] = json::array();
      for (const json& v : values) columns[key].push_back(v);
    }
    const auto next = reply.body.value("next_since_step", since);
    if (n == 0 || next <= since) break;
    since = next;
  }

  std::optional<json> profile;
  try {
    profile = client.request("profile/v1", id, json::object()).body;
  } catch (const DaemonError& e) {
    if (e.code() != "NOT_FOUND") throw;
    std::fprintf(stderr, "note: no profiles.csv: %s\n", e.detail().c_str());
  }
  std::optional<Message> snapshot;
  try {
    snapshot = client.snapshot_request(id);
  } catch (const DaemonError& e) {
    if (e.code() != "CONFLICT" && e.code() != "NOT_FOUND") throw;
    std::fprintf(stderr, "note: no snapshot.vtk: %s\n", e.detail().c_str());
  }

  const fs::path out(options.out_dir);
  std::vector<std::string> written;
  try {
    fs::create_directories(out);
    write_json(out / "run.json", run);
    written.push_back("run.json");
    write_json(out / "summary.json", derived_summary(run, columns));
    written.push_back("summary.json");
    write_file_atomically(out / "timeseries.csv", timeseries_csv(columns));
    written.push_back("timeseries.csv");
    if (profile) {
      write_file_atomically(out / "profiles.csv", profiles_csv(*profile));
      written.push_back("profiles.csv");
    }
    if (snapshot) {
      write_file_atomically(
          out / "snapshot.vtk",
          vtk_from_snapshot(*snapshot, number_at(run, "status.strain").value_or(0)));
      written.push_back("snapshot.vtk");
    }
  } catch (const fs::filesystem_error& e) {
    throw CommandError(kExitIo, "cannot write " + out.string() + ": " + e.code().message());
  } catch (const std::runtime_error& e) {
    if (dynamic_cast<const CommandError*>(&e)) throw;
    throw CommandError(kExitIo, e.what());
  }
  std::string list;
  for (const std::string& name : written) list += (list.empty() ? "" : ",") + name;
  std::printf("%s: wrote %s/{%s}\n", id.c_str(), out.c_str(), list.c_str());
  std::fprintf(stderr,
               "note: shearcelld does not serve angular.csv, the preparation rows of the time "
               "series, or wall grains and contacts in snapshots; summary.json is derived from "
               "the run resource\n");
  return kExitOk;
}

}  // namespace shearcell::client
