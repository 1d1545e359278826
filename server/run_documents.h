// The run documents that both transports serve (REST in rest_api.cc, ZeroMQ in zmq_api.cc):
// each REST route and its ZeroMQ request make their bodies here, so neither transport
// depends on the other. Errors are proto::ProtoError (or StoreArgumentError for a malformed
// page token) with the shared codes.
#pragma once

#include <cstddef>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "event_bus.h"
#include "run_engine.h"
#include "run_store.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/run.h"

namespace shearcell::server {


/// The formats of GET /v1 and hello_reply/v1: the documents ("run": "shearcell/run/v1", scene,
/// summary, observables) and every message type ("state": "state/v1", ...).
nlohmann::json formats_json();

/// POST /v1/runs and submit/v1: `body` is {scene, labels, request_id} or the scene alone
/// (proto::parse_create_request, errors naming "scene.<key>", "labels.<key>", "request_id").
/// `idempotency_key` (REST's Idempotency-Key header; empty: none) stands for a request_id and
/// must agree with one in the body. The run, and whether it was created (false: the request
/// id was known and that run is returned).
std::pair<proto::Run, bool> submit_create_request(RunEngine& engine, const nlohmann::json& body,
                                                  const std::string& idempotency_key = {});

/// GET /v1/runs and list/v1: `state` a state name (any case), label selectors "k=v,k2=v2"
/// (all must match), `limit` in [1, kMaxListLimit] (default 100), `page_token` from the
/// previous page. Errors name the parameter ("state: ...", "limit: ...", "label_selector: ...").
ListQuery make_list_query(const std::optional<std::string>& state,
                          const std::vector<std::string>& label_selectors,
                          std::optional<std::uint64_t> limit, std::string page_token);
/// {runs, next_page_token} (openapi.json RunList, list_reply/v1).
nlohmann::json list_page_json(const ListPage& page);

/// The obs/v1 samples of a run's shear phase from `since_step` on, at most `limit`: the typed
/// rows of its time series (RunEngine::series_rows, live while it runs) in the columns of
/// GET /v1/runs/{id}/observables and observables/v1.
struct ObservableSamples {
  std::string run;
  std::uint64_t since_step = 0;
  std::uint64_t next_since_step = 0;  ///< one past the last sample's step (since_step if none)
  std::vector<proto::SeriesRow> rows;
  /// step, time, then the obs/v1 keys.
  static const std::vector<std::string>& column_names();
  /// {run, since_step, next_since_step, columns} (ObservablesPage, observables_reply/v1).
  nlohmann::json to_json() const;
  /// The header line of column_names(), then one line per sample.
  std::string to_csv() const;
};
/// not_found for an unknown run.
ObservableSamples observable_samples(RunEngine& engine, const std::string& id,
                                     std::uint64_t since_step, std::size_t limit);

/// The latest profile/v1 body of `run`; not_found, saying why, before the first one (or when
/// the scene measures no profiles).
nlohmann::json latest_profile_json(RunEngine& engine, const proto::Run& run);

/// A run's file (RunEngine::file) with its media type: GET /v1/runs/{id}/files/{name} and
/// get_file/v1. invalid_argument for a name it does not serve, not_found (saying why) while
/// the file does not exist yet.
struct RunFile {
  std::string name, media_type, content;
};
RunFile run_file(RunEngine& engine, const proto::Run& run, const std::string& name);
/// {run, files: [{name, media_type, available}]}: GET /v1/runs/{id}/files, list_files/v1.
nlohmann::json run_files_json(const RunEngine& engine, const proto::Run& run);
/// {run, items: [log records], total}: the last `tail` (all when empty) of the run's log
/// messages (RunEngine::logs): GET /v1/runs/{id}/logs and get_logs/v1.
nlohmann::json run_logs_json(const RunEngine& engine, const proto::Run& run,
                             std::optional<std::uint64_t> tail);

/// The grains of `run` now (RunEngine::snapshot); conflict while it has none (PENDING, never
/// started).
Snapshot run_snapshot(RunEngine& engine, const proto::Run& run);

// ---------------------------------------------------------------------------------------------
// Wire format (proto/messages/envelope.schema.json), shared with the REST event stream

/// RFC 3339 in UTC with milliseconds ("2025-06-02T09:15:42.118Z").
std::string utc_timestamp(double unix_seconds);
double unix_seconds_now();

/// "<kind>/v1".
std::string message_type(EventKind kind);
/// The envelope of a published event.
nlohmann::json event_header(const PublishedEvent& event);
/// An envelope about `run` (generation, step and sim_time from it), stamped now.
nlohmann::json run_header(const std::string& type, std::uint64_t seq, const proto::Run& run);
/// An envelope about the daemon itself (run, generation, step, sim_time null), stamped now.
nlohmann::json daemon_header(const std::string& type, std::uint64_t seq);
/// The body of state/v1 for a run: {status, control}.
nlohmann::json state_body(const proto::Run& run);

/// The flowing grains of a snapshot, columns in snapshot/v1 order (x, y, vx, vy, omega, r);
/// throws proto::ProtoError(internal) when the engine's snapshot lacks one.
struct FlowingColumns {
  std::size_t count = 0;
  std::vector<std::string> names;
  std::vector<std::vector<double>> columns;
};
FlowingColumns flowing_columns(const Snapshot& snapshot);
/// The snapshot/v1 body: {count, dtype, columns, cell_length, height}.
nlohmann::json snapshot_body(const Snapshot& snapshot, const FlowingColumns& columns);
/// One column as its frame: IEEE 754 binary64, little-endian, packed.
std::string little_endian_frame(const std::vector<double>& column);

}  // namespace shearcell::server
