// Layering: CLI11 reads the flags and the --config file both (the file through JsonConfig, as
// the flags' own options: one conversion and one range check per setting), into optionals,
// so that a setting given nowhere keeps DaemonConfig's default. A flag overrides the file; the
// environment (SHEARCELL_TOKEN, SHEARCELL_PROTO_DIR) overrides the file but not the flag.
#include "daemon_config.h"

#include <unistd.h>

#include <arpa/inet.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>

#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/curve_keys.h"
#include "tls_context.h"

namespace shearcell::server {
namespace {

using nlohmann::json;

constexpr const char* kVersion = "shearcelld 0.1.0";

// The --config file: a JSON object whose keys are the flags' long names ('_' for '-'), each
// handed to CLI11 as that flag's value (App::config_formatter), so that it is converted and
// range-checked as the flag is. "zmq": false is the --no-zmq flag.
class JsonConfig : public CLI::Config {
 public:
  explicit JsonConfig(std::set<std::string> names) : names_(std::move(names)) {}

  std::string to_config(const CLI::App*, bool, bool, std::string) const override {
    return "";  // the daemon never writes its config
  }

  std::vector<CLI::ConfigItem> from_config(std::istream& in) const override {
    std::stringstream text;
    text << in.rdbuf();
    json doc;
    try {
      doc = proto::parse_json_text(text.str());
    } catch (const proto::JsonTextError& e) {
      throw ConfigError((e.key_path().empty() ? "config: " : "config.") + std::string(e.what()));
    }
    if (!doc.is_object()) throw ConfigError("config: expected a JSON object");
    std::vector<CLI::ConfigItem> items;
    for (const auto& [key, value] : doc.items()) {
      const std::string path = "config." + key;
      CLI::ConfigItem item;
      item.name = key;
      std::replace(item.name.begin(), item.name.end(), '_', '-');
      if (item.name == "zmq") {
        if (!value.is_boolean()) throw ConfigError(path + ": expected true or false");
        item.name = "no-zmq";
        item.inputs = {value.get<bool>() ? "false" : "true"};
      } else if (!names_.count(item.name)) {
        std::string known;
        for (const std::string& n : names_) known += (known.empty() ? "" : ", ") + n;
        throw ConfigError(path + ": unknown key (the keys are the flags: " + known + ")");
      } else if (value.is_array()) {
        for (const auto& v : value) item.inputs.push_back(scalar(v, path));
      } else {
        item.inputs = {scalar(value, path)};
      }
      items.push_back(std::move(item));
    }
    return items;
  }

 private:
  static std::string scalar(const json& v, const std::string& path) {
    if (v.is_string()) return v.get<std::string>();
    if (v.is_boolean()) return v.get<bool>() ? "true" : "false";
    if (v.is_number()) return v.dump();
    throw ConfigError(path + ": expected a string, a number, true or false, got " + v.dump());
  }
  std::set<std::string> names_;
};

/// Whether argv names `flag` (as "--flag VALUE" or "--flag=VALUE").
bool given(int argc, const char* const* argv, const std::string& flag) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == flag || a.rfind(flag + "=", 0) == 0) return true;
  }
  return false;
}

void check_port(int port, const std::string& flag) {
  if (port < 0 || port > 65535) {
    throw ConfigError(flag + ": expected a port in [0, 65535], got " + std::to_string(port));
  }
}

const std::set<std::string> kLogLevels = {"trace", "debug",    "info", "warn",
                                          "error", "critical", "off"};

}  // namespace

bool is_loopback(const std::string& address) {
  if (address == "localhost" || address == "::1") return true;
  in_addr v4{};
  if (inet_pton(AF_INET, address.c_str(), &v4) == 1) {
    return (ntohl(v4.s_addr) >> 24) == 127;
  }
  return false;
}

std::string numeric_bind_address(const std::string& address) {
  return address == "localhost" ? "127.0.0.1" : address;
}

void validate(const DaemonConfig& config) {
  if (config.bind.empty()) throw ConfigError("--bind: empty address");
  const ExecutorConfig& x = config.executor;
  if (x.kind != "threads" && x.kind != "process" && x.kind != "slurm")
    throw ConfigError("--executor: expected threads, process or slurm, got \"" + x.kind + "\"");
  if (x.kind != "threads") {
    if (x.worker_binary.empty() || ::access(x.worker_binary.c_str(), X_OK) != 0)
      throw ConfigError("--worker-binary " + x.worker_binary.string() +
                        ": not an executable file (the " + x.kind +
                        " executor starts shearcelld-worker for every run)");
    if (!x.worker_endpoint.empty() && x.worker_endpoint.rfind("tcp://", 0) != 0 &&
        x.worker_endpoint.rfind("ipc://", 0) != 0)
      throw ConfigError("--worker-endpoint " + x.worker_endpoint +
                        ": expected tcp://host:port or ipc://path");
    if (x.worker_endpoint.rfind("tcp://", 0) == 0) {
      // The worker socket authenticates each worker with its run's secret; it is encrypted
      // with the daemon's CURVE key when there is one. Clear text beyond loopback: said so.
      const std::string hostport = x.worker_endpoint.substr(6);
      const auto colon = hostport.rfind(':');
      std::string host = colon == std::string::npos ? hostport : hostport.substr(0, colon);
      if (host.size() > 2 && host.front() == '[' && host.back() == ']')
        host = host.substr(1, host.size() - 2);
      if (!is_loopback(host) && !config.insecure && !config.curve())
        throw ConfigError("--worker-endpoint " + x.worker_endpoint +
                          ": the worker socket is not encrypted without CURVE; beyond loopback "
                          "it needs --curve-secret-key, or --insecure (a cluster network "
                          "protected otherwise)");
    }
  }
  if (!is_loopback(config.bind) && config.token.empty() && config.tokens_file.empty()) {
    throw ConfigError("--bind " + config.bind +
                      ": refusing to listen beyond loopback without a token (give --token, "
                      "SHEARCELL_TOKEN or --tokens-file, or bind 127.0.0.1)");
  }
  if (config.tls_cert.empty() != config.tls_key.empty()) {
    throw ConfigError(config.tls_cert.empty()
                          ? "--tls-key: given without --tls-cert (HTTPS needs both)"
                          : "--tls-cert: given without --tls-key (HTTPS needs both)");
  }
  if (config.curve_secret_key.empty() != config.curve_authorized_keys.empty()) {
    throw ConfigError(config.curve_secret_key.empty()
                          ? "--curve-authorized-keys: given without --curve-secret-key (CURVE "
                            "needs the server's keypair and the clients' public keys)"
                          : "--curve-secret-key: given without --curve-authorized-keys (CURVE "
                            "needs the server's keypair and the clients' public keys)");
  }
  if (config.curve() && !config.zmq) {
    throw ConfigError("--curve-secret-key: ZeroMQ is off (--no-zmq); drop one of them");
  }
  if (!is_loopback(config.bind) && !config.insecure) {
    if (!config.tls()) {
      throw ConfigError("--bind " + config.bind +
                        ": refusing to serve REST beyond loopback in clear text (give --tls-cert "
                        "and --tls-key, or --insecure on a network protected otherwise)");
    }
    if (config.zmq && !config.curve()) {
      throw ConfigError("--bind " + config.bind +
                        ": refusing to serve ZeroMQ beyond loopback in clear text (give "
                        "--curve-secret-key and --curve-authorized-keys, --no-zmq, or "
                        "--insecure on a network protected otherwise)");
    }
  }
  check_port(config.http_port, "--http-port");
  check_port(config.zmq_control_port, "--zmq-control-port");
  check_port(config.zmq_data_port, "--zmq-data-port");
  check_port(config.zmq_snapshot_port, "--zmq-snapshot-port");
  std::set<int> fixed;
  const std::vector<std::pair<int, const char*>> ports = {
      {config.http_port, "--http-port"},
      {config.zmq ? config.zmq_control_port : 0, "--zmq-control-port"},
      {config.zmq ? config.zmq_data_port : 0, "--zmq-data-port"},
      {config.zmq ? config.zmq_snapshot_port : 0, "--zmq-snapshot-port"}};
  for (const auto& [port, flag] : ports) {
    if (port != 0 && !fixed.insert(port).second) {
      throw ConfigError(std::string(flag) + ": port " + std::to_string(port) + " is given twice");
    }
  }
  if (!kLogLevels.count(config.log_level)) {
    throw ConfigError(
        "--log-level: expected trace, debug, info, warn, error, critical or off, "
        "got \"" +
        config.log_level + "\"");
  }
  if (config.max_grains < 1) throw ConfigError("--max-grains: must be >= 1");
  if (config.max_body_bytes < 1024) throw ConfigError("--max-body-bytes: must be >= 1024");
  if (config.data_root.empty()) throw ConfigError("--data-root: empty path");
}

void load_key_files(DaemonConfig& config) {
  if (config.tls()) {
    try {
      check_tls_credentials(config.tls_cert, config.tls_key);
    } catch (const std::exception& e) {
      throw ConfigError(e.what());
    }
  }
  if (!config.curve()) return;
  if (!proto::curve_available()) {
    throw ConfigError("--curve-secret-key: this libzmq was built without CURVE (libsodium)");
  }
  try {
    const proto::CurveKeypair keys = proto::read_keypair_file(config.curve_secret_key);
    config.curve_server_secret = keys.secret_key;
    config.curve_server_public = keys.public_key;
  } catch (const proto::KeyError& e) {
    throw ConfigError(std::string("--curve-secret-key ") + e.what());
  }
  try {
    const proto::AuthorizedKeys keys = proto::read_authorized_keys(config.curve_authorized_keys);
    // Strict at start; a reload skips a bad line instead (zap_authenticator.h).
    if (!keys.problems.empty()) throw proto::KeyError(keys.problems.front());
  } catch (const proto::KeyError& e) {
    throw ConfigError(std::string("--curve-authorized-keys ") + e.what());
  }
}

ParsedCommandLine parse_command_line(int argc, const char* const* argv) {
  CLI::App app{"shearcelld: the shearcell daemon (runs as REST and ZeroMQ resources)",
               "shearcelld"};
  app.set_version_flag("--version", std::string(kVersion));

  std::optional<std::string> data_root, bind, token, tokens_file, ports_file,
      log_level, proto_dir, web_dir, tls_cert, tls_key, curve_secret_key, curve_authorized_keys;
  std::optional<int> http_port, zmq_control_port, zmq_data_port, zmq_snapshot_port, max_grains;
  std::optional<std::size_t> workers, max_body_bytes, max_queued;
  std::optional<double> checkpoint_seconds, worker_timeout;
  std::optional<std::string> executor, worker_endpoint, worker_binary, slurm_partition,
      slurm_account, sbatch;
  std::optional<std::uint64_t> max_attempts;
  std::optional<std::vector<std::string>> metrics_run_labels;
  std::optional<double> metrics_keep_seconds;
  bool no_zmq = false, insecure = false;

  app.add_option("--data-root", data_root, "Store directory (default ./shearcell-data)");
  app.add_option("--bind", bind, "Address of every socket (default 127.0.0.1)");
  const CLI::Range port(0, 65535);
  app.add_option("--http-port", http_port, "REST port (default 7600; 0: any free port)")
      ->check(port);
  app.add_option("--zmq-control-port", zmq_control_port, "ZeroMQ ROUTER port (default 7601)")
      ->check(port);
  app.add_option("--zmq-data-port", zmq_data_port, "ZeroMQ PUB port (default 7602)")->check(port);
  app.add_option("--zmq-snapshot-port", zmq_snapshot_port, "ZeroMQ snapshot port (default 7603)")
      ->check(port);
  app.add_flag("--no-zmq", no_zmq, "Serve REST only");
  app.add_option("--workers", workers, "Simulation threads (default: the cores)")
      ->check(CLI::Range(std::size_t{0}, std::size_t{1024}));
  app.add_option("--max-grains", max_grains, "Largest scene accepted (default 200000)")
      ->check(CLI::Range(1, 100000000));
  app.add_option("--max-body-bytes", max_body_bytes, "Largest request body (default 1048576)")
      ->check(CLI::Range(std::size_t{1024}, std::size_t{1} << 30));
  app.add_option("--checkpoint-seconds,--checkpoint-every-seconds", checkpoint_seconds,
                 "Wall clock between checkpoints of a running run (default 30)")
      ->check(CLI::PositiveNumber);
  app.add_option("--token", token,
                 "Bearer token, then required on /v1, /metrics and ZeroMQ, loopback too (or "
                 "SHEARCELL_TOKEN); needed to bind beyond loopback");
  app.add_option("--tokens-file", tokens_file,
                 "Scoped tokens, one \"<scope> <token> [name]\" per line (scopes: read, "
                 "control, admin); reread when it changes");
  app.add_option("--max-queued", max_queued,
                 "PENDING runs beyond this are refused with 503 and Retry-After (default 1000)")
      ->check(CLI::Range(std::size_t{1}, std::size_t{1000000}));
  app.add_option("--ports-file", ports_file, "Write the bound ports here as JSON");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error (default info)");
  app.add_option("--proto-dir", proto_dir, "Directory of openapi.json (or SHEARCELL_PROTO_DIR)");
  app.add_option("--web-dir", web_dir,
                 "The dashboard served at / (default: web/ beside the proto directory)");
  app.add_option("--tls-cert", tls_cert,
                 "PEM certificate (chain) for HTTPS; with --tls-key, REST is HTTPS only");
  app.add_option("--tls-key", tls_key, "PEM private key of --tls-cert (not encrypted)");
  app.add_option("--curve-secret-key", curve_secret_key,
                 "The daemon's CURVE keypair file (shearcell keygen): every ZeroMQ socket "
                 "encrypted and authenticated");
  app.add_option("--curve-authorized-keys", curve_authorized_keys,
                 "Client public keys admitted by CURVE, one per line (reloaded when it changes)");
  app.add_option("--executor", executor,
                 "Where runs execute: threads (of the daemon, default), process (a worker "
                 "process each), slurm (a Slurm job each)");
  app.add_option("--worker-endpoint", worker_endpoint,
                 "The worker socket (process, slurm; default tcp://127.0.0.1:<any>, kept in "
                 "the data root; Slurm nodes other than this one need a reachable address)");
  app.add_option("--worker-binary", worker_binary,
                 "shearcelld-worker (default: beside shearcelld; for slurm, on every node)");
  app.add_option("--worker-timeout-seconds", worker_timeout,
                 "A worker silent this long is lost and started again (default 30)")
      ->check(CLI::Range(1.0, 86400.0));
  app.add_option("--max-attempts", max_attempts,
                 "Workers started per run before it FAILS (default 3)")
      ->check(CLI::Range(std::uint64_t{1}, std::uint64_t{100}));
  app.add_option("--slurm-partition", slurm_partition, "sbatch --partition of every job");
  app.add_option("--slurm-account", slurm_account, "sbatch --account of every job");
  app.add_option("--sbatch", sbatch,
                 "The sbatch command (default sbatch on PATH; squeue, scancel, scontrol are "
                 "taken from its directory)");
  app.add_option("--metrics-run-labels", metrics_run_labels,
                 "User label keys shown on every run's /metrics series, comma-separated (a "
                 "whitelist: each distinct value is a new series)")
      ->delimiter(',');
  app.add_option("--metrics-keep-seconds", metrics_keep_seconds,
                 "A run's /metrics series stay this long after it ended (default 600)")
      ->check(CLI::Range(0.0, 86400.0));
  app.add_flag("--insecure", insecure,
               "Allow a non-loopback --bind without TLS or CURVE (logs a warning)");
  std::set<std::string> names;
  for (const CLI::Option* option : app.get_options())
    for (const std::string& name : option->get_lnames())
      if (name != "help" && name != "version") names.insert(name);
  app.config_formatter(std::make_shared<JsonConfig>(names));
  app.set_config("--config", "", "JSON config file: an object of the flags (keys as the long "
                 "names, '_' or '-'); a flag given too overrides it");

  ParsedCommandLine parsed;
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) {
      parsed.help = true;
      parsed.usage =
          dynamic_cast<const CLI::CallForVersion*>(&e) ? std::string(kVersion) + "\n" : app.help();
      return parsed;
    }
    // A value from the config file fails as its flag: say where it came from.
    std::string message = e.what();
    const std::size_t colon = message.find(':');
    std::string file;
    for (int i = 1; i + 1 < argc; ++i)
      if (std::string(argv[i]) == "--config") file = argv[i + 1];
    if (!file.empty() && message.rfind("--", 0) == 0 && colon != std::string::npos &&
        !given(argc, argv, message.substr(0, colon)))
      message.insert(colon, " (from --config " + file + ")");
    throw ConfigError(message);
  }

  DaemonConfig& config = parsed.config;

  if (data_root) config.data_root = *data_root;
  if (bind) config.bind = *bind;
  if (http_port) config.http_port = *http_port;
  if (zmq_control_port) config.zmq_control_port = *zmq_control_port;
  if (zmq_data_port) config.zmq_data_port = *zmq_data_port;
  if (zmq_snapshot_port) config.zmq_snapshot_port = *zmq_snapshot_port;
  if (no_zmq) config.zmq = false;
  if (workers) config.workers = *workers;
  if (max_grains) config.max_grains = *max_grains;
  if (max_body_bytes) config.max_body_bytes = *max_body_bytes;
  if (checkpoint_seconds) config.checkpoint_every_seconds = *checkpoint_seconds;
  if (token) config.token = *token;
  if (tokens_file) config.tokens_file = *tokens_file;
  if (max_queued) config.max_queued = *max_queued;
  if (ports_file) config.ports_file = *ports_file;
  if (log_level) config.log_level = *log_level;
  if (proto_dir) config.proto_dir = *proto_dir;
  if (web_dir) config.web_dir = *web_dir;
  if (tls_cert) config.tls_cert = *tls_cert;
  if (tls_key) config.tls_key = *tls_key;
  if (curve_secret_key) config.curve_secret_key = *curve_secret_key;
  if (curve_authorized_keys) config.curve_authorized_keys = *curve_authorized_keys;
  if (insecure) config.insecure = true;
  if (metrics_run_labels) config.metrics_run_labels = *metrics_run_labels;
  if (metrics_keep_seconds) config.metrics_keep_seconds = *metrics_keep_seconds;
  if (executor) config.executor.kind = *executor;
  if (worker_endpoint) config.executor.worker_endpoint = *worker_endpoint;
  if (worker_binary) config.executor.worker_binary = *worker_binary;
  if (worker_timeout) config.executor.worker_timeout_seconds = *worker_timeout;
  if (max_attempts) config.executor.max_attempts = *max_attempts;
  if (slurm_partition) config.executor.slurm_partition = *slurm_partition;
  if (slurm_account) config.executor.slurm_account = *slurm_account;
  if (sbatch) config.executor.sbatch = *sbatch;
  // The environment: above the config file, below a flag.
  if (const char* env = std::getenv("SHEARCELL_TOKEN");
      env && *env && !given(argc, argv, "--token"))
    config.token = env;
  if (const char* env = std::getenv("SHEARCELL_PROTO_DIR");
      env && *env && !given(argc, argv, "--proto-dir"))
    config.proto_dir = env;
  if (config.executor.kind != "threads" && config.executor.worker_binary.empty()) {
    std::error_code ec;
    const auto self = std::filesystem::read_symlink("/proc/self/exe", ec);
    if (!ec) config.executor.worker_binary = self.parent_path() / "shearcelld-worker";
  }
#ifdef SHEARCELL_PROTO_DIR
  if (config.proto_dir.empty()) config.proto_dir = SHEARCELL_PROTO_DIR;
#endif
  if (config.web_dir.empty() && !config.proto_dir.empty())
    config.web_dir = std::filesystem::path(config.proto_dir).parent_path() / "web";

  validate(config);
  load_key_files(config);
  return parsed;
}

}  // namespace shearcell::server
