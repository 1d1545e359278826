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
  for (std::size_t i = 0; i < n; ++i) out << g.kind(i) << '\n';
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

namespace {

/// One <DataArray> of ASCII values, `emit(i, out)` writing the i-th tuple.
template <typename Emit>
void data_array(std::ostringstream& out, const char* type, const char* name, int components,
                std::size_t count, Emit emit) {
  out << "        <DataArray type=\"" << type << "\"";
  if (name[0] != '\0') out << " Name=\"" << name << "\"";
  if (components > 1) out << " NumberOfComponents=\"" << components << "\"";
  out << " format=\"ascii\">\n";
  for (std::size_t i = 0; i < count; ++i) {
    emit(i, out);
    out << '\n';
  }
  out << "        </DataArray>\n";
}

}  // namespace

std::string vtu_snapshot(const Simulation& sim) {
  const GrainState& g = sim.grains();
  const std::size_t n = g.size();
  std::vector<MeasuredContact> contacts;
  measure_contacts(sim, contacts);
  const std::size_t m = contacts.size();
  std::ostringstream out;
  out.precision(17);
  out << "<?xml version=\"1.0\"?>\n"
      << "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" "
         "header_type=\"UInt64\">\n  <UnstructuredGrid>\n    <FieldData>\n";
  const std::pair<const char*, double> fields[] = {{"time", sim.time()},
                                                   {"strain", sim.shear_strain()},
                                                   {"height", sim.walls().height},
                                                   {"length", sim.length()}};
  for (const auto& [name, value] : fields)
    out << "      <DataArray type=\"Float64\" Name=\"" << name
        << "\" NumberOfTuples=\"1\" format=\"ascii\">" << value << "</DataArray>\n";
  out << "    </FieldData>\n    <Piece NumberOfPoints=\"" << n << "\" NumberOfCells=\"" << n + m
      << "\">\n      <PointData>\n";
  data_array(out, "Float64", "radius", 1, n, [&](std::size_t i, auto& o) { o << g.radius[i]; });
  data_array(out, "Float64", "velocity", 3, n,
             [&](std::size_t i, auto& o) { o << g.vx[i] << ' ' << g.vy[i] << " 0"; });
  data_array(out, "Float64", "omega", 1, n, [&](std::size_t i, auto& o) { o << g.omega[i]; });
  data_array(out, "Int32", "kind", 1, n, [&](std::size_t i, auto& o) { o << g.kind(i); });
  out << "      </PointData>\n      <CellData>\n";
  // Cells are the n grains' vertices, then the contacts' lines: zeros on the vertices.
  const auto contact_value = [&](auto value) {
    return [&, value](std::size_t i, auto& o) {
      if (i < n)
        o << 0;
      else
        o << value(contacts[i - n]);
    };
  };
  data_array(out, "Float64", "normal_force", 1, n + m,
             contact_value([](const MeasuredContact& c) { return c.normal; }));
  data_array(out, "Float64", "tangential_force", 1, n + m,
             contact_value([](const MeasuredContact& c) { return c.tangential; }));
  data_array(out, "Int32", "sliding", 1, n + m,
             contact_value([](const MeasuredContact& c) { return c.sliding ? 1 : 0; }));
  out << "      </CellData>\n      <Points>\n";
  data_array(out, "Float64", "", 3, n,
             [&](std::size_t i, auto& o) { o << g.x[i] << ' ' << g.y[i] << " 0"; });
  out << "      </Points>\n      <Cells>\n";
  data_array(out, "Int64", "connectivity", 1, n + m, [&](std::size_t i, auto& o) {
    if (i < n)
      o << i;
    else
      o << contacts[i - n].first << ' ' << contacts[i - n].second;
  });
  data_array(out, "Int64", "offsets", 1, n + m,
             [&](std::size_t i, auto& o) { o << (i < n ? i + 1 : n + 2 * (i - n + 1)); });
  data_array(out, "UInt8", "types", 1, n + m,
             [&](std::size_t i, auto& o) { o << (i < n ? 1 : 3); });  // VTK_VERTEX, VTK_LINE
  out << "      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n";
  return out.str();
}

}  // namespace shearcell::proto
