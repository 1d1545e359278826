// The grains of a simulation as a legacy VTK file (snapshot.vtk), which ParaView and OVITO
// open and `shearcell render` reads back, and as VTK XML (snapshot.vtu) for the readers that
// do not take legacy POLYDATA (meshio). The offline runner writes it and the daemon serves
// it (get_file/v1, GET /v1/runs/{id}/files/snapshot.vtk), so both give the same bytes.
#pragma once

#include <string>

#include "shearcell/core/simulation.h"

namespace shearcell::proto {

/// Legacy VTK POLYDATA: points at grain centres (z = 0) with radius, velocity, omega and
/// kind (0 flowing, 1 fixed wall, 2 moving wall) as point data; one 2-point line per closed
/// contact (grain rows i < j) with normal_force, tangential_force and sliding (0/1) as cell
/// data (zeros on the vertex cells, which come first). The title line carries
/// "t=... strain=... H=... L=..." (H: y of the top wall's centres, L: periodic length).
std::string vtk_snapshot(const Simulation& sim);

/// The same grains and contacts as VTK XML UnstructuredGrid (snapshot.vtu, ASCII), which
/// every VTK reader opens, meshio included: one vertex cell per grain, then one line cell per
/// contact, with the same point and cell data; time, strain, H and L as field data.
std::string vtu_snapshot(const Simulation& sim);

}  // namespace shearcell::proto
