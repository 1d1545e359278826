// shearcelld's settings: built-in defaults, then a JSON config file (--config FILE), then
// the environment (SHEARCELL_TOKEN, SHEARCELL_PROTO_DIR), then the command-line flags; each
// layer overrides the one before. The keys of the file are the flags' long names with '_'
// for '-' ("data_root", "http_port", ...); unknown keys are refused, so that a typo does not
// silently fall back to a default.
//
// The daemon refuses to listen beyond loopback without a bearer token: anyone who can reach
// the port could otherwise start and delete runs. A token (--token, or any of --tokens-file),
// once configured, is required on loopback too (every /v1 route, /metrics, and hello/v1 on
// ZeroMQ), and its scope decides what it may do (access.h).
//
// Beyond loopback it also refuses to send that token and the runs' data in clear text: REST
// needs TLS (--tls-cert, --tls-key) and ZeroMQ needs CURVE (--curve-secret-key,
// --curve-authorized-keys) unless --no-zmq; --insecure overrides this (with a warning in the
// log) for a network that is protected otherwise. On loopback the keys are optional.
#pragma once

#include <cstddef>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "executor.h"

namespace shearcell::server {

/// A configuration the daemon cannot start with: a bad flag, an unreadable or malformed file,
/// a value out of range, an exposed address without a token. what() names the flag or key.
/// The daemon prints it and exits with kExitBadConfig.
class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Exit codes of shearcelld (as the CLI's: README.md).
inline constexpr int kExitOk = 0;
inline constexpr int kExitBadConfig = 2;  ///< bad flags or config file, or unsafe bind
inline constexpr int kExitIoError = 4;    ///< the store cannot be opened, a port cannot be bound

struct DaemonConfig {
  std::filesystem::path data_root = "shearcell-data";
  std::string bind = "127.0.0.1";  ///< address of every socket, HTTP and ZeroMQ
  int http_port = 7600;            ///< 0: any free port (see ports_file)
  int zmq_control_port = 7601;     ///< ROUTER for requests; 0: any free port
  int zmq_data_port = 7602;        ///< PUB of the r/<run>/... topics and sys/hb/; 0: any
  int zmq_snapshot_port = 7603;    ///< snapshots of the grains; 0: any free port
  bool zmq = true;                 ///< false: REST only (--no-zmq)
  std::size_t workers = 0;         ///< simulation threads; 0: std::thread::hardware_concurrency
  int max_grains = 200000;         ///< larger scenes are refused (413)
  std::size_t max_body_bytes = 1 << 20;  ///< REST bodies and ZeroMQ requests (bytes)
  double checkpoint_every_seconds = 30;  ///< wall clock between checkpoints of a running run
  std::string token;                     ///< admin bearer token, required once set; empty: none
  std::filesystem::path tokens_file;     ///< scoped tokens, "<scope> <token> [name]" (access.h)
  std::size_t max_queued = 1000;         ///< PENDING runs beyond this are refused (503)
  std::filesystem::path ports_file;      ///< written once every socket is bound: {"http": ...}
  std::string log_level = "info";        ///< trace, debug, info, warn, error, critical, off
  std::filesystem::path proto_dir;       ///< proto/ with openapi.json; default: the source tree's
  std::filesystem::path web_dir;         ///< the dashboard (web/); default: beside proto_dir
  std::filesystem::path tls_cert;        ///< PEM certificate chain; with tls_key: HTTPS only
  std::filesystem::path tls_key;         ///< PEM private key of tls_cert (unencrypted)
  std::filesystem::path curve_secret_key;       ///< keypair file (shearcell keygen): CURVE
  std::filesystem::path curve_authorized_keys;  ///< client public keys admitted by CURVE
  ExecutorConfig executor;  ///< --executor and the worker and Slurm flags (executor.h)
  bool insecure = false;  ///< beyond loopback without TLS or CURVE (a warning is logged)
  /// User label keys copied onto every run's /metrics series (daemon_metrics.h).
  std::vector<std::string> metrics_run_labels;
  double metrics_keep_seconds = 600;  ///< a run's /metrics series stay this long after it ends

  /// Filled by load_key_files from curve_secret_key (empty without CURVE).
  std::string curve_server_secret, curve_server_public;

  bool tls() const { return !tls_cert.empty(); }
  bool curve() const { return !curve_secret_key.empty(); }
};

/// Parses the command line (argv[0] is skipped). `help` is set and the usage text returned
/// in `usage` for --help / --version; the caller prints it and exits 0. Throws ConfigError.
struct ParsedCommandLine {
  DaemonConfig config;
  bool help = false;
  std::string usage;
};
ParsedCommandLine parse_command_line(int argc, const char* const* argv);

/// Rules that involve several settings (token, TLS and CURVE needed beyond loopback, key
/// options given in pairs, distinct fixed ports, a known log level). Throws ConfigError.
void validate(const DaemonConfig& config);

/// Reads and checks the key files (the TLS certificate and key with OpenSSL, the CURVE
/// keypair and authorised keys), filling curve_server_secret/public. Throws ConfigError
/// naming the flag, the file and why. parse_command_line calls it after validate.
void load_key_files(DaemonConfig& config);

/// True for the loopback addresses the daemon may serve without a token: 127.0.0.0/8, ::1,
/// localhost.
bool is_loopback(const std::string& address);

/// The address as the sockets take it: "localhost" becomes 127.0.0.1.
std::string numeric_bind_address(const std::string& address);

}  // namespace shearcell::server
