// A run as a resource of the daemon (format "shearcell/run/v1"): metadata, spec (the scene
// plus a control block of setpoints) and status, in the style of Kubernetes objects, so that
// REST, ZeroMQ, the store and the CLI pass the same document around. The stable error codes
// shared by REST (application/problem+json) and ZeroMQ replies are here too.
// JSON Schemas: proto/run.schema.json, proto/control.schema.json; see proto/DAEMON.md.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "shearcell/proto/scene.h"

namespace shearcell::proto {

inline constexpr std::string_view kRunFormat = "shearcell/run/v1";
/// Version of the daemon protocol (REST under /v1 and the ZeroMQ envelopes).
inline constexpr int kProtocolMajor = 1;
inline constexpr int kProtocolMinor = 0;
/// The "protocol" of every ZeroMQ envelope header: "shearcell/<major>.<minor>".
inline constexpr std::string_view kProtocol = "shearcell/1.0";

enum class RunState : std::uint8_t { pending, running, paused, succeeded, failed, cancelled };

/// "PENDING", "RUNNING", ... as written in JSON.
std::string_view state_name(RunState s);
std::optional<RunState> parse_state(std::string_view name);  ///< case-insensitive
bool is_terminal(RunState s);  ///< succeeded, failed, cancelled

/// Setpoints a client may change while a run goes on (PATCH merges into this): the core's one
/// control type (core/definition.h). Exactly one of wall_velocity and inertial_number is set
/// in every document; a default Control equals control_of(Scene{}).
using Control = ControlDef;

struct RunMetadata {
  std::string id;                             ///< "r-" + 12 lowercase hex digits
  std::map<std::string, std::string> labels;  ///< rules: check_labels()
  std::string create_time;                    ///< RFC 3339, UTC
  std::uint64_t generation = 1;               ///< bumped by every accepted control change
  /// The client's idempotency key: empty, or 1 to 128 characters of [A-Za-z0-9_.:-].
  std::string request_id;
};

struct RunSpec {
  Scene scene;
  Control control;  ///< the current setpoints; starts as the scene's control block
  /// The request that set `control` (ControlChange::source), null while it is the scene's.
  nlohmann::json control_source;
};

/// A condition in the Kubernetes sense. type "SteadyState": status "True" once the monitor is
/// steady (since_strain set), "False" while transient, "Unknown" before the first window.
/// Empty strings and an absent since_strain are left out of the JSON.
struct Condition {
  std::string type;
  std::string status = "Unknown";      ///< "True", "False" or "Unknown"
  std::optional<double> since_strain;  ///< shear strain where the steady part began
  std::string reason, message;         ///< reason: CamelCase word; message: for people
  std::string last_transition_time;    ///< RFC 3339, UTC
  /// StorageFull: the file that could not be written, and the OS's (or SQLite's) reason.
  std::string path, os_error;
  bool operator==(const Condition&) const = default;
};

/// Where a run executes (the daemon's --executor): empty kind until one takes it.
struct ExecutorStatus {
  std::string kind;           ///< "threads", "process" or "slurm"
  std::uint64_t attempt = 0;  ///< workers started for the run so far (1 for the first)
  std::string job_id;         ///< the Slurm job (slurm); empty otherwise
  std::int64_t pid = 0;       ///< the worker process (process, slurm once connected); 0: none
  std::string host;           ///< the worker's host name, once connected
  bool operator==(const ExecutorStatus&) const = default;
};

struct RunStatus {
  RunState state = RunState::pending;
  std::uint64_t step = 0;
  double time = 0;           ///< simulated time
  double strain = 0;         ///< shear strain since shearing began
  std::string phase = "compression";  ///< "compression" or "shear"
  std::uint64_t observed_generation = 0;  ///< generation of the setpoints the run now uses
  double steps_per_second = 0;
  std::vector<Condition> conditions;
  /// Latest averaged observables (observables_to_json, format shearcell/observables/v1), or null.
  nlohmann::json observables;
  /// {"steady_state", "precision"} as in summary.json, or null before shearing.
  nlohmann::json statistics;
  /// {"software", "host"} of the build and machine that run it (proto/provenance.h), or null
  /// before a worker took it.
  nlohmann::json provenance;
  ExecutorStatus executor;           ///< left out of JSON while kind is empty
  std::string error;                 ///< why the run FAILED; empty otherwise (left out of JSON)
  std::string start_time, end_time;  ///< RFC 3339, UTC; empty until then (left out of JSON)
};

struct Run {
  RunMetadata metadata;
  RunSpec spec;
  RunStatus status;
};

/// The whole resource as JSON (format kRunFormat), and back: run_to_json(run_from_json(j)) == j
/// for every document run_to_json writes. run_from_json throws ProtoError (invalid_argument)
/// naming the key path on a malformed document ("metadata.id: ...", "spec.scene.grains.count:
/// ..."); unknown keys are refused at every level.
/// The current UTC time as the run resource writes times: "2026-12-12T14:03:34.123Z".
std::string utc_now_rfc3339();

nlohmann::json run_to_json(const Run& run);
Run run_from_json(const nlohmann::json& j);

/// The "status" object of a run document alone (the body of state/v1 messages), and back.
nlohmann::json status_to_json(const RunStatus& s);
RunStatus status_from_json(const nlohmann::json& j);

/// {"pressure", "gravity", and whichever of "wall_velocity" / "inertial_number" is set}.
nlohmann::json control_to_json(const Control& c);
/// A complete control block (proto/control.schema.json): pressure and gravity, and exactly one
/// of wall_velocity and inertial_number. Throws ProtoError(invalid_argument) naming the key.
Control control_from_json(const nlohmann::json& j);
/// Merge-patch (RFC 7396) of `patch` into `current`: absent keys keep their value; setting
/// wall_velocity clears inertial_number and the reverse; null is refused for pressure and
/// gravity. Checks ranges as the scene reader does. Throws ProtoError(invalid_argument)
/// naming the key ("control.pressure: must be > 0, got -1").
Control merge_control(const Control& current, const nlohmann::json& patch);
/// The control block of a scene (its control.* keys).
Control control_of(const Scene& scene);

/// One entry of a run's control history (control.log, the control/v1 message and
/// summary.json's control.history): the setpoints that took effect at `step`, their
/// generation, and the request that asked for them. `source` is an object with "via": "scene"
/// (the scene's own control, generation 1 at step 0), "set" (`simulate --set`: "keys"),
/// "rest" ("request": "PATCH /v1/runs/<id>", "peer") or "zmq" ("request": "patch/v1", "seq"),
/// and the merge patch as sent ("patch").
struct ControlChange {
  std::uint64_t generation = 1, step = 0;
  double time = 0, strain = 0;
  Control control;
  nlohmann::json source = nlohmann::json::object();
  std::string wall_time;  ///< when it took effect, RFC 3339 UTC
};
/// {generation, step, time, strain, control, source, wall_time} (strain null if not finite).
nlohmann::json control_change_to_json(const ControlChange& c);
/// The inverse; records written before strain and source existed read as NaN and {}.
/// Throws ProtoError(invalid_argument) naming the key for a malformed record.
ControlChange control_change_from_json(const nlohmann::json& j);

/// Label rules (as Kubernetes label names, without prefixes): at most 32 labels; keys of 1 to
/// 63 characters matching [a-z0-9]([a-z0-9_.\-/]{0,61}[a-z0-9])?; values of at most 63
/// characters of [A-Za-z0-9_.-] (may be empty). Throws ProtoError(invalid_argument) naming
/// the label ("labels.team: value ...").
void check_labels(const std::map<std::string, std::string>& labels);
/// "k=v,k2=v2" (spaces around keys and values ignored; "" selects everything) as a map, every
/// pair checked as by check_labels. Throws ProtoError(invalid_argument) starting with
/// "label_selector: ".
std::map<std::string, std::string> parse_label_selector(std::string_view selector);

/// The body of POST /v1/runs (and the ZeroMQ create/v1 request): either
/// {"scene": {...}, "labels": {...}, "request_id": "..."} (labels and request_id optional) or
/// the scene document alone. Errors name "scene.<key>", "labels.<key>" or "request_id".
struct CreateRequest {
  Scene scene;
  std::map<std::string, std::string> labels;
  std::string request_id;
};
CreateRequest parse_create_request(const nlohmann::json& body);

/// Stable error codes of REST problem documents and ZeroMQ error replies.
enum class ErrorCode : std::uint8_t {
  invalid_argument,     ///< 400: malformed request or scene
  unauthenticated,      ///< 401: missing or wrong token
  permission_denied,    ///< 403: the token's scope does not cover the request
  not_found,            ///< 404
  conflict,             ///< 409: state does not allow it (resume a SUCCEEDED run ...)
  precondition_failed,  ///< 412: If-Match generation differs
  payload_too_large,    ///< 413: body or scene over the configured limits
  unsupported_version,  ///< 400: another protocol major version
  unavailable,          ///< 503: shutting down, queue full
  internal,             ///< 500
};
std::string_view code_name(ErrorCode c);  ///< "INVALID_ARGUMENT", ...
std::optional<ErrorCode> parse_code(std::string_view name);  ///< inverse of code_name, exact
int http_status(ErrorCode c);

class ProtoError : public std::runtime_error {
 public:
  ProtoError(ErrorCode code, const std::string& message)
      : std::runtime_error(message), code_(code) {}
  ErrorCode code() const noexcept { return code_; }

 private:
  ErrorCode code_;
};

/// application/problem+json (RFC 9457): type "https://shearcell.dev/problems/<code>" with the
/// code in lower case ("invalid_argument"), title (fixed per code), status (http_status),
/// detail, code (code_name), and instance when not empty. Also the body of error/v1 replies.
nlohmann::json problem_json(ErrorCode code, const std::string& detail,
                            const std::string& instance = {});

}  // namespace shearcell::proto
