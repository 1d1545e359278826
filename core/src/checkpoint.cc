#include "shearcell/core/checkpoint.h"

#include <cstring>
#include <istream>
#include <ostream>
#include <string>
#include <type_traits>

#include "byte_stream.h"
#include "shearcell/core/simulation.h"

namespace shearcell {

namespace {

constexpr char kMagic[8] = {'S', 'H', 'E', 'A', 'R', 'C', 'K', 'P'};

}  // namespace

// Both directions list the fields once, in the same order.
struct CheckpointAccess {
  template <typename Sim>
  static void fields(Sim& s, std::uint32_t version, auto&& io) {
    auto& m = s.material_;
    io(m.friction), io(m.restitution), io(m.stiffness_ratio), io(m.kappa),
        io(m.clip_attractive_normal_force);
    auto& n = s.numerics_;
    io(n.integrator), io(n.time_step), io(n.skin), io(n.pressure_damping), io(n.max_overlap);
    auto& c = s.contact_;
    io(c.normal_stiffness), io(c.tangential_stiffness), io(c.friction), io(c.damping_factor),
        io(c.clip_attractive);
    io(s.integrator_), io(s.length_), io(s.normal_stiffness_), io(s.pressure_damping_), io(s.dt_),
        io(s.tau_c_), io(s.time_), io(s.step_), io(s.pressure_control_), io(s.friction_enabled_),
        io(s.contacts_), io(s.max_overlap_), io(s.top_wall_damping_), io(s.seed_);
    auto& p = s.prep_;
    io(p.def.kind), io(p.def.deposit_solid_fraction), io(p.def.shear_inertial_number),
        io(p.def.pressure_tolerance), io(p.def.window), io(p.def.max_time), io(p.def.affine_start),
        io(p.phase), io(p.window_pressure_sum), io(p.window_steps), io(p.shear_start_time),
        io(p.shear_strain), io(p.converged);
    auto& sp = s.setpoints_;
    io(sp.pressure), io(sp.wall_velocity), io(sp.gravity), io(sp.inertial_number_target),
        io(sp.inertial_number);
    auto& w = s.walls_;
    io(w.has_bottom), io(w.has_top), io(w.height), io(w.height_rate), io(w.offset), io(w.velocity),
        io(w.top_force_x), io(w.top_force_y), io(w.bottom_force_x), io(w.bottom_force_y);
    io(s.top_reference_x_);
    auto& g = s.grains_;
    io(g.flowing), io(g.bottom_begin), io(g.top_begin);
    for (auto* column : g.columns()) io(*column);
    auto& l = s.pairs_;
    io(l.first), io(l.second), io(l.tangential_displacement), io(l.reference_x), io(l.reference_y),
        io(l.skin), io(l.builds);
    if (version >= 2) io(l.reference_offset), io(l.reference_height), io(l.max_contact_distance);
    // Version 3: stress control (the drive, its setpoints, the wall's inertia and the
    // integrators' state of its x motion).
    if (version >= 3) {
      io(n.wall_mass), io(s.wall_mass_), io(sp.drive), io(sp.shear_stress), io(sp.stress_ratio),
          io(w.acceleration), io(w.jerk);
    }
  }
};

void Simulation::save(std::ostream& out) const {
  bytes::Writer payload;
  CheckpointAccess::fields(*this, kCheckpointVersion, [&](const auto& v) { payload(v); });
  bytes::Writer frame;
  frame.raw(std::string_view(kMagic, sizeof kMagic));
  frame(kCheckpointVersion);
  frame(static_cast<std::uint64_t>(payload.bytes().size()));
  frame.raw(payload.bytes());
  frame(bytes::checksum(payload.bytes()));
  out.write(frame.bytes().data(), static_cast<std::streamsize>(frame.bytes().size()));
  if (!out) throw CheckpointError("could not write checkpoint");
}

std::unique_ptr<Simulation> Simulation::load(std::istream& in) {
  char magic[sizeof kMagic];
  in.read(magic, sizeof magic);
  if (!in || std::memcmp(magic, kMagic, sizeof kMagic) != 0)
    throw CheckpointError("not a shearcell checkpoint (bad magic)");
  bytes::Reader head(bytes::StreamSource(in), "checkpoint");
  std::uint32_t version = 0;
  head(version);
  if (version < kOldestCheckpointVersion || version > kCheckpointVersion)
    throw CheckpointError("checkpoint format version " + std::to_string(version) +
                          " is not supported (this build reads version " +
                          std::to_string(kCheckpointVersion) + ")");
  std::uint64_t size = 0;
  head(size);
  if (size > (std::uint64_t{1} << 40)) throw CheckpointError("checkpoint is truncated");
  std::string payload(size, '\0');
  in.read(payload.data(), static_cast<std::streamsize>(size));
  std::uint64_t checksum = 0;
  if (!in) throw CheckpointError("checkpoint is truncated");
  head(checksum);
  if (bytes::checksum(payload) != checksum)
    throw CheckpointError("checkpoint is corrupt (checksum mismatch)");

  std::unique_ptr<Simulation> sim(new Simulation());
  bytes::Reader r(bytes::StringSource(payload), "checkpoint");
  CheckpointAccess::fields(*sim, version, [&](auto& v) { r(v); });
  if (!r.at_end()) throw CheckpointError("checkpoint has trailing bytes");
  if (version < 2) sim->pairs_.reference_x.clear();  // no build offset: rebuild at once
  if (version < 3) {  // velocity control, the only one then; the default wall mass
    sim->setpoints_.drive = sim->setpoints_.inertial_number_target ? WallDrive::inertial_number
                                                                   : WallDrive::wall_velocity;
    sim->wall_mass_ = sim->numerics_.wall_mass * top_wall_grain_mass(sim->grains_);
  }
  return sim;
}

}  // namespace shearcell
