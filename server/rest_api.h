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

#include "access.h"
#include "daemon_metrics.h"
#include "event_bus.h"
#include "run_documents.h"
#include "run_engine.h"

namespace shearcell::server {

struct RestConfig {
  std::string bind = "127.0.0.1";
  int port = 7600;                       ///< 0: any free port (port() tells which)
  std::size_t max_body_bytes = 1 << 20;  ///< larger bodies get 413
  /// Who may do what (access.h); null or open(): no token needed. GET needs read, POST and
  /// PATCH control, DELETE admin.
  std::shared_ptr<const AccessList> access;
  std::filesystem::path proto_dir;       ///< where openapi.json is read from
  std::filesystem::path web_dir;         ///< the dashboard's files (web/), served at / and /ui/
  /// Debian's /usr/share/javascript: the dashboard's chart library (libjs-dygraphs).
  std::filesystem::path js_dir = "/usr/share/javascript";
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
  /// What /metrics shows of the daemon and its runs (daemon_metrics.h).
  MetricsConfig metrics;
  /// More metric families for /metrics (the ZeroMQ side's counters); may be empty.
  std::function<std::vector<prometheus::MetricFamily>()> extra_metrics;
  /// Events dropped by the ZeroMQ publisher, for shearcell_events_dropped_total; may be empty.
  std::function<std::uint64_t()> zmq_dropped;
  /// Both set: HTTPS only (tls_context.h), with this PEM certificate chain and private key.
  std::filesystem::path tls_cert, tls_key;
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

}  // namespace shearcell::server
