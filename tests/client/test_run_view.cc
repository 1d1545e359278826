// How the CLI shows a run's progress to its end (client/run_view.h: RunProgress, RunEta), the
// one piece watch, submit --wait and simulate draw their progress from.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "run_view.h"

namespace shearcell::client {
namespace {

using nlohmann::json;

json run_with(double shear_strain, double max_time) {
  return {{"spec", {{"scene", {{"run", {{"shear_strain", shear_strain}, {"max_time", max_time}}}}}}}};
}

// A run ends at run.shear_strain or run.max_time, whichever is reached first: a jammed wall
// (no strain, the time going on) is far along by its time, a flowing one by its strain.
TEST(RunProgress, FollowsWhicheverEndComesFirst) {
  const json run = run_with(40, 300);
  const json jammed = {{"strain", 0.02}, {"statistics", {{"shear_time", 150.0}}}};
  const RunProgress j = RunProgress::of(run, jammed);
  EXPECT_TRUE(j.timed());
  EXPECT_DOUBLE_EQ(j.fraction(), 0.5);
  EXPECT_EQ(j.text(), "strain 0.02 / 40, time 150 / 300");

  const json flowing = {{"strain", 30.0}, {"statistics", {{"shear_time", 60.0}}}};
  EXPECT_DOUBLE_EQ(RunProgress::of(run, flowing).fraction(), 0.75);
  EXPECT_DOUBLE_EQ(RunProgress::of(run, flowing, 36.0).fraction(), 0.9) << "a later sample";
  EXPECT_DOUBLE_EQ(RunProgress::of(run, flowing, 10.0).strain, 30.0) << "never backwards";

  // Without run.max_time (0: no limit) only the strain counts.
  const RunProgress untimed = RunProgress::of(run_with(40, 0), jammed);
  EXPECT_FALSE(untimed.timed());
  EXPECT_DOUBLE_EQ(untimed.fraction(), 0.0005);
  EXPECT_EQ(untimed.text(), "strain 0.02 / 40");
}

// The time left is to the end reached first: here the strain advances 0.1 a second (390 s to
// go) and the time 10 a second (5 s to go).
TEST(RunEta, IsTheTimeToTheFirstEnd) {
  const json run = run_with(40, 300);
  RunEta eta;
  for (int t = 0; t <= 10; ++t) {
    const json status = {{"strain", 0.1 * t}, {"statistics", {{"shear_time", 150.0 + 10 * t}}}};
    eta.observe(RunProgress::of(run, status), t);
  }
  const json now = {{"strain", 1.0}, {"statistics", {{"shear_time", 250.0}}}};
  ASSERT_TRUE(eta.seconds_left(RunProgress::of(run, now)));
  EXPECT_NEAR(*eta.seconds_left(RunProgress::of(run, now)), 5.0, 1e-9);
  EXPECT_NEAR(*eta.seconds_left(RunProgress::of(run_with(40, 0), now)), 390.0, 1e-9);
  EXPECT_NEAR(*eta.seconds_to_strain(2.0), 10.0, 1e-9);
}

}  // namespace
}  // namespace shearcell::client
