// Fuzz target: the live control change, a JSON merge patch (RFC 7396) of a run's setpoints,
// as PATCH /v1/runs/<id> and patch/v1 apply it (RunEngine::patch_control calls merge_control).
// The bytes are the patch's text, read as the ZeroMQ body frame is (parse_frame_json), then
// merged into three current controls: the default (inertial_number set), one with
// wall_velocity set, one with gravity.
//
// Invariants, each an abort when broken:
//  - reading the text returns a document or throws ProtoError(invalid_argument);
//  - merge_control returns or throws ProtoError(invalid_argument) whose message starts with
//    "control" (run.h: it names the key);
//  - a returned control is one a run can take (proto/control.schema.json): pressure in
//    [1e-12, 1e12],
//    gravity >= 0, all finite, exactly one of wall_velocity and inertial_number, the latter
//    in [1e-6, 1];
//  - merge-patch semantics: a key the patch leaves out keeps its value, a number given is
//    taken exactly;
//  - control_from_json(control_to_json(c)) == c, and merging c's own document changes nothing.
#include <cmath>
#include <cstdint>
#include <string>
#include <string_view>

#include "fuzz_check.h"
#include "shearcell/proto/run.h"
#include "zmq_envelope.h"

using nlohmann::json;
using shearcell::fuzz::fail;
using shearcell::fuzz::fail_escaped;
namespace proto = shearcell::proto;

namespace {

void check_control(const proto::Control& c, const std::string& context) {
  const bool ok = std::isfinite(c.pressure) && c.pressure >= 1e-12 && c.pressure <= 1e12 &&
                  std::isfinite(c.gravity) &&
                  c.gravity >= 0 && (c.wall_velocity.has_value() != c.inertial_number.has_value()) &&
                  (!c.wall_velocity || std::isfinite(*c.wall_velocity)) &&
                  (!c.inertial_number || (*c.inertial_number >= 1e-6 && *c.inertial_number <= 1));
  if (!ok) fail("merge_control returned a control no run can take: " + context);
}

// Where the patch gives `key` a number, the result holds exactly that number.
void check_taken(const json& patch, const char* key, std::optional<double> value,
                 const std::string& context) {
  if (!patch.contains(key) || !patch[key].is_number()) return;
  if (!value || *value != patch[key].get<double>()) {
    fail(std::string("merge_control did not take ") + key + ": " + context);
  }
}

void check_merge(const proto::Control& current, const json& patch) {
  proto::Control c;
  try {
    c = proto::merge_control(current, patch);
  } catch (const proto::ProtoError& e) {
    if (e.code() != proto::ErrorCode::invalid_argument ||
        std::string_view(e.what()).substr(0, 7) != "control") {
      fail(std::string("merge_control refused with code ") +
           std::string(proto::code_name(e.code())) + ", not naming the key: " + e.what());
    }
    return;
  } catch (const std::exception& e) {
    fail_escaped("merge_control", e);
  }
  const json written = proto::control_to_json(c);
  const std::string context = patch.dump() + " -> " + written.dump();
  check_control(c, context);
  if (!patch.contains("pressure") && c.pressure != current.pressure) {
    fail("pressure changed although the patch leaves it out: " + context);
  }
  if (!patch.contains("gravity") && c.gravity != current.gravity) {
    fail("gravity changed although the patch leaves it out: " + context);
  }
  if (!patch.contains("wall_velocity") && !patch.contains("inertial_number") &&
      (c.wall_velocity != current.wall_velocity || c.inertial_number != current.inertial_number)) {
    fail("the shear setpoint changed although the patch leaves it out: " + context);
  }
  check_taken(patch, "pressure", c.pressure, context);
  check_taken(patch, "gravity", c.gravity, context);
  check_taken(patch, "wall_velocity", c.wall_velocity, context);
  check_taken(patch, "inertial_number", c.inertial_number, context);
  try {
    if (!(proto::control_from_json(written) == c)) fail("control_to_json does not read back: " + context);
    if (!(proto::merge_control(c, written) == c)) {
      fail("merging a control's own document changes it: " + context);
    }
  } catch (const std::exception& e) {
    fail(std::string("a merged control does not read back: ") + e.what() + ": " + context);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  json patch;
  try {
    patch = shearcell::server::zmq_envelope::parse_frame_json(
        std::string_view(reinterpret_cast<const char*>(data), size), "control");
  } catch (const proto::ProtoError& e) {
    if (e.code() != proto::ErrorCode::invalid_argument) fail(e.what());
    return 0;
  } catch (const std::exception& e) {
    fail_escaped("parse_frame_json", e);
  }
  proto::Control with_velocity;
  with_velocity.wall_velocity = 2.0;
  with_velocity.inertial_number.reset();
  proto::Control with_gravity;
  with_gravity.gravity = 0.5;
  with_gravity.pressure = 3.0;
  for (const proto::Control& current : {proto::Control{}, with_velocity, with_gravity}) {
    check_merge(current, patch);
  }
  return 0;
}
