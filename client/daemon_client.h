// The CLI's side of the daemon protocol (proto/DAEMON.md, "ZeroMQ"): a DEALER on the control
// socket for requests, a SUB on the data socket for following a run, and the snapshot socket
// for grains. Everything a subcommand needs to talk to shearcelld, and nothing it prints.
//
//   DaemonClient  connects, says hello/v1 (with the token) and checks the protocol version;
//                 request() sends [header][body] and waits for the reply with a timeout. A
//                 DEALER may receive a late reply to an abandoned request in front of the next
//                 one (state/v1 replies carry the published seq, not the request's, so they
//                 cannot be matched), hence a timed-out request closes the socket, and a retry
//                 of an idempotent request goes out on a fresh connection after a new hello.
//   RunFollower   the Clone pattern for one run: SUB to r/<run>/ and sys/hb/, wait for a
//                 heartbeat (the subscription is in place), get_state/v1, then the stream in
//                 order, with resync on a gap or a lost tail of the state topic and
//                 reconnection when heartbeats stop.
//
// Failures are CommandErrors carrying the CLI's exit code (exit_codes below): 6 when the
// daemon cannot be reached (with the reason: refused, unresolvable host, no reply, not a
// ZeroMQ peer), 7 when it speaks another protocol version, 9 when its CURVE handshake refuses
// this client (no key, or a key it does not list), and the mapping of the daemon's error
// codes (DaemonError) to 2, 8 and 9.
#pragma once

#include <chrono>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace zmq {
class context_t;
class socket_t;
}  // namespace zmq

namespace shearcell::client {

/// The CLI's exit codes (README, "The CLI").
enum ExitCode : int {
  kExitOk = 0,
  kExitFailure = 1,       ///< the daemon's INTERNAL error, or anything unexpected
  kExitBadArguments = 2,  ///< bad arguments, bad scene, bad patch (the message names the key)
  kExitRunFailed = 3,     ///< --wait: the run FAILED (or was CANCELLED)
  kExitIo = 4,            ///< a file could not be read or written
  kExitUnreachable = 6,   ///< no daemon at --server, or no reply in time
  kExitProtocol = 7,      ///< the daemon speaks another protocol version
  kExitNotFound = 8,      ///< no such run (or no such data yet)
  kExitRefused = 9,       ///< conflict, precondition failed, unauthenticated, unavailable
  kExitInterrupted = 130,  ///< SIGINT or SIGTERM (128 + SIGINT, as shells report it)
};

/// A failure that ends the command: the message goes to stderr, the code is the exit status.
class CommandError : public std::runtime_error {
 public:
  CommandError(int exit_code, const std::string& message)
      : std::runtime_error(message), exit_code_(exit_code) {}
  int exit_code() const noexcept { return exit_code_; }

 private:
  int exit_code_;
};

/// An error/v1 reply: the problem document's code ("NOT_FOUND") and detail.
class DaemonError : public CommandError {
 public:
  DaemonError(std::string code, std::string detail, nlohmann::json problem);
  const std::string& code() const noexcept { return code_; }
  const std::string& detail() const noexcept { return detail_; }
  const nlohmann::json& problem() const noexcept { return problem_; }

 private:
  std::string code_, detail_;
  nlohmann::json problem_;
};

/// The exit code for a daemon error code: INVALID_ARGUMENT, PAYLOAD_TOO_LARGE -> 2; NOT_FOUND
/// -> 8; CONFLICT, PRECONDITION_FAILED, UNAUTHENTICATED, PERMISSION_DENIED, UNAVAILABLE -> 9;
/// UNSUPPORTED_VERSION
/// -> 7; anything else -> 1.
int exit_code_for(const std::string& daemon_code);

struct ConnectionOptions {
  std::string server = "tcp://127.0.0.1:7601";  ///< the control endpoint
  std::string token;                            ///< sent in hello/v1; empty: null
  /// CURVE (proto/curve_keys.h): the daemon's public key, Z85 or a file holding it, and this
  /// client's keypair file. Both or neither; set, every socket (DEALER, SUB, snapshot) is a
  /// CURVE client of that key.
  std::string server_key;
  std::string client_key_file;
  double timeout_seconds = 10;                  ///< per attempt of a request
  int retries = 2;                              ///< further attempts of idempotent requests
  std::string client_name = "shearcell 0.1.0";
};

/// One message: a reply ([header][body], then raw frames for snapshot/v1) or a published one
/// (`topic` set).
struct Message {
  std::string topic;
  nlohmann::json header, body;
  std::vector<std::string> frames;  ///< the binary frames after header and body
  std::string type() const;         ///< header.type, "" when absent
  std::uint64_t seq() const;        ///< header.seq, 0 when absent
};

/// Whether a request may be sent again when its reply does not come in time.
enum class Retry { never, idempotent };

/// "tcp://host:port" parsed; throws CommandError(2) naming `option` when it is not one.
struct Endpoint {
  std::string host;
  int port = 0;
  std::string text() const;  ///< "tcp://host:port" ([host] for IPv6)
};
Endpoint parse_endpoint(const std::string& endpoint, const std::string& option = "--server");

/// A fresh client request id for idempotent submission: "cli-" and 24 hex digits.
std::string new_request_id();

class DaemonClient {
 public:
  explicit DaemonClient(ConnectionOptions options);
  ~DaemonClient();
  DaemonClient(const DaemonClient&) = delete;
  DaemonClient& operator=(const DaemonClient&) = delete;

  /// Connects and says hello/v1; throws CommandError (6 unreachable, 7 protocol) or
  /// DaemonError (UNAUTHENTICATED: a missing or wrong token). Called by request() if needed.
  void connect();

  /// Sends `type` about `run` (nullopt: null) with `body` and returns the reply. An error/v1
  /// reply throws DaemonError; no reply within the timeout throws CommandError(6) after the
  /// retries (Retry::idempotent only, each on a fresh connection). UNAVAILABLE (the daemon is
  /// starting or its queue is full) is retried like a timeout, a second apart.
  Message request(const std::string& type, const std::optional<std::string>& run,
                  const nlohmann::json& body, Retry retry = Retry::idempotent);
  /// The same on the snapshot socket (get_snapshot/v1), whose reply carries column frames.
  Message snapshot_request(const std::string& run);

  const ConnectionOptions& options() const { return options_; }
  /// The body of hello_reply/v1 (after connect()).
  const nlohmann::json& hello() const { return hello_; }
  /// From hello_reply/v1's endpoints, else the control port + 1 (data) and + 2 (snapshot).
  std::string data_endpoint() const;
  std::string snapshot_endpoint() const;
  double heartbeat_seconds() const;
  zmq::context_t& context();
  /// Sets the CURVE options on a socket before it connects (nothing without CURVE).
  void secure(zmq::socket_t& socket) const;
  bool curve() const { return !curve_server_.empty(); }

 private:
  struct Socket;
  std::unique_ptr<Socket> open(const std::string& endpoint, const std::string& what);
  Message exchange(Socket& socket, const std::string& type, const std::optional<std::string>& run,
                   const nlohmann::json& body, std::uint64_t seq);
  void say_hello(Socket& socket);
  void connect_once();  ///< connect() that lets a missing reply through (retried by request())

  ConnectionOptions options_;
  Endpoint endpoint_;
  std::unique_ptr<zmq::context_t> context_;
  std::unique_ptr<Socket> control_, snapshots_;
  std::string curve_server_, curve_public_, curve_secret_;  ///< Z85; empty without CURVE
  nlohmann::json hello_;
  std::uint64_t next_seq_ = 1;
};

/// What RunFollower::next() hands over besides published messages.
enum class FollowEvent {
  message,      ///< a published message of the run, in order (state/v1 from a resync included)
  resynced,     ///< the state topic had a gap or lost its tail: `state` is fresh from get_state
  gap,          ///< messages of another topic were lost (`lost` of them on `topic`)
  reconnected,  ///< heartbeats had stopped; the SUB socket was reconnected and resynced
  timeout,      ///< nothing within the wait
};

struct Followed {
  FollowEvent event = FollowEvent::timeout;
  Message message;         ///< for message and resynced (then a state/v1 message)
  std::string topic;       ///< for gap
  std::uint64_t lost = 0;  ///< for gap
};

/// Follows one run by the Clone pattern (DAEMON.md, "Late joiners").
class RunFollower {
 public:
  RunFollower(DaemonClient& client, std::string run);
  ~RunFollower();
  RunFollower(const RunFollower&) = delete;
  RunFollower& operator=(const RunFollower&) = delete;

  /// Subscribes, waits (up to three heartbeat intervals) for the first heartbeat so that the
  /// subscription is known to be in place, then takes the state with get_state/v1 (NOT_FOUND
  /// throws DaemonError). Returns that state as a state/v1 message.
  Message start();
  /// The next event, waiting up to `wait`. Messages come in order; state-topic messages that
  /// the state already covers are dropped; heartbeats are consumed here.
  Followed next(std::chrono::milliseconds wait);
  /// The latest state/v1 body ({status, control}) and the state topic's seq it reflects.
  const nlohmann::json& state() const { return state_; }
  const std::string& run() const { return run_; }
  std::string state_topic() const { return "r/" + run_ + "/state/"; }

 private:
  void connect_sub();
  Message resync();
  std::optional<Message> receive(std::chrono::milliseconds wait);

  DaemonClient& client_;
  std::string run_;
  std::unique_ptr<zmq::socket_t> sub_;
  nlohmann::json state_;
  std::uint64_t state_seq_ = 0;
  std::map<std::string, std::uint64_t> last_seq_;  ///< per topic of this run, once seen
  std::deque<Message> heartbeats_;  ///< the last few; their last_seq claims are checked late
  std::deque<Message> inbox_;       ///< received before the state was taken
  std::chrono::steady_clock::time_point last_heartbeat_;
  std::vector<Followed> pending_;  ///< events found while handling one message
};

/// Whether a state name is terminal (SUCCEEDED, FAILED, CANCELLED).
bool is_terminal_state(const std::string& state);

}  // namespace shearcell::client
