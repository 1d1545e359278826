// The ZeroMQ side of the daemon (proto/DAEMON.md, "ZeroMQ"): three sockets, each owned by
// one thread, since ZeroMQ sockets are not thread-safe.
//
//   control  ROUTER  requests [header][body], answered in order by [header][body]: hello/v1
//                    (version/v1), and every REST operation on runs: submit/v1, list/v1,
//                    get/v1, get_state/v1, patch/v1, pause/v1, resume/v1, cancel/v1,
//                    delete/v1, observables/v1, profile/v1, get_snapshot/v1 (whose reply has
//                    the column frames too)
//   data     PUB     [topic][header][body] of every bus event but snapshots, and heartbeat/v1
//                    on sys/hb/ each second with the bus's last seq of every topic
//   snapshot ROUTER  get_snapshot/v1, answered by snapshot/v1 and one raw frame per column;
//                    a thread of its own, so that a large copy never delays control replies
//
// The run requests call the same RunEngine methods and document builders as the REST routes
// (run_documents.h), so the two transports refuse the same things with the same details.
//
// The publisher thread drains a bounded EventQueue of the bus (overflow: drop the oldest,
// counted), so a slow network never blocks a simulation worker; PUB itself drops per
// subscriber past its send high-water mark, which a subscriber sees as a gap in seq.
// Requests are capped at max_message_bytes (ZMQ_MAXMSGSIZE drops the connection).
//
// With curve_secret_key set, all three sockets are CURVE servers: traffic is encrypted and
// only the clients whose public keys are in curve_authorized_keys complete the handshake
// (zap_authenticator.h); every socket then binds where REST does. Without it, beyond
// loopback the data socket (no access control of its own) is served on loopback only.
//
// The envelope helpers (run_documents.h) are the wire format shared with the REST event
// stream, which sends the same {header, body} as JSON.
#pragma once

#include <prometheus/metric_family.h>

#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "access.h"
#include "event_bus.h"
#include "run_documents.h"
#include "run_engine.h"
#include "shearcell/proto/run.h"

namespace shearcell::server {

struct ZmqConfig {
  std::string bind = "127.0.0.1";  ///< numeric address or localhost; data: loopback without CURVE
  int control_port = 7601;         ///< 0: any free port (start() tells which)
  int data_port = 7602;
  int snapshot_port = 7603;
  /// Who may do what (access.h); null or open(): no token. Otherwise a connection sends
  /// hello/v1 with a token first, and its scope covers what it may ask.
  std::shared_ptr<const AccessList> access;
  std::size_t max_message_bytes = 1 << 20;  ///< largest request (ZMQ_MAXMSGSIZE)
  int data_high_water_mark = 10000;         ///< PUB send HWM per subscriber (messages)
  int snapshot_high_water_mark = 4;         ///< snapshot replies queued per client
  double heartbeat_seconds = 1;
  std::size_t event_queue_capacity = 10000;  ///< the publisher's bus queue
  std::size_t max_sessions = 4096;           ///< authenticated connections remembered
  std::size_t max_observable_rows = 10000;   ///< per observables/v1 reply (REST's limit too)
  std::string version = "0.1.0";
  /// CURVE on every socket: the server's secret key (Z85); empty: none (plain ZMTP).
  std::string curve_secret_key;
  /// The client public keys admitted with CURVE (reloaded when the file changes).
  std::filesystem::path curve_authorized_keys;
};

/// What start() bound: ZeroMQ endpoints ("tcp://127.0.0.1:7601") and their ports.
struct ZmqEndpoints {
  std::string control, data, snapshot;
  int control_port = 0, data_port = 0, snapshot_port = 0;
};

class ZmqApi {
 public:
  ZmqApi(RunEngine& engine, EventBus& bus, ZmqConfig config);
  ~ZmqApi();  ///< stop()
  ZmqApi(const ZmqApi&) = delete;
  ZmqApi& operator=(const ZmqApi&) = delete;

  /// Binds the three sockets (throws std::runtime_error naming the endpoint when one cannot
  /// be bound) and starts their threads.
  ZmqEndpoints start();
  /// Joins the threads and closes the sockets. Idempotent.
  void stop();

  /// For /metrics: shearcell_zmq_messages_total{type}, shearcell_zmq_dropped_total,
  /// shearcell_zmq_requests_total{type,code}, and with CURVE the handshakes and revoked requests.
  std::vector<prometheus::MetricFamily> metric_families() const;
  /// Events the publisher's queue dropped (it fell behind the bus).
  std::uint64_t dropped() const;
  /// Whether the sockets are CURVE servers.
  bool curve() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace shearcell::server
