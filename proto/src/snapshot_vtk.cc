#include "shearcell/proto/snapshot_vtk.h"

#include <sstream>
#include <vector>

#include "shearcell/core/contact_measurement.h"

namespace shearcell::proto {

std::string vtk_snapshot(const Simulation& sim) {
  const GrainState& g = sim.grains();
  const std::size_t n = g.size();
  std::vector<MeasuredContact> contacts;
  measure_contacts(sim, contacts);
  const std::size_t m = contacts.size();
  std::ostringstream out;
  out.precision(17);
  out << "# vtk DataFile Version 3.0\n"
      << "shearcell snapshot t=" << sim.time() << " strain=" << sim.shear_strain()
      << " H=" << sim.walls().height << " L=" << sim.length() << "\nASCII\nDATASET POLYDATA\n";
  out << "POINTS " << n << " double\n";
  for (std::size_t i = 0; i < n; ++i) out << g.x[i] << ' ' << g.y[i] << " 0\n";
  out << "VERTICES " << n << ' ' << 2 * n << '\n';
  for (std::size_t i = 0; i < n; ++i) out << "1 " << i << '\n';
  // A contact is a line between the two centres as stored, so one that crosses x = 0 or
  // x = L spans the whole box in ParaView; the branch vector is the minimum image. An empty
  // LINES section is left out: not every legacy reader accepts "LINES 0 0".
  if (m > 0) {
    out << "LINES " << m << ' ' << 3 * m << '\n';
    for (const MeasuredContact& c : contacts) out << "2 " << c.first << ' ' << c.second << '\n';
  }
  out << "POINT_DATA " << n << "\nSCALARS radius double 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << g.radius[i] << '\n';
  out << "VECTORS velocity double\n";
  for (std::size_t i = 0; i < n; ++i) out << g.vx[i] << ' ' << g.vy[i] << " 0\n";
  out << "SCALARS omega double 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << g.omega[i] << '\n';
  out << "SCALARS kind int 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << (i < g.flowing ? 0 : i < g.top_begin ? 1 : 2) << '\n';
  // Legacy VTK numbers cells vertices first, then lines: the n vertex cells get zeros.
  out << "CELL_DATA " << n + m << "\nSCALARS normal_force double 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << "0\n";
  for (const MeasuredContact& c : contacts) out << c.normal << '\n';
  out << "SCALARS tangential_force double 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << "0\n";
  for (const MeasuredContact& c : contacts) out << c.tangential << '\n';
  out << "SCALARS sliding int 1\nLOOKUP_TABLE default\n";
  for (std::size_t i = 0; i < n; ++i) out << "0\n";
  for (const MeasuredContact& c : contacts) out << (c.sliding ? 1 : 0) << '\n';
  return out.str();
}

}  // namespace shearcell::proto
