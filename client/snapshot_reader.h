// Reads back the legacy VTK snapshots that proto::vtk_snapshot (proto/snapshot_vtk.h)
// writes: grains, the contact network and the cell size. Only what that writer produces is understood
// (ASCII POLYDATA with VERTICES, LINES, POINT_DATA, CELL_DATA); anything else is an error
// that names the file, the line and what was expected, so a truncated or hand-edited file
// never turns into a silently wrong picture.
#pragma once

#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <vector>

namespace shearcell::client {

/// A snapshot file that is missing, truncated or not in the expected format.
class SnapshotError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// One closed contact between grain rows i < j. N and T as in MeasuredContact.
struct SnapshotContact {
  std::uint32_t i = 0, j = 0;
  double normal = 0, tangential = 0;
  bool sliding = false;
};

/// Grains as columns, in the simulation's row order. Lengths in mean diameters.
struct Snapshot {
  double time = 0, strain = 0;
  double length = 0;  ///< L, the periodic length along x
  double height = 0;  ///< H, y of the top wall's grain centres (the bottom wall's are at 0)
  std::vector<double> x, y, radius, vx, vy, omega;
  std::vector<int> kind;  ///< 0 flowing, 1 fixed wall, 2 moving wall
  std::vector<SnapshotContact> contacts;

  std::size_t size() const { return x.size(); }
};

/// Throws SnapshotError. A snapshot without a LINES section (written before contacts were
/// stored) reads with no contacts.
Snapshot read_vtk_snapshot(const std::filesystem::path& path);

}  // namespace shearcell::client
