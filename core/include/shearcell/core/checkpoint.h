// Checkpoint format: "SHEARCKP", format version (u32), payload, FNV-1a 64 of the payload.
// All numbers little-endian, doubles as their IEEE-754 bits, so restoring reproduces the
// run bit for bit. Simulation::save / Simulation::load are the entry points; a file that is
// truncated, corrupt or of an unknown version is refused with CheckpointError.
// Version 2 adds the wall offset and height of the neighbour list's last build; a version 1
// checkpoint still loads, and its list is rebuilt at the first step. Version 3 adds stress
// control: the wall's drive and shear-stress setpoints, its mass and the acceleration and jerk
// of its x motion (appended at the end of the payload); versions 1 and 2 load as velocity
// control with the default wall mass.
#pragma once

#include <cstdint>
#include <stdexcept>

namespace shearcell {

inline constexpr std::uint32_t kCheckpointVersion = 3;
inline constexpr std::uint32_t kOldestCheckpointVersion = 1;

class CheckpointError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace shearcell
