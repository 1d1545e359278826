#include "output_writers.h"

#include <fcntl.h>
#include <unistd.h>

#include <cstdio>
#include <sstream>
#include <stdexcept>

#include "shearcell/core/contact_measurement.h"

namespace shearcell::client {

void write_file_atomically(const std::filesystem::path& path, const std::string& content) {
  const std::filesystem::path temporary = path.string() + ".tmp";
  const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  if (fd < 0) throw std::runtime_error("cannot write " + temporary.string());
  std::size_t written = 0;
  while (written < content.size()) {
    const ssize_t n = ::write(fd, content.data() + written, content.size() - written);
    if (n <= 0) {
      ::close(fd);
      throw std::runtime_error("write failed on " + temporary.string());
    }
    written += static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0 || ::close(fd) != 0)
    throw std::runtime_error("cannot flush " + temporary.string());
  std::filesystem::rename(temporary, path);
}

void write_json(const std::filesystem::path& path, const nlohmann::json& document) {
  write_file_atomically(path, document.dump(2) + "\n");
}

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
  for (std::size_t i = 0; i < n; ++i)
    out << (i < g.flowing ? 0 : i < g.top_begin ? 1 : 2) << '\n';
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

std::string time_series_header() {
  // Units: d (mean diameter), m (mean mass), tau (the scene's time unit).
  return "time[tau],phase,shear_strain,height[d],wall_pressure[m/tau^2],"
         "wall_shear_stress[m/tau^2],kinetic_energy[m*d^2/tau^2],solid_fraction,contacts,"
         "bulk_solid_fraction,bulk_friction,coordination,steady\n";
}

std::string time_series_row(const Sample& s) {
  char line[512];
  std::snprintf(line, sizeof line,
                "%.10g,%s,%.10g,%.10g,%.10g,%.10g,%.10g,%.10g,%zu,%.8g,%.8g,%.8g,%s\n", s.time,
                s.phase == 0 ? "compression" : "shear", s.strain, s.height, s.wall_pressure,
                s.wall_shear_stress, s.kinetic_energy, s.solid_fraction, s.contacts,
                s.bulk_solid_fraction, s.bulk_friction, s.coordination, s.steady);
  return line;
}

Sample take_sample(const Simulation& sim) {
  return {sim.time(),
          sim.shear_strain(),
          sim.walls().height,
          sim.wall_pressure(),
          sim.wall_shear_stress(),
          sim.kinetic_energy(),
          sim.solid_fraction(),
          sim.contact_count(),
          static_cast<int>(sim.phase())};
}

}  // namespace shearcell::client
