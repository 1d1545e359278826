// The REST side of the daemon (proto/openapi.json): every route is a thin translation of an
// HTTP request into one RunEngine call and of its result or proto::ProtoError into JSON or
// application/problem+json, so that REST and ZeroMQ behave the same.
//
// Limits (STYLE.md 7): request bodies are capped (413), a bounded number of event streams
// may be open at once (503 beyond), each SSE connection drains its own bounded EventQueue
// (the bus drops its oldest events when the client is slow, never blocks a worker), and the
// server's thread pool is sized so that open streams cannot starve the other routes.
//
// The documents of the run routes are computed by the free functions at the end, which the
// ZeroMQ requests (zmq_api.h: submit/v1, list/v1, observables/v1, ...) call too, so that both
// transports check the same things, name the same keys and answer with the same JSON.
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "event_bus.h"
#include "run_engine.h"

namespace shearcell::server {

struct RestConfig {
  std::string bind = "127.0.0.1";
  int port = 7600;                       ///< 0: any free port (port() tells which)
  std::size_t max_body_bytes = 1 << 20;  ///< larger bodies get 413
  std::string token;                     ///< non-empty: /v1 and /metrics need the bearer token
  std::filesystem::path proto_dir;       ///< where openapi.json is read from
  std::string version = "0.1.0";         ///< of the daemon, for GET /v1
  /// ZeroMQ endpoints for GET /v1 ({"control", "data", "snapshot"}), null when ZeroMQ is off.
  nlohmann::json zmq_endpoints = nullptr;
  double sse_heartbeat_seconds = 15;        ///< comment line on idle event streams
  std::size_t max_event_streams = 32;       ///< open /events connections; 503 beyond
  std::size_t event_queue_capacity = 1024;  ///< per stream; the oldest are dropped beyond
  std::size_t threads = 48;                 ///< HTTP worker threads (streams hold one each)
  std::size_t max_observable_rows = 10000;  ///< per /observables response
  /// The bus's replay_per_run: a Last-Event-ID older than a full ring gets event: resync.
  std::size_t replay_capacity = 2048;
  /// More Prometheus lines for /metrics (the ZeroMQ side's counters); may be empty.
  std::function<std::string()> extra_metrics;
  /// Events dropped by the ZeroMQ publisher, for shearcell_events_dropped_total; may be empty.
  std::function<std::uint64_t()> zmq_dropped;
};

class RestApi {
 public:
  RestApi(RunEngine& engine, EventBus& bus, RestConfig config);
  ~RestApi();  ///< stop()
  RestApi(const RestApi&) = delete;
  RestApi& operator=(const RestApi&) = delete;

  /// Binds (throws std::runtime_error naming the address when it cannot) and serves on a
  /// thread of its own. Returns the bound port.
  int start();
  /// From now on every request but /livez gets 503 UNAVAILABLE and the event streams end;
  /// the listening socket stays open so that clients see why.
  void begin_shutdown();
  /// Closes the listening socket, ends the streams and joins the server. Idempotent.
  void stop();
  int port() const;

  /// The Prometheus text exposition of the engine's and the bus's metrics (GET /metrics).
  std::string metrics_text() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// ---------------------------------------------------------------------------------------------
// The run routes' documents, shared with the ZeroMQ requests. Errors are proto::ProtoError
// (or StoreArgumentError for a malformed page token) with the shared codes.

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

/// The obs/v1 samples of a run's shear phase from `since_step` on, at most `limit`, read from
/// its timeseries.csv (live while it runs): GET /v1/runs/{id}/observables and observables/v1.
struct ObservableSamples {
  std::string run;
  std::uint64_t since_step = 0;
  std::uint64_t next_since_step = 0;  ///< one past the last sample's step (since_step if none)
  std::vector<std::vector<std::string>> rows;  ///< cells in column_names() order, as in the CSV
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

}  // namespace shearcell::server
