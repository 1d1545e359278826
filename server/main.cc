// shearcelld: the daemon. Opens the store, starts the engine's workers, then serves REST and
// ZeroMQ until SIGTERM or SIGINT. The signals are blocked in every thread and taken by this
// one with sigwait, so no handler runs inside a worker or a server thread.
//
// Stopping: new requests get 503 (the listening sockets stay open so that clients are told
// why), the engine checkpoints every running run (they stay RUNNING in the store and resume
// at the next start), then the servers close. Exit 0.
#include <signal.h>
#include <spdlog/sinks/stdout_sinks.h>
#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <thread>

#include "daemon_config.h"
#include "event_bus.h"
#include "rest_api.h"
#include "run_engine.h"
#include "run_store.h"
#include "zmq_api.h"

namespace {

using namespace shearcell::server;

constexpr const char* kVersion = "0.1.0";
constexpr std::size_t kReplayPerRun = 2048;  // events kept per run for SSE Last-Event-ID

/// logfmt on stderr: ts=... level=... msg="..." key=value.
void set_up_logging(const std::string& level) {
  auto logger = spdlog::stderr_logger_mt("shearcelld");
  logger->set_pattern("ts=%Y-%m-%dT%H:%M:%S.%eZ level=%l %v", spdlog::pattern_time_type::utc);
  logger->set_level(spdlog::level::from_str(level));
  logger->flush_on(spdlog::level::info);
  spdlog::set_default_logger(logger);
}

std::string quoted(const std::string& s) { return nlohmann::json(s).dump(); }

/// Written once everything is bound, atomically (temporary file, then rename), so that a
/// reader never sees half of it.
void write_ports_file(const std::filesystem::path& path, const nlohmann::json& ports) {
  const std::filesystem::path temporary = path.string() + ".tmp";
  {
    std::ofstream out(temporary);
    out << ports.dump(2) << "\n";
    if (!out) throw std::runtime_error("cannot write " + temporary.string());
  }
  std::filesystem::rename(temporary, path);
}

}  // namespace

int main(int argc, char** argv) {
  ParsedCommandLine parsed;
  try {
    parsed = parse_command_line(argc, argv);
  } catch (const ConfigError& e) {
    std::fprintf(stderr, "shearcelld: %s\n", e.what());
    return kExitBadConfig;
  }
  if (parsed.help) {
    std::fputs(parsed.usage.c_str(), stdout);
    return kExitOk;
  }
  const DaemonConfig& config = parsed.config;

  // Before any thread starts, so that every thread inherits the mask.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGTERM);
  sigaddset(&stop_signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);
  std::signal(SIGPIPE, SIG_IGN);  // a client that hangs up is a failed write, not a death

  set_up_logging(config.log_level);
  spdlog::info("msg=\"starting\" version={} pid={} data_root={} bind={}", kVersion, ::getpid(),
               quoted(config.data_root.string()), config.bind);

  std::unique_ptr<RunStore> store;
  try {
    store = std::make_unique<RunStore>(config.data_root);
  } catch (const std::exception& e) {
    spdlog::critical("msg=\"cannot open the store\" error={}", quoted(e.what()));
    return kExitIoError;
  }
  const RecoveryReport& r = store->recovery();
  spdlog::info(
      "msg=\"store opened\" root={} index_recreated={} rows_inserted={} rows_refreshed={} "
      "rows_dropped={} removals_completed={} incomplete_removed={} temporaries_removed={} "
      "problems={}",
      quoted(store->root().string()), r.index_recreated, r.rows_inserted, r.rows_refreshed,
      r.rows_dropped, r.removals_completed, r.incomplete_removed, r.temporaries_removed,
      r.problems.size());
  if (!is_loopback(config.bind) && (!config.tls() || (config.zmq && !config.curve()))) {
    spdlog::warn(
        "msg=\"--insecure: serving beyond loopback{}{}; anyone on the path can read the "
        "token and the runs\" bind={}",
        config.tls() ? "" : ", REST in clear text",
        config.zmq && !config.curve() ? ", ZeroMQ in clear text" : "", config.bind);
  }
  if (struct ::stat st{}; config.curve() && ::stat(config.curve_secret_key.c_str(), &st) == 0 &&
                          (st.st_mode & 077) != 0) {
    spdlog::warn("msg=\"the CURVE secret key file is readable by others (chmod 600 it)\" file={}",
                 quoted(config.curve_secret_key.string()));
  }
  for (const std::string& problem : r.problems) {
    spdlog::warn("msg=\"store problem left alone\" detail={}", quoted(problem));
  }

  std::shared_ptr<AccessList> access;
  try {
    access = std::make_shared<AccessList>(config.token, config.tokens_file);
  } catch (const std::exception& e) {
    spdlog::critical("msg=\"cannot read the tokens\" error={}", quoted(e.what()));
    return kExitBadConfig;
  }
  access->on_problem([](const std::string& what) {
    spdlog::warn("msg=\"tokens file\" detail={}", quoted(what));
  });

  EventBus bus(kReplayPerRun);
  EngineConfig engine_config;
  engine_config.workers = config.workers > 0
                              ? config.workers
                              : std::max<std::size_t>(std::thread::hardware_concurrency(), 1);
  engine_config.max_grains = config.max_grains;
  engine_config.max_queued = config.max_queued;
  engine_config.checkpoint_every_seconds = config.checkpoint_every_seconds;
  engine_config.executor = config.executor;
  engine_config.executor.curve_public = config.curve_server_public;
  engine_config.executor.curve_secret = config.curve_server_secret;
  RunEngine engine(*store, bus, engine_config);
  engine.start();
  spdlog::info("msg=\"engine started\" workers={} executor={}", engine_config.workers,
               engine_config.executor.kind);

  std::unique_ptr<ZmqApi> zmq;
  ZmqEndpoints endpoints;
  std::unique_ptr<RestApi> rest;
  int http_port = 0;
  try {
    if (config.zmq) {
      ZmqConfig zmq_config;
      zmq_config.bind = numeric_bind_address(config.bind);
      zmq_config.control_port = config.zmq_control_port;
      zmq_config.data_port = config.zmq_data_port;
      zmq_config.snapshot_port = config.zmq_snapshot_port;
      zmq_config.access = access;
      zmq_config.max_message_bytes = config.max_body_bytes;
      zmq_config.version = kVersion;
      zmq_config.curve_secret_key = config.curve_server_secret;
      zmq_config.curve_authorized_keys = config.curve_authorized_keys;
      zmq = std::make_unique<ZmqApi>(engine, bus, zmq_config);
      endpoints = zmq->start();
      spdlog::info("msg=\"zeromq listening\" control={} data={} snapshot={} security={}{}",
                   endpoints.control, endpoints.data, endpoints.snapshot,
                   config.curve() ? "curve" : "none",
                   config.curve() ? " server_key=" + config.curve_server_public : "");
    }
    RestConfig rest_config;
    rest_config.bind = numeric_bind_address(config.bind);
    rest_config.port = config.http_port;
    rest_config.max_body_bytes = config.max_body_bytes;
    rest_config.access = access;
    rest_config.proto_dir = config.proto_dir;
    rest_config.web_dir = config.web_dir;
    rest_config.version = kVersion;
    rest_config.replay_capacity = kReplayPerRun;
    rest_config.tls_cert = config.tls_cert;
    rest_config.tls_key = config.tls_key;
    rest_config.metrics.data_root = config.data_root;
    rest_config.metrics.workers = engine_config.workers;
    rest_config.metrics.keep_finished_seconds = config.metrics_keep_seconds;
    rest_config.metrics.run_labels = config.metrics_run_labels;
    if (zmq) {
      rest_config.zmq_endpoints = {{"control", endpoints.control},
                                   {"data", endpoints.data},
                                   {"snapshot", endpoints.snapshot}};
      ZmqApi* z = zmq.get();
      rest_config.extra_metrics = [z] { return z->metric_families(); };
      rest_config.zmq_dropped = [z] { return z->dropped(); };
    }
    rest = std::make_unique<RestApi>(engine, bus, rest_config);
    http_port = rest->start();
    spdlog::info("msg=\"http listening\" address={}:{} scheme={} auth={}", rest_config.bind,
                 http_port, config.tls() ? "https" : "http", access->open() ? "none" : "bearer");
  } catch (const std::exception& e) {
    spdlog::critical("msg=\"cannot listen\" error={}", quoted(e.what()));
    rest.reset();
    zmq.reset();
    engine.shutdown();
    return kExitIoError;
  }

  if (!config.ports_file.empty()) {
    try {
      write_ports_file(config.ports_file, {{"http", http_port},
                                           {"zmq_control", endpoints.control_port},
                                           {"zmq_data", endpoints.data_port},
                                           {"zmq_snapshot", endpoints.snapshot_port},
                                           {"pid", ::getpid()}});
    } catch (const std::exception& e) {
      spdlog::critical("msg=\"cannot write the ports file\" error={}", quoted(e.what()));
      rest.reset();
      zmq.reset();
      engine.shutdown();
      return kExitIoError;
    }
  }
  spdlog::info("msg=\"ready\"");

  int signal_number = 0;
  sigwait(&stop_signals, &signal_number);
  spdlog::info("msg=\"stopping\" signal={}", signal_number == SIGTERM ? "SIGTERM" : "SIGINT");
  rest->begin_shutdown();
  engine.shutdown();  // checkpoints every running run
  spdlog::info("msg=\"engine stopped, runs checkpointed\"");
  rest->stop();
  if (zmq) zmq->stop();
  spdlog::info("msg=\"stopped\"");
  return kExitOk;
}
