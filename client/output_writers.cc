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

}  // namespace shearcell::client
