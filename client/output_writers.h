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

}  // namespace shearcell::client
