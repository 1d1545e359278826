// Files the offline runner (and later `shearcell fetch`) writes: summary JSON, the time
// series CSV, and particle snapshots in legacy VTK, which ParaView and OVITO open.
// Every file is written to a temporary name, flushed, then renamed, so a reader never sees a
// half-written file.
#pragma once

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "shearcell/core/simulation.h"

namespace shearcell::client {

/// Writes `content` to `path` atomically (temporary file, fsync, rename).
void write_file_atomically(const std::filesystem::path& path, const std::string& content);

void write_json(const std::filesystem::path& path, const nlohmann::json& document);

/// Legacy VTK POLYDATA: points at grain centres (z = 0) with radius, velocity, omega and
/// kind (0 flowing, 1 fixed wall, 2 moving wall) as point data; one 2-point line per closed
/// contact (grain rows i < j) with normal_force, tangential_force and sliding (0/1) as cell
/// data (zeros on the vertex cells, which come first). The title line carries
/// "t=... strain=... H=... L=..." (H: y of the top wall's centres, L: periodic length).
std::string vtk_snapshot(const Simulation& sim);

/// One row of the time series. The central-layer values come from the observables recorder
/// (NaN during preparation or when not measured); steady is the monitor's verdict then.
struct Sample {
  double time, strain, height, wall_pressure, wall_shear_stress, kinetic_energy, solid_fraction;
  std::size_t contacts;
  int phase;
  double bulk_solid_fraction = NAN, bulk_friction = NAN, coordination = NAN;
  const char* steady = "unknown";
};

/// The time-series columns with their units, in CSV header form.
std::string time_series_header();
std::string time_series_row(const Sample& s);

Sample take_sample(const Simulation& sim);

}  // namespace shearcell::client
