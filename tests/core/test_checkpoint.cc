// Checkpoints hold the whole state: restoring and continuing gives the same trajectory,
// bit for bit, as never stopping; damaged files are refused, never half-read.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <sstream>

#include "shearcell/core/checkpoint.h"
#include "shearcell/core/simulation.h"

namespace shearcell {
namespace {

SimulationDef small_run(IntegratorKind integrator, PreparationKind preparation) {
  SimulationDef def;
  def.seed = 5;
  def.grains.count = 200;
  def.cell.length = 15;
  def.control.inertial_number = 0.1;
  def.preparation.kind = preparation;
  def.preparation.window = 1.0;
  def.numerics.integrator = integrator;
  return def;
}

std::string save(const Simulation& sim) {
  std::ostringstream out;
  sim.save(out);
  return out.str();
}

class CheckpointRoundTrip
    : public ::testing::TestWithParam<std::tuple<IntegratorKind, PreparationKind>> {};

TEST_P(CheckpointRoundTrip, ContinuesBitForBit) {
  const auto [integrator, preparation] = GetParam();
  Simulation straight(small_run(integrator, preparation));
  Simulation stopped(small_run(integrator, preparation));
  // Stop during compression, then again just after the phase change to shear.
  for (int stop = 0; stop < 2; ++stop) {
    if (stop == 0) {
      straight.advance(20000);
      stopped.advance(20000);
    } else {
      while (straight.phase() == Phase::compression) straight.step(), stopped.step();
      straight.advance(2000);
      stopped.advance(2000);
    }
    const std::string bytes = save(stopped);
    std::istringstream in(bytes);
    std::unique_ptr<Simulation> restored = Simulation::load(in);
    EXPECT_EQ(restored->state_hash(), stopped.state_hash());
    EXPECT_EQ(save(*restored), bytes);
    restored->advance(5000);
    straight.advance(5000);
    stopped.advance(5000);
    EXPECT_EQ(restored->state_hash(), straight.state_hash());
    EXPECT_EQ(stopped.state_hash(), straight.state_hash());
  }
  EXPECT_EQ(straight.phase(), Phase::shear);
  EXPECT_GT(straight.shear_strain(), 0.0);
}

INSTANTIATE_TEST_SUITE_P(
    IntegratorsAndPreparations, CheckpointRoundTrip,
    ::testing::Combine(::testing::Values(IntegratorKind::gear3, IntegratorKind::velocity_verlet),
                       ::testing::Values(PreparationKind::loose, PreparationKind::dense)));

TEST(Checkpoint, RestoredRunKeepsControlChanges) {
  Simulation sim(small_run(IntegratorKind::gear3, PreparationKind::loose));
  sim.advance(1000);
  sim.set_pressure(1.5);
  sim.set_gravity(0.1);
  std::istringstream in(save(sim));
  auto restored = Simulation::load(in);
  EXPECT_EQ(restored->setpoints().pressure, 1.5);
  EXPECT_EQ(restored->setpoints().gravity, 0.1);
}

TEST(Checkpoint, RefusesCorruptTruncatedAndForeignFiles) {
  Simulation sim(small_run(IntegratorKind::gear3, PreparationKind::loose));
  sim.advance(100);
  const std::string good = save(sim);

  std::string flipped = good;
  flipped[flipped.size() / 2] ^= 0x40;
  std::istringstream corrupt(flipped);
  EXPECT_THROW(Simulation::load(corrupt), CheckpointError);

  std::istringstream truncated(good.substr(0, good.size() - 9));
  EXPECT_THROW(Simulation::load(truncated), CheckpointError);

  std::string other_version = good;
  other_version[8] = 99;
  std::istringstream foreign(other_version);
  try {
    Simulation::load(foreign);
    FAIL() << "version 99 accepted";
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("version 99"), std::string::npos) << e.what();
  }

  std::istringstream not_a_checkpoint(std::string("{\"json\": true}"));
  EXPECT_THROW(Simulation::load(not_a_checkpoint), CheckpointError);
}

// A checkpoint of an older format version: this build's payload without its last
// `dropped` bytes, framed as `version`.
std::string older_checkpoint(const std::string& current, std::uint32_t version,
                             std::size_t dropped) {
  // Layout: magic (8), version (4), payload size (8), payload, FNV-1a 64 of the payload (8).
  std::uint64_t size = 0;
  std::memcpy(&size, current.data() + 12, 8);
  const std::string payload = current.substr(20, size - dropped);
  std::uint64_t hash = 1469598103934665603ull;
  for (const unsigned char c : payload) hash = (hash ^ c) * 1099511628211ull;
  const std::uint64_t old_size = payload.size();
  std::string old = current.substr(0, 8);
  old.append(reinterpret_cast<const char*>(&version), 4);
  old.append(reinterpret_cast<const char*>(&old_size), 8);
  old += payload;
  old.append(reinterpret_cast<const char*>(&hash), 8);
  return old;
}

// Version 3 appended the stress control's part: the wall mass (numerics and absolute, two
// doubles), the drive (one byte), S and S/P, the wall's acceleration and jerk (four doubles).
constexpr std::size_t kVersion3Bytes = 8 + 8 + 1 + 4 * 8;
// Version 2 appended the list's build offset, height and largest contact distance.
constexpr std::size_t kVersion2Bytes = 3 * 8;

TEST(Checkpoint, VersionOneStillLoadsAndRebuildsItsNeighbourList) {
  // A version 1 checkpoint (written before the list kept its build's wall offset, height
  // and largest contact distance: three doubles at the end of the payload) loads; its list
  // is rebuilt at the first step, and the run goes on from the same grains.
  Simulation sim(small_run(IntegratorKind::gear3, PreparationKind::loose));
  sim.advance(300);
  std::istringstream in(older_checkpoint(save(sim), 1, kVersion3Bytes + kVersion2Bytes));
  const auto loaded = Simulation::load(in);
  EXPECT_EQ(loaded->grains().x, sim.grains().x);
  EXPECT_EQ(loaded->pairs().tangential_displacement, sim.pairs().tangential_displacement);
  const std::uint64_t builds = loaded->pairs().builds;
  loaded->step();
  EXPECT_EQ(loaded->pairs().builds, builds + 1) << "rebuilt at once";
  loaded->advance(200);
  EXPECT_TRUE(std::isfinite(loaded->kinetic_energy()));
}

TEST(Checkpoint, VersionTwoLoadsAsVelocityControlAndContinuesBitForBit) {
  // A version 2 checkpoint (before stress control) is a velocity-controlled run: it loads
  // with its drive, the default wall mass, and continues exactly as this build's own.
  Simulation sim(small_run(IntegratorKind::gear3, PreparationKind::loose));
  sim.advance(300);
  const std::string v3 = save(sim);
  std::istringstream in(older_checkpoint(v3, 2, kVersion3Bytes));
  const auto loaded = Simulation::load(in);
  EXPECT_EQ(loaded->setpoints().drive, WallDrive::inertial_number);
  EXPECT_EQ(loaded->wall_mass(), sim.wall_mass());
  EXPECT_EQ(save(*loaded), v3);
  loaded->advance(500);
  sim.advance(500);
  EXPECT_EQ(loaded->state_hash(), sim.state_hash());
}

TEST(Determinism, SameSeedSameTrajectoryOtherSeedOther) {
  Simulation a(small_run(IntegratorKind::gear3, PreparationKind::loose));
  Simulation b(small_run(IntegratorKind::gear3, PreparationKind::loose));
  SimulationDef other = small_run(IntegratorKind::gear3, PreparationKind::loose);
  other.seed = 6;
  Simulation c(other);
  a.advance(3000);
  b.advance(3000);
  c.advance(3000);
  EXPECT_EQ(a.state_hash(), b.state_hash());
  EXPECT_NE(a.state_hash(), c.state_hash());
}

}  // namespace
}  // namespace shearcell
