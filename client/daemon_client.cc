// Why a socket monitor: ZeroMQ connects in the background and never reports a refused TCP
// connection to the caller; a request to a port nobody listens on just waits. The monitor's
// events (CONNECT_RETRIED without CONNECTED, HANDSHAKE_FAILED_*) tell "refused" and "not a
// ZeroMQ peer" apart from "connected but silent", so that the CLI fails fast with the reason
// instead of waiting out the whole timeout.
#include "daemon_client.h"

#include <netdb.h>
#include <sys/socket.h>

#include <cstring>
#include <ctime>
#include <random>
#include <regex>
#include <thread>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "interrupt.h"
#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/curve_keys.h"
#include "shearcell/proto/run.h"

namespace shearcell::client {

namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

/// How long a refused connection (or a failing handshake) is retried before giving up: long
/// enough for a daemon that is just binding its ports, short enough for a user at a prompt.
constexpr auto kRefusedGrace = 1500ms;
/// A TCP connection without a ZeroMQ greeting after this long is another program (libzmq's
/// I/O thread answers the handshake at once, however busy the daemon is).
constexpr auto kHandshakeGrace = 3s;

std::string utc_now() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  const auto millis =
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000;
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[64];
  std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec,
                static_cast<int>(millis));
  return buf;
}

json request_header(const std::string& type, const std::optional<std::string>& run,
                    std::uint64_t seq) {
  return {{"protocol", proto::kProtocol},
          {"type", type},
          {"run", run ? json(*run) : json(nullptr)},
          {"seq", seq},
          {"generation", nullptr},
          {"step", nullptr},
          {"sim_time", nullptr},
          {"wall_time", utc_now()}};
}

/// The major version of "shearcell/M.m"; -1 when malformed.
int protocol_major(const std::string& protocol) {
  static const std::regex pattern(R"(shearcell/([0-9]+)\.[0-9]+)");
  std::smatch m;
  if (!std::regex_match(protocol, m, pattern)) return -1;
  return std::stoi(m[1]);
}

std::string lower_words(std::string code) {
  for (char& c : code) c = c == '_' ? ' ' : static_cast<char>(std::tolower(c));
  return code;
}

std::string seconds_text(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g s", s);
  return buf;
}

/// Thrown inside exchange() when no reply came; turned into CommandError(6) by request().
struct NoReply {
  std::string reason;
  bool hopeless;  ///< refused or not a ZeroMQ peer: a retry will not help
  int exit = kExitUnreachable;
};

Message parse_frames(std::vector<zmq::message_t>& frames, bool with_topic) {
  Message m;
  std::size_t first = 0;
  if (with_topic) m.topic = frames.at(first++).to_string();
  if (frames.size() < first + 2) throw std::runtime_error("a message of too few frames");
  m.header = proto::parse_json_text(frames[first].to_string_view());
  m.body = proto::parse_json_text(frames[first + 1].to_string_view());
  for (std::size_t k = first + 2; k < frames.size(); ++k) m.frames.push_back(frames[k].to_string());
  return m;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

DaemonError::DaemonError(std::string code, std::string detail, json problem)
    : CommandError(exit_code_for(code),
                   [&] {
                     const int exit = exit_code_for(code);
                     if (exit == kExitRefused)
                       return "refused (" + lower_words(code) + "): " + detail;
                     if (exit == kExitNotFound) return "not found: " + detail;
                     if (exit == kExitBadArguments) return detail;
                     return "shearcelld: " + code + ": " + detail;
                   }()),
      code_(std::move(code)),
      detail_(std::move(detail)),
      problem_(std::move(problem)) {}

int exit_code_for(const std::string& code) {
  if (code == "INVALID_ARGUMENT" || code == "PAYLOAD_TOO_LARGE") return kExitBadArguments;
  if (code == "NOT_FOUND") return kExitNotFound;
  if (code == "CONFLICT" || code == "PRECONDITION_FAILED" || code == "UNAUTHENTICATED" ||
      code == "PERMISSION_DENIED" ||
      code == "UNAVAILABLE")
    return kExitRefused;
  if (code == "UNSUPPORTED_VERSION") return kExitProtocol;
  return kExitFailure;
}

std::string Message::type() const {
  return header.is_object() && header.contains("type") && header["type"].is_string()
             ? header["type"].get<std::string>()
             : std::string();
}

std::uint64_t Message::seq() const {
  return header.is_object() && header.contains("seq") && header["seq"].is_number_unsigned()
             ? header["seq"].get<std::uint64_t>()
             : 0;
}

std::string Endpoint::text() const {
  const bool v6 = host.find(':') != std::string::npos;
  return "tcp://" + (v6 ? "[" + host + "]" : host) + ":" + std::to_string(port);
}

Endpoint parse_endpoint(const std::string& endpoint, const std::string& option) {
  static const std::regex pattern(R"(tcp://(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.\-]+):([0-9]{1,5}))");
  std::smatch m;
  if (!std::regex_match(endpoint, m, pattern)) {
    throw CommandError(kExitBadArguments,
                       option + ": expected tcp://HOST:PORT (e.g. tcp://127.0.0.1:7601), got \"" +
                           endpoint + "\"");
  }
  Endpoint e;
  e.host = m[1];
  if (e.host.front() == '[') e.host = e.host.substr(1, e.host.size() - 2);
  e.port = std::stoi(m[2]);
  if (e.port < 1 || e.port > 65535) {
    throw CommandError(kExitBadArguments,
                       option + ": port must be in [1, 65535], got " + std::to_string(e.port));
  }
  return e;
}

std::string new_request_id() {
  std::random_device device;
  std::mt19937_64 rng((static_cast<std::uint64_t>(device()) << 32) ^ device() ^
                      static_cast<std::uint64_t>(Clock::now().time_since_epoch().count()));
  char buf[32];
  std::snprintf(buf, sizeof buf, "cli-%012llx%012llx",
                static_cast<unsigned long long>(rng() & 0xffffffffffffULL),
                static_cast<unsigned long long>(rng() & 0xffffffffffffULL));
  return buf;
}

bool is_terminal_state(const std::string& state) {
  return state == "SUCCEEDED" || state == "FAILED" || state == "CANCELLED";
}

// ---------------------------------------------------------------------------------------------
// DaemonClient

struct DaemonClient::Socket {
  zmq::socket_t socket, monitor;
  std::string endpoint;
  bool connected = false, handshake_ok = false, handshake_failed = false, lost = false;
  bool auth_refused = false;        ///< ZAP said no to our CURVE key
  bool mechanism_mismatch = false;  ///< one side CURVE, the other not
  int retried = 0;

  Socket(zmq::context_t& context, const std::string& at, int serial, const DaemonClient& client)
      : socket(context, zmq::socket_type::dealer),
        monitor(context, zmq::socket_type::pair),
        endpoint(at) {
    socket.set(zmq::sockopt::linger, 0);
    client.secure(socket);
    if (at.find('[') != std::string::npos) socket.set(zmq::sockopt::ipv6, true);
    const std::string address = "inproc://shearcell-monitor-" + std::to_string(serial);
    if (zmq_socket_monitor(socket.handle(), address.c_str(), ZMQ_EVENT_ALL) != 0) {
      throw zmq::error_t();
    }
    monitor.set(zmq::sockopt::linger, 0);
    monitor.connect(address);
    socket.connect(at);
  }
  ~Socket() { zmq_socket_monitor(socket.handle(), nullptr, 0); }

  /// Reads the monitor's pending events into the flags.
  void drain_monitor() {
    while (true) {
      std::vector<zmq::message_t> frames;
      zmq::recv_result_t got;
      try {
        got = zmq::recv_multipart(monitor, std::back_inserter(frames), zmq::recv_flags::dontwait);
      } catch (const zmq::error_t&) {
        return;
      }
      if (!got || frames.empty() || frames[0].size() < 2) return;
      std::uint16_t event = 0;
      std::memcpy(&event, frames[0].data(), sizeof event);
      std::uint32_t value = 0;
      if (frames[0].size() >= 6) std::memcpy(&value, frames[0].data<char>() + 2, sizeof value);
      if (event == ZMQ_EVENT_HANDSHAKE_FAILED_AUTH) auth_refused = true;
      if (event == ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL &&
          value == ZMQ_PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH) {
        mechanism_mismatch = true;
      }
      switch (event) {
        case ZMQ_EVENT_CONNECTED:
          connected = true;
          break;
        case ZMQ_EVENT_CONNECT_RETRIED:
          ++retried;
          break;
        case ZMQ_EVENT_HANDSHAKE_SUCCEEDED:
          handshake_ok = true;
          break;
        case ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL:
        case ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL:
        case ZMQ_EVENT_HANDSHAKE_FAILED_AUTH:
          handshake_failed = true;
          break;
        case ZMQ_EVENT_DISCONNECTED:
          if (handshake_ok)
            lost = true;
          else
            handshake_failed = handshake_failed || connected;
          break;
        default:
          break;
      }
    }
  }
};

DaemonClient::DaemonClient(ConnectionOptions options)
    : options_(std::move(options)),
      endpoint_(parse_endpoint(options_.server)),
      context_(std::make_unique<zmq::context_t>(1)) {
  if (!(options_.timeout_seconds > 0)) {
    throw CommandError(kExitBadArguments, "--timeout: must be > 0 seconds");
  }
  if (options_.retries < 0) throw CommandError(kExitBadArguments, "--retries: must be >= 0");
  if (options_.server_key.empty() != options_.client_key_file.empty()) {
    throw CommandError(kExitBadArguments,
                       options_.server_key.empty()
                           ? "--client-key: given without --server-key (CURVE needs the "
                             "daemon's public key too)"
                           : "--server-key: given without --client-key (CURVE needs this "
                             "client's keypair too: make one with `shearcell keygen`)");
  }
  if (!options_.server_key.empty()) {
    if (!proto::curve_available()) {
      throw CommandError(kExitBadArguments,
                         "--server-key: this libzmq was built without CURVE (libsodium)");
    }
    try {
      curve_server_ = proto::read_public_key(options_.server_key, "--server-key");
      const proto::CurveKeypair mine = proto::read_keypair_file(options_.client_key_file);
      curve_public_ = mine.public_key;
      curve_secret_ = mine.secret_key;
    } catch (const proto::KeyError& e) {
      const std::string what = e.what();
      throw CommandError(kExitBadArguments,
                         what.rfind("--", 0) == 0 ? what : "--client-key " + what);
    }
  }
}

void DaemonClient::secure(zmq::socket_t& socket) const {
  if (curve_server_.empty()) return;
  socket.set(zmq::sockopt::curve_serverkey, curve_server_);
  socket.set(zmq::sockopt::curve_publickey, curve_public_);
  socket.set(zmq::sockopt::curve_secretkey, curve_secret_);
}

DaemonClient::~DaemonClient() {
  control_.reset();
  snapshots_.reset();
  context_->close();
}

zmq::context_t& DaemonClient::context() { return *context_; }

std::unique_ptr<DaemonClient::Socket> DaemonClient::open(const std::string& endpoint,
                                                         const std::string& what) {
  // A host that does not resolve is said so at once (ZeroMQ would retry it quietly).
  const Endpoint e = parse_endpoint(endpoint, what);
  addrinfo hints{};
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  const int rc = ::getaddrinfo(e.host.c_str(), nullptr, &hints, &found);
  if (rc != 0) {
    throw CommandError(kExitUnreachable, "cannot reach shearcelld at " + options_.server +
                                             ": cannot resolve host \"" + e.host +
                                             "\": " + ::gai_strerror(rc));
  }
  ::freeaddrinfo(found);
  static int serial = 0;
  try {
    return std::make_unique<Socket>(*context_, e.text(), ++serial, *this);
  } catch (const zmq::error_t& err) {
    throw CommandError(kExitUnreachable,
                       "cannot reach shearcelld at " + endpoint + ": " + err.what());
  }
}

namespace {
/// Why a handshake failed, as far as the monitor tells: a refused CURVE key, CURVE on one
/// side only, or a peer that is no ZeroMQ socket at all.
NoReply handshake_failure(bool auth_refused, bool mechanism_mismatch, bool curve) {
  if (auth_refused) {
    return {
        "the daemon refused this client's CURVE key (its public key is not in the daemon's "
        "--curve-authorized-keys)",
        true, kExitRefused};
  }
  if (mechanism_mismatch) {
    return {curve ? "the daemon does not use CURVE here (leave out --server-key and --client-key)"
                  : "the daemon requires CURVE encryption: give --server-key and --client-key "
                    "(or SHEARCELL_SERVER_KEY and SHEARCELL_CLIENT_KEY)",
            true, kExitRefused};
  }
  if (curve) {
    return {"no CURVE handshake (a wrong --server-key, or not a shearcelld ZeroMQ port?)", true};
  }
  return {"no ZeroMQ handshake (is this the REST port, or another program?)", true};
}
}  // namespace

Message DaemonClient::exchange(Socket& s, const std::string& type,
                               const std::optional<std::string>& run, const json& body,
                               std::uint64_t seq) {
  std::array<zmq::message_t, 2> out{zmq::message_t(request_header(type, run, seq).dump()),
                                    zmq::message_t(body.dump())};
  // With nothing connected yet, DEALER queues the request until the connection is up.
  if (!zmq::send_multipart(s.socket, out, zmq::send_flags::dontwait)) {
    throw NoReply{"cannot queue the request", false};
  }
  const auto start = Clock::now();
  const auto timeout = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options_.timeout_seconds));
  while (true) {
    const auto now = Clock::now();
    if (now - start >= timeout) {
      s.drain_monitor();
      if (!s.connected && s.retried > 0) throw NoReply{"connection refused", true};
      if (!s.connected) {
        throw NoReply{"no connection within " + seconds_text(options_.timeout_seconds), false};
      }
      if (!s.handshake_ok) throw handshake_failure(s.auth_refused, s.mechanism_mismatch, curve());
      throw NoReply{"no reply to " + type + " within " + seconds_text(options_.timeout_seconds),
                    false};
    }
    if (interrupted()) throw CommandError(130, "interrupted");
    zmq::pollitem_t items[] = {{s.socket.handle(), 0, ZMQ_POLLIN, 0},
                               {s.monitor.handle(), 0, ZMQ_POLLIN, 0}};
    try {
      zmq::poll(items, 2, std::chrono::milliseconds(50));
    } catch (const zmq::error_t& e) {
      if (e.num() == EINTR) continue;
      throw;
    }
    if (items[1].revents & ZMQ_POLLIN) s.drain_monitor();
    if (items[0].revents & ZMQ_POLLIN) {
      std::vector<zmq::message_t> frames;
      (void)zmq::recv_multipart(s.socket, std::back_inserter(frames));
      try {
        return parse_frames(frames, false);
      } catch (const std::exception& e) {
        throw CommandError(kExitProtocol,
                           "shearcelld at " + options_.server +
                               " answered something that is not a shearcell/1.0 reply (" +
                               e.what() + "); this client speaks " + std::string(proto::kProtocol));
      }
    }
    // Refused, or connected to something that is not a ZeroMQ peer: give up early.
    if (Clock::now() - start > kRefusedGrace) {
      if (!s.connected && s.retried >= 2) throw NoReply{"connection refused", true};
      if (s.handshake_failed && !s.handshake_ok)
        throw handshake_failure(s.auth_refused, s.mechanism_mismatch, curve());
    }
    if (s.connected && !s.handshake_ok && Clock::now() - start > kHandshakeGrace) {
      throw handshake_failure(s.auth_refused, s.mechanism_mismatch, curve());
    }
    if (s.lost) {
      s.lost = false;
      throw NoReply{"the connection was lost during " + type, false};
    }
  }
}

void DaemonClient::say_hello(Socket& s) {
  const json body = {{"client", options_.client_name},
                     {"protocols", {proto::kProtocol}},
                     {"token", options_.token.empty() ? json(nullptr) : json(options_.token)}};
  const Message reply = exchange(s, "hello/v1", std::nullopt, body, next_seq_++);
  const std::string ours(proto::kProtocol);
  if (reply.type() == "error/v1") {
    const std::string code = reply.body.value("code", "");
    const std::string detail = reply.body.value("detail", "");
    if (code == "UNSUPPORTED_VERSION") {
      std::smatch m;
      static const std::regex speaks(R"(speaks (shearcell/[0-9]+\.[0-9]+))");
      const std::string theirs =
          std::regex_search(detail, m, speaks) ? std::string(m[1]) : std::string("another version");
      throw CommandError(kExitProtocol,
                         "shearcelld speaks protocol " + theirs + ", this client " + ours);
    }
    throw DaemonError(code, detail, reply.body);
  }
  const std::string theirs = reply.body.is_object() ? reply.body.value("protocol", "") : "";
  const std::string header_protocol =
      reply.header.is_object() ? reply.header.value("protocol", "") : "";
  if (reply.type() != "hello_reply/v1" || protocol_major(theirs) != protocol_major(ours) ||
      protocol_major(header_protocol) != protocol_major(ours)) {
    throw CommandError(
        kExitProtocol,
        "shearcelld speaks protocol " +
            (theirs.empty() ? (header_protocol.empty() ? std::string("unknown") : header_protocol)
                            : theirs) +
            ", this client " + ours);
  }
  hello_ = reply.body;
}

void DaemonClient::connect_once() {
  if (control_) return;
  std::unique_ptr<Socket> s = open(options_.server, "--server");
  say_hello(*s);  // throws NoReply when nothing answers
  control_ = std::move(s);
}

void DaemonClient::connect() {
  try {
    connect_once();
  } catch (const NoReply& e) {
    throw CommandError(e.exit, "cannot reach shearcelld at " + options_.server + ": " + e.reason);
  }
}

Message DaemonClient::request(const std::string& type, const std::optional<std::string>& run,
                              const json& body, Retry retry) {
  const int attempts = 1 + options_.retries;
  bool said_hello_again = false;
  for (int attempt = 1;; ++attempt) {
    Message reply;
    bool sent = false;
    try {
      connect_once();
      sent = true;
      reply = exchange(*control_, type, run, body, next_seq_++);
    } catch (const NoReply& e) {
      control_.reset();  // a late reply must not be taken for the next request's
      // A request that went out is sent again only when that is safe; a hello may always be.
      const bool may_retry = !sent || retry == Retry::idempotent;
      if (e.hopeless || !may_retry || attempt >= attempts) {
        std::string message = "cannot reach shearcelld at " + options_.server + ": " + e.reason;
        if (sent && retry == Retry::never && !e.hopeless) {
          message += " (the request may have been applied: check with `shearcell get`)";
        } else if (attempt > 1) {
          message += " (" + std::to_string(attempt) + " attempts)";
        }
        throw CommandError(e.exit, message);
      }
      continue;
    }
    if (reply.type() == "error/v1") {
      const std::string code = reply.body.value("code", "");
      const std::string detail = reply.body.value("detail", "");
      // A daemon that restarted forgot this connection's hello: say it again, once.
      if (code == "UNAUTHENTICATED" && !said_hello_again &&
          detail.find("hello/v1") != std::string::npos) {
        said_hello_again = true;
        control_.reset();
        --attempt;
        continue;
      }
      if (code == "UNAVAILABLE" && attempt < attempts) {
        std::this_thread::sleep_for(1s);
        continue;
      }
      throw DaemonError(code, detail, reply.body);
    }
    return reply;
  }
}

Message DaemonClient::snapshot_request(const std::string& run) {
  connect();
  const int attempts = 1 + options_.retries;
  for (int attempt = 1;; ++attempt) {
    try {
      if (!snapshots_) {
        std::unique_ptr<Socket> s = open(snapshot_endpoint(), "snapshot endpoint");
        say_hello(*s);
        snapshots_ = std::move(s);
      }
      Message reply = exchange(*snapshots_, "get_snapshot/v1", run, json::object(), next_seq_++);
      if (reply.type() == "error/v1") {
        throw DaemonError(reply.body.value("code", ""), reply.body.value("detail", ""), reply.body);
      }
      return reply;
    } catch (const NoReply& e) {
      snapshots_.reset();
      if (e.hopeless || attempt >= attempts) {
        throw CommandError(e.exit, "cannot reach shearcelld's snapshot socket at " +
                                       snapshot_endpoint() + ": " + e.reason);
      }
    }
  }
}

namespace {
std::string endpoint_from_hello(const json& hello, const char* name, const Endpoint& control,
                                int offset) {
  if (hello.is_object() && hello.contains("endpoints") && hello["endpoints"].is_object() &&
      hello["endpoints"].contains(name) && hello["endpoints"][name].is_string()) {
    Endpoint listed = parse_endpoint(hello["endpoints"][name].get<std::string>(), name);
    // A daemon bound to a wildcard address lists it; connect to the host we reached.
    if (listed.host == "0.0.0.0" || listed.host == "::" || listed.host == "*") {
      listed.host = control.host;
    }
    return listed.text();
  }
  Endpoint e = control;
  e.port += offset;
  return e.text();
}
}  // namespace

std::string DaemonClient::data_endpoint() const {
  return endpoint_from_hello(hello_, "data", endpoint_, 1);
}

std::string DaemonClient::snapshot_endpoint() const {
  return endpoint_from_hello(hello_, "snapshot", endpoint_, 2);
}

double DaemonClient::heartbeat_seconds() const {
  if (hello_.is_object() && hello_.contains("heartbeat_interval") &&
      hello_["heartbeat_interval"].is_number() && hello_["heartbeat_interval"].get<double>() > 0) {
    return hello_["heartbeat_interval"].get<double>();
  }
  return 1.0;
}

// ---------------------------------------------------------------------------------------------
// RunFollower

RunFollower::RunFollower(DaemonClient& client, std::string run)
    : client_(client), run_(std::move(run)) {}

RunFollower::~RunFollower() = default;

void RunFollower::connect_sub() {
  client_.connect();
  sub_ = std::make_unique<zmq::socket_t>(client_.context(), zmq::socket_type::sub);
  sub_->set(zmq::sockopt::linger, 0);
  client_.secure(*sub_);
  sub_->set(zmq::sockopt::rcvhwm, 100000);
  sub_->set(zmq::sockopt::subscribe, "r/" + run_ + "/");
  sub_->set(zmq::sockopt::subscribe, "sys/hb/");
  const std::string endpoint = client_.data_endpoint();
  try {
    sub_->connect(endpoint);
  } catch (const zmq::error_t& e) {
    throw CommandError(kExitUnreachable,
                       "cannot follow the stream at " + endpoint + ": " + e.what());
  }
  // The first heartbeat proves that the subscription has reached the publisher: from then
  // on nothing published is missed, so the state taken next is followed without a hole.
  const auto deadline =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(3 * client_.heartbeat_seconds() + 0.5));
  std::vector<Message> early;
  while (true) {
    if (interrupted()) throw CommandError(130, "interrupted");
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() <= 0) {
      throw CommandError(kExitUnreachable, "cannot follow the stream at " + endpoint +
                                               ": no heartbeat within " +
                                               seconds_text(3 * client_.heartbeat_seconds() + 0.5));
    }
    std::optional<Message> m = receive(std::min(left, std::chrono::milliseconds(100)));
    if (!m) continue;
    if (m->topic == "sys/hb/") {
      last_heartbeat_ = Clock::now();
      heartbeats_.clear();
      heartbeats_.push_back(*m);
      break;
    }
    early.push_back(std::move(*m));
  }
  inbox_.clear();
  for (Message& m : early) inbox_.push_back(std::move(m));
}

Message RunFollower::resync() {
  Message state = client_.request("get_state/v1", run_, json::object());
  state.topic = state_topic();
  state_ = state.body;
  state_seq_ = state.seq();
  return state;
}

Message RunFollower::start() {
  connect_sub();
  last_seq_.clear();
  return resync();
}

std::optional<Message> RunFollower::receive(std::chrono::milliseconds wait) {
  zmq::pollitem_t item{sub_->handle(), 0, ZMQ_POLLIN, 0};
  try {
    if (zmq::poll(&item, 1, wait) <= 0) return std::nullopt;
  } catch (const zmq::error_t& e) {
    if (e.num() == EINTR) return std::nullopt;
    throw;
  }
  std::vector<zmq::message_t> frames;
  (void)zmq::recv_multipart(*sub_, std::back_inserter(frames));
  try {
    return parse_frames(frames, true);
  } catch (const std::exception&) {
    return std::nullopt;  // not a message of this protocol: ignored, as unknown types are
  }
}

Followed RunFollower::next(std::chrono::milliseconds wait) {
  const auto deadline = Clock::now() + wait;
  const auto silence = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(3 * client_.heartbeat_seconds()));
  while (true) {
    if (!pending_.empty()) {
      Followed f = std::move(pending_.front());
      pending_.erase(pending_.begin());
      return f;
    }
    if (interrupted()) return {};
    std::optional<Message> m;
    if (!inbox_.empty()) {
      m = std::move(inbox_.front());
      inbox_.pop_front();
    } else {
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
      m = receive(std::clamp(left, std::chrono::milliseconds(0), std::chrono::milliseconds(100)));
    }
    if (!m) {
      if (Clock::now() - last_heartbeat_ > silence) {
        // The daemon or the connection is gone: reconnect, then resync (DAEMON.md).
        connect_sub();
        last_seq_.clear();
        Followed f;
        f.event = FollowEvent::reconnected;
        f.message = resync();
        return f;
      }
      if (Clock::now() >= deadline) return {};
      continue;
    }

    if (m->topic == "sys/hb/") {
      last_heartbeat_ = Clock::now();
      const std::uint64_t beat = m->seq();
      if (!heartbeats_.empty() && beat <= heartbeats_.back().seq()) {
        // Sequence numbers restart with the daemon: everything known is stale.
        heartbeats_.clear();
        heartbeats_.push_back(*m);
        last_seq_.clear();
        Followed f;
        f.event = FollowEvent::resynced;
        f.message = resync();
        return f;
      }
      heartbeats_.push_back(*m);
      // A heartbeat's last_seq may run ahead of what the publisher has sent yet; the claims
      // of the one two beats back are surely sent by now, so only they are checked.
      if (heartbeats_.size() < 3) continue;
      const Message checked = heartbeats_.front();
      heartbeats_.pop_front();
      const json& claims = checked.body.is_object() && checked.body.contains("last_seq")
                               ? checked.body["last_seq"]
                               : json::object();
      if (!claims.is_object()) continue;
      const std::string prefix = "r/" + run_ + "/";
      bool resync_needed = false;
      for (const auto& [topic, value] : claims.items()) {
        if (topic.rfind(prefix, 0) != 0 || !value.is_number_unsigned()) continue;
        const auto claim = value.get<std::uint64_t>();
        if (topic == state_topic()) {
          if (claim > state_seq_) resync_needed = true;
          continue;
        }
        auto it = last_seq_.find(topic);
        if (it != last_seq_.end() && claim > it->second) {
          Followed f;
          f.event = FollowEvent::gap;
          f.topic = topic;
          f.lost = claim - it->second;
          it->second = claim;
          pending_.push_back(std::move(f));
        }
      }
      if (resync_needed) {
        Followed f;
        f.event = FollowEvent::resynced;
        f.message = resync();
        pending_.push_back(std::move(f));
      }
      continue;
    }

    if (m->topic == state_topic()) {
      const std::uint64_t seq = m->seq();
      if (seq <= state_seq_) continue;  // the state already covers it
      if (seq != state_seq_ + 1) {
        Followed f;
        f.event = FollowEvent::resynced;
        f.message = resync();
        if (seq > state_seq_) {  // published after the state was read: applies on top
          state_seq_ = seq;
          if (m->type() == "state/v1") state_ = m->body;
          Followed later;
          later.message = std::move(*m);
          later.event = FollowEvent::message;
          pending_.push_back(std::move(later));
        }
        return f;
      }
      state_seq_ = seq;
      if (m->type() == "state/v1") state_ = m->body;
      Followed f;
      f.event = FollowEvent::message;
      f.message = std::move(*m);
      return f;
    }

    // Another topic of the run: its first seq is the start, then +1 each.
    const std::uint64_t seq = m->seq();
    auto it = last_seq_.find(m->topic);
    if (it != last_seq_.end() && seq <= it->second) continue;  // late: counted as lost already
    Followed f;
    f.event = FollowEvent::message;
    if (it != last_seq_.end() && seq > it->second + 1) {
      Followed gap;
      gap.event = FollowEvent::gap;
      gap.topic = m->topic;
      gap.lost = seq - it->second - 1;
      last_seq_[m->topic] = seq;
      f.message = std::move(*m);
      pending_.push_back(std::move(f));
      return gap;
    }
    last_seq_[m->topic] = seq;
    f.message = std::move(*m);
    return f;
  }
}

}  // namespace shearcell::client
