// The sockets are created and bound in start(), on the caller's thread, so that a port that
// cannot be bound is an error of start(); each is then used by its own thread only (handing
// a socket to a new thread is allowed: starting the thread is a full memory barrier).
//
// Requests are answered synchronously, one at a time per socket, so replies come in request
// order as DAEMON.md promises. pause/v1 and cancel/v1 may wait for a worker's slice boundary,
// delete/v1 until the worker has let the run go; snapshots have a socket and thread of their
// own so that copying grains need not delay a control reply (get_snapshot/v1 on the control
// socket is served too, in line with the other requests).
#include "zmq_api.h"

#include "metric_families.h"

#include <array>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstring>
#include <ctime>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <thread>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "run_documents.h"
#include "run_store.h"
#include "zap_authenticator.h"
#include "zmq_envelope.h"

namespace shearcell::server {

using nlohmann::json;
using proto::ErrorCode;
using proto::ProtoError;
using zmq_envelope::parse_protocol;
using zmq_envelope::parse_request;
using zmq_envelope::read_header_echo;
using zmq_envelope::Request;

namespace {

std::string endpoint_for(const std::string& address, int port) {
  const std::string host = address.find(':') != std::string::npos ? "[" + address + "]" : address;
  return "tcp://" + host + ":" + (port == 0 ? std::string("*") : std::to_string(port));
}

int port_of(const std::string& endpoint) {
  const std::size_t colon = endpoint.rfind(':');
  return colon == std::string::npos ? 0 : std::atoi(endpoint.c_str() + colon + 1);
}

/// The connections that said hello with a valid token, and its principal, per socket;
/// bounded (the oldest are forgotten, and must say hello again).
class Sessions {
 public:
  explicit Sessions(std::size_t capacity) : capacity_(capacity) {}
  const Principal* find(const std::string& id) const {
    const auto it = principals_.find(id);
    return it == principals_.end() ? nullptr : &it->second;
  }
  void add(const std::string& id, Principal principal) {
    const bool fresh = !principals_.contains(id);
    principals_[id] = std::move(principal);
    if (!fresh) return;
    order_.push_back(id);
    while (order_.size() > capacity_) {
      principals_.erase(order_.front());
      order_.pop_front();
    }
  }

 private:
  std::size_t capacity_;
  std::map<std::string, Principal> principals_;
  std::deque<std::string> order_;
};

/// The scope each request type needs (hello/v1 and version/v1 need none: they authenticate).
Scope needed_scope(const std::string& type) {
  if (type == "delete/v1") return Scope::admin;
  if (type == "submit/v1" || type == "patch/v1" || type == "pause/v1" || type == "resume/v1" ||
      type == "cancel/v1")
    return Scope::control;
  return Scope::read;
}

std::string random_session_id() {
  static std::mutex mutex;
  static std::mt19937_64 rng{std::random_device{}()};
  std::lock_guard lock(mutex);
  char buf[16];
  std::snprintf(buf, sizeof buf, "s-%08x", static_cast<unsigned>(rng() & 0xffffffffu));
  return buf;
}

}  // namespace

struct ZmqApi::Impl {
  RunEngine& engine;
  EventBus& bus;
  const ZmqConfig config;
  zmq::context_t context{1};
  std::optional<zmq::socket_t> control, data, snapshots;
  std::thread control_thread, data_thread, snapshot_thread;
  std::atomic<bool> stopping{false};
  bool started = false;
  std::unique_ptr<ZapAuthenticator> zap;  // with CURVE only
  std::atomic<std::uint64_t> revoked_requests{0};
  ZmqEndpoints endpoints;
  std::shared_ptr<EventQueue> queue;

  mutable std::mutex metrics_mutex;
  std::map<std::string, std::uint64_t> published;                         // by type
  std::map<std::pair<std::string, std::string>, std::uint64_t> requests;  // (type, code)

  Impl(RunEngine& e, EventBus& b, ZmqConfig c) : engine(e), bus(b), config(std::move(c)) {}

  void serve_requests(zmq::socket_t& socket, bool snapshot_socket);
  void publish_loop();
  std::vector<zmq::message_t> answer(const std::string& peer, std::vector<zmq::message_t> frames,
                                     Sessions& sessions, bool snapshot_socket);
  std::vector<zmq::message_t> dispatch(const std::string& peer, const Request& request,
                                       Sessions& sessions, bool snapshot_socket);
  std::vector<zmq::message_t> state_reply(const std::string& id);
  /// The run of header.run; not_found when there is none.
  proto::Run require_run(const Request& r) const;
  std::vector<zmq::message_t> snapshot_reply(const Request& request);
  /// Counted by known request types only, so that the label's cardinality is bounded.
  void count_request(const std::string& type, const std::string& code) {
    static const std::set<std::string> known = {
        "hello/v1",    "version/v1",     "submit/v1",  "list/v1",         "get/v1",
        "delete/v1",   "get_state/v1",   "patch/v1",   "pause/v1",        "resume/v1",
        "cancel/v1",   "observables/v1", "profile/v1", "get_snapshot/v1", "list_files/v1",
        "get_file/v1", "get_logs/v1"};
    std::lock_guard lock(metrics_mutex);
    ++requests[{known.count(type) ? type : "other", code}];
  }
  std::uint64_t dropped() const { return queue ? queue->dropped() : 0; }
};

namespace {

std::vector<zmq::message_t> json_frames(const json& header, const json& body) {
  std::vector<zmq::message_t> out;
  // Bytes that are not UTF-8 (an error's detail may echo them) become U+FFFD, not a throw.
  out.emplace_back(header.dump(-1, ' ', false, json::error_handler_t::replace));
  out.emplace_back(body.dump(-1, ' ', false, json::error_handler_t::replace));
  return out;
}

const std::string& require_run_id(const Request& r) {
  if (r.run.empty()) {
    throw ProtoError(ErrorCode::invalid_argument, "header.run: required for " + r.type);
  }
  if (!is_valid_run_id(r.run)) throw ProtoError(ErrorCode::not_found, "no run " + r.run);
  return r.run;
}

/// For the requests about no run yet (submit/v1, list/v1).
void require_no_run_id(const Request& r) {
  if (!r.run.empty()) {
    throw ProtoError(ErrorCode::invalid_argument,
                     "header.run: must be null for " + r.type + ", got \"" + r.run + "\"");
  }
}

/// Refuses the first key of the body that `known` lacks (all of them when it is empty).
void require_known_keys(const Request& r, std::initializer_list<const char*> known) {
  for (const auto& item : r.body.items()) {
    bool found = false;
    for (const char* k : known) found = found || item.key() == k;
    if (found) continue;
    std::string list;
    for (const char* k : known) list += (list.empty() ? "" : ", ") + std::string(k);
    throw ProtoError(
        ErrorCode::invalid_argument,
        item.key() + ": unknown key; " +
            (list.empty() ? r.type + " takes an empty body {}" : "known keys: " + list));
  }
}

/// body[key] when it is a string; nullopt when absent or null.
std::optional<std::string> optional_string(const json& body, const char* key) {
  if (!body.contains(key) || body[key].is_null()) return std::nullopt;
  if (!body[key].is_string()) {
    throw ProtoError(ErrorCode::invalid_argument,
                     std::string(key) + ": expected a string or null, got " + body[key].dump());
  }
  return body[key].get<std::string>();
}

/// body[key] when it is an integer >= 0; nullopt when absent or null.
std::optional<std::uint64_t> optional_unsigned(const json& body, const char* key) {
  if (!body.contains(key) || body[key].is_null()) return std::nullopt;
  if (!body[key].is_number_unsigned()) {
    throw ProtoError(
        ErrorCode::invalid_argument,
        std::string(key) + ": expected an integer >= 0 or null, got " + body[key].dump());
  }
  return body[key].get<std::uint64_t>();
}

}  // namespace

std::vector<zmq::message_t> ZmqApi::Impl::answer(const std::string& peer,
                                                 std::vector<zmq::message_t> frames,
                                                 Sessions& sessions, bool snapshot_socket) {
  // Routing frames: the identity, and REQ's empty delimiter; sent back before the reply.
  std::vector<zmq::message_t> reply;
  std::size_t first = 1;
  reply.emplace_back(frames[0].data(), frames[0].size());
  if (frames.size() > 1 && frames[1].size() == 0) {
    reply.emplace_back();
    first = 2;
  }
  Request request;
  std::vector<zmq::message_t> payload;
  try {
    if (frames.size() - first != 2) {
      throw ProtoError(ErrorCode::invalid_argument, "expected 2 frames (header, body), got " +
                                                        std::to_string(frames.size() - first));
    }
    try {
      request =
          parse_request(frames[first].to_string_view(), frames[first + 1].to_string_view());
    } catch (const ProtoError&) {
      // Still echo what could be read of the header in the error.
      read_header_echo(frames[first].to_string_view(), request);
      throw;
    }
    payload = dispatch(peer, request, sessions, snapshot_socket);
    count_request(request.type, "OK");
  } catch (const std::exception& e) {
    ErrorCode code = ErrorCode::internal;
    if (const auto* p = dynamic_cast<const ProtoError*>(&e)) {
      code = p->code();
    } else if (dynamic_cast<const StoreArgumentError*>(&e) ||
               dynamic_cast<const proto::SceneError*>(&e)) {
      code = ErrorCode::invalid_argument;
    }
    const std::string instance = (request.type.empty() ? std::string("request") : request.type) +
                                 "#" + std::to_string(request.seq);
    json header = daemon_header("error/v1", request.seq);
    // A caller without the right to read learns nothing of a run, not even that it exists.
    const bool may_read = !config.access || config.access->open() ||
                          (code != ErrorCode::unauthenticated && sessions.find(peer) != nullptr);
    if (may_read && !request.run.empty() && is_valid_run_id(request.run)) {
      if (const auto run = engine.get(request.run)) {
        header = run_header("error/v1", request.seq, *run);
      }
    }
    payload = json_frames(header, proto::problem_json(code, e.what(), instance));
    count_request(request.type.empty() ? "malformed" : request.type,
                  std::string(proto::code_name(code)));
  }
  for (auto& frame : payload) reply.push_back(std::move(frame));
  return reply;
}

std::vector<zmq::message_t> ZmqApi::Impl::dispatch(const std::string& peer, const Request& r,
                                                   Sessions& sessions, bool snapshot_socket) {
  if (r.type == "hello/v1" || r.type == "version/v1") {  // version/v1: hello by another name
    const json& protocols = r.body.contains("protocols") ? r.body["protocols"] : json();
    if (!protocols.is_array() || protocols.empty()) {
      throw ProtoError(ErrorCode::invalid_argument,
                       "hello.protocols: required, a non-empty array such as "
                       "[\"shearcell/1.0\"]");
    }
    std::optional<std::string> chosen;
    for (const json& p : protocols) {
      if (!p.is_string()) {
        throw ProtoError(ErrorCode::invalid_argument, "hello.protocols: expected strings");
      }
      const auto v = parse_protocol(p.get<std::string>());
      if (v && v->first == proto::kProtocolMajor) {
        chosen = std::string(proto::kProtocol);  // minors only add: we speak ours
        break;
      }
    }
    if (!chosen) {
      throw ProtoError(ErrorCode::unsupported_version, "hello.protocols: this daemon speaks " +
                                                           std::string(proto::kProtocol) +
                                                           ", offered " + protocols.dump());
    }
    std::optional<Principal> principal = Principal{Scope::admin, ""};
    if (config.access && !config.access->open()) {
      const json& token = r.body.contains("token") ? r.body["token"] : json();
      principal = token.is_string() ? config.access->find(token.get<std::string>()) : std::nullopt;
      if (!principal) {
        throw ProtoError(ErrorCode::unauthenticated,
                         token.is_string() ? "hello.token: wrong token"
                                           : "hello.token: this daemon requires a token");
      }
    }
    sessions.add(peer, *principal);
    const json body = {{"server", "shearcelld " + config.version},
                       {"protocol", *chosen},
                       {"session", random_session_id()},
                       {"endpoints",
                        {{"control", endpoints.control},
                         {"data", endpoints.data},
                         {"snapshot", endpoints.snapshot}}},
                       {"heartbeat_interval", config.heartbeat_seconds},
                       {"data_high_water_mark", config.data_high_water_mark},
                       {"max_message_bytes", config.max_message_bytes},
                       {"formats", formats_json()},
                       {"security", zap ? "curve" : "none"}};
    return json_frames(daemon_header("hello_reply/v1", r.seq), body);
  }
  if (config.access && !config.access->open()) {
    const Principal* principal = sessions.find(peer);
    if (!principal) throw ProtoError(ErrorCode::unauthenticated, "send hello/v1 with the token first");
    const Scope needed = needed_scope(r.type);
    if (!principal->may(needed)) {
      throw ProtoError(ErrorCode::permission_denied,
                       r.type + " needs a token of scope " + std::string(scope_name(needed)) +
                           "; this connection's has scope " +
                           std::string(scope_name(principal->scope)));
    }
  }
  if (snapshot_socket) {
    if (r.type == "get_snapshot/v1") return snapshot_reply(r);
    throw ProtoError(ErrorCode::invalid_argument,
                     "header.type: the snapshot socket answers hello/v1 and get_snapshot/v1, "
                     "got \"" +
                         r.type + "\"");
  }
  // The REST operations, in the order of DAEMON.md's Requests table.
  if (r.type == "submit/v1") {
    require_no_run_id(r);
    const auto [run, created] = submit_create_request(engine, r.body);
    return json_frames(run_header("submit_reply/v1", r.seq, run),
                       {{"run", proto::run_to_json(run)}, {"created", created}});
  }
  if (r.type == "list/v1") {
    require_no_run_id(r);
    require_known_keys(r, {"state", "label_selector", "limit", "page_token"});
    std::vector<std::string> selectors;
    if (auto selector = optional_string(r.body, "label_selector")) selectors.push_back(*selector);
    const ListQuery query = make_list_query(optional_string(r.body, "state"), selectors,
                                            optional_unsigned(r.body, "limit"),
                                            optional_string(r.body, "page_token").value_or(""));
    return json_frames(daemon_header("list_reply/v1", r.seq), list_page_json(engine.list(query)));
  }
  if (r.type == "get/v1") {
    require_known_keys(r, {});
    const proto::Run run = require_run(r);
    return json_frames(run_header("run/v1", r.seq, run), proto::run_to_json(run));
  }
  if (r.type == "get_state/v1") {
    require_known_keys(r, {});
    return state_reply(require_run_id(r));
  }
  if (r.type == "patch/v1") {
    const std::string& id = require_run_id(r);
    if (!r.body.contains("control") || !r.body["control"].is_object()) {
      throw ProtoError(ErrorCode::invalid_argument,
                       "control: required, a merge patch of spec.control");
    }
    std::optional<std::uint64_t> if_generation;
    if (r.body.contains("if_generation") && !r.body["if_generation"].is_null()) {
      if (!r.body["if_generation"].is_number_unsigned()) {
        throw ProtoError(ErrorCode::invalid_argument,
                         "if_generation: expected an integer >= 1 or null, got " +
                             r.body["if_generation"].dump());
      }
      if_generation = r.body["if_generation"].get<std::uint64_t>();
    }
    require_known_keys(r, {"control", "if_generation"});
    if (!engine.get(id)) throw ProtoError(ErrorCode::not_found, "no run " + id);
    engine.patch_control(id, r.body["control"], if_generation,
                         {{"via", "zmq"}, {"request", "patch/v1"}, {"seq", r.seq}});
    return state_reply(id);
  }
  if (r.type == "pause/v1" || r.type == "resume/v1" || r.type == "cancel/v1") {
    require_known_keys(r, {});
    require_run(r);
    const std::string& id = r.run;
    // The engine judges the state (DAEMON.md, States): a PENDING run may be paused, a
    // terminal one neither paused nor resumed, SUCCEEDED and FAILED not cancelled.
    if (r.type == "pause/v1") {
      engine.pause(id);
    } else if (r.type == "resume/v1") {
      engine.resume(id);
    } else {
      engine.cancel(id);
    }
    return state_reply(id);
  }
  if (r.type == "delete/v1") {
    require_known_keys(r, {});
    const proto::Run run = require_run(r);
    engine.remove(run.metadata.id);  // a live run is cancelled first
    return json_frames(
        run_header("delete_reply/v1", r.seq, run),
        {{"run", run.metadata.id}, {"cancelled", !proto::is_terminal(run.status.state)}});
  }
  if (r.type == "observables/v1") {
    require_known_keys(r, {"since_step", "limit"});
    const std::uint64_t since_step = optional_unsigned(r.body, "since_step").value_or(0);
    const std::uint64_t limit =
        optional_unsigned(r.body, "limit").value_or(config.max_observable_rows);
    if (limit < 1 || limit > config.max_observable_rows) {
      throw ProtoError(ErrorCode::invalid_argument, "limit: must be in [1, " +
                                                        std::to_string(config.max_observable_rows) +
                                                        "], got " + std::to_string(limit));
    }
    const proto::Run run = require_run(r);
    const ObservableSamples samples =
        observable_samples(engine, run.metadata.id, since_step, static_cast<std::size_t>(limit));
    return json_frames(run_header("observables_reply/v1", r.seq, run), samples.to_json());
  }
  if (r.type == "profile/v1") {
    require_known_keys(r, {});
    const proto::Run run = require_run(r);
    return json_frames(run_header("profile/v1", r.seq, run), latest_profile_json(engine, run));
  }
  if (r.type == "get_snapshot/v1") return snapshot_reply(r);
  if (r.type == "list_files/v1") {
    require_known_keys(r, {});
    const proto::Run run = require_run(r);
    return json_frames(run_header("files_reply/v1", r.seq, run), run_files_json(engine, run));
  }
  if (r.type == "get_file/v1") {
    require_known_keys(r, {"name"});
    if (!r.body.contains("name") || !r.body["name"].is_string()) {
      std::string names;
      for (const std::string& served : RunEngine::served_files())
        names += (names.empty() ? "" : ", ") + served;
      throw ProtoError(ErrorCode::invalid_argument, "name: required, one of " + names);
    }
    const proto::Run run = require_run(r);
    const RunFile file = run_file(engine, run, r.body["name"].get<std::string>());
    // The content travels raw in a third frame: no JSON escaping of a large CSV.
    std::vector<zmq::message_t> out =
        json_frames(run_header("file/v1", r.seq, run), {{"run", run.metadata.id},
                                                        {"name", file.name},
                                                        {"media_type", file.media_type},
                                                        {"bytes", file.content.size()}});
    out.emplace_back(file.content.data(), file.content.size());
    return out;
  }
  if (r.type == "get_logs/v1") {
    require_known_keys(r, {"tail"});
    const std::optional<std::uint64_t> tail = optional_unsigned(r.body, "tail");
    const proto::Run run = require_run(r);
    return json_frames(run_header("logs_reply/v1", r.seq, run), run_logs_json(engine, run, tail));
  }
  throw ProtoError(ErrorCode::invalid_argument,
                   "header.type: unknown request \"" + r.type +
                       "\" (control socket: hello/v1, version/v1, submit/v1, list/v1, get/v1, "
                       "get_state/v1, patch/v1, pause/v1, resume/v1, cancel/v1, delete/v1, "
                       "observables/v1, profile/v1, get_snapshot/v1, list_files/v1, get_file/v1, "
                       "get_logs/v1)");
}

std::vector<zmq::message_t> ZmqApi::Impl::state_reply(const std::string& id) {
  // The state topic's seq first, then the state: the state reflects every message up to
  // that seq (the Clone pattern's rule), perhaps a little more, which applying the later
  // messages again repeats harmlessly.
  const auto seqs = bus.last_sequences();
  const auto it = seqs.find(topic_of(id, EventKind::state));
  const std::uint64_t seq = it == seqs.end() ? 0 : it->second;
  const std::optional<proto::Run> run = engine.get(id);
  if (!run) throw ProtoError(ErrorCode::not_found, "no run " + id);
  return json_frames(run_header("state/v1", seq, *run), state_body(*run));
}

proto::Run ZmqApi::Impl::require_run(const Request& r) const {
  const std::string& id = require_run_id(r);
  std::optional<proto::Run> run = engine.get(id);
  if (!run) throw ProtoError(ErrorCode::not_found, "no run " + id);
  return *run;
}

std::vector<zmq::message_t> ZmqApi::Impl::snapshot_reply(const Request& r) {
  require_known_keys(r, {});
  const proto::Run run = require_run(r);
  const Snapshot snap = run_snapshot(engine, run);
  const FlowingColumns flowing = flowing_columns(snap);
  json header = run_header("snapshot/v1", r.seq, run);
  header["generation"] = snap.generation > 0 ? snap.generation : run.metadata.generation;
  header["step"] = snap.step;
  header["sim_time"] = snap.time;
  std::vector<zmq::message_t> out = json_frames(header, snapshot_body(snap, flowing));
  for (const auto& column : flowing.columns) {
    const std::string frame = little_endian_frame(column);
    out.emplace_back(frame.data(), frame.size());
  }
  return out;
}

void ZmqApi::Impl::serve_requests(zmq::socket_t& socket, bool snapshot_socket) {
  Sessions sessions(config.max_sessions);
  while (!stopping) {
    zmq::pollitem_t item{socket.handle(), 0, ZMQ_POLLIN, 0};
    try {
      zmq::poll(&item, 1, std::chrono::milliseconds(100));
    } catch (const zmq::error_t& e) {
      if (e.num() == ETERM) break;
      continue;
    }
    if (!(item.revents & ZMQ_POLLIN)) continue;
    // Drain what is there, one request at a time.
    for (int i = 0; i < 64 && !stopping; ++i) {
      std::vector<zmq::message_t> frames;
      zmq::recv_result_t got;
      try {
        got = zmq::recv_multipart(socket, std::back_inserter(frames), zmq::recv_flags::dontwait);
      } catch (const zmq::error_t&) {
        break;
      }
      if (!got || frames.empty()) break;
      // A key removed from the authorised keys since this connection's handshake gets
      // nothing more (ZAP only sees handshakes); the user id ZAP gave is the key.
      if (zap && frames.size() > 1) {
        const char* key = nullptr;
        try {
          key = frames.back().gets("User-Id");
        } catch (const zmq::error_t&) {
        }
        if (!key || !zap->authorized(key)) {
          ++revoked_requests;
          continue;
        }
      }
      const std::string peer(static_cast<const char*>(frames[0].data()), frames[0].size());
      std::vector<zmq::message_t> reply =
          answer(peer, std::move(frames), sessions, snapshot_socket);
      try {
        // ROUTER drops a reply to a peer that is gone or over its high-water mark.
        zmq::send_multipart(socket, reply, zmq::send_flags::dontwait);
      } catch (const zmq::error_t&) {
      }
    }
  }
}

void ZmqApi::Impl::publish_loop() {
  zmq::socket_t& pub = *data;
  std::uint64_t heartbeat_seq = 0;
  const auto period = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(config.heartbeat_seconds));
  auto next_heartbeat = std::chrono::steady_clock::now();
  const auto send = [&](const std::string& topic, const json& header, const json& body) {
    std::array<zmq::message_t, 3> frames{zmq::message_t(topic), zmq::message_t(header.dump()),
                                         zmq::message_t(body.dump())};
    try {
      zmq::send_multipart(pub, frames, zmq::send_flags::dontwait);
    } catch (const zmq::error_t&) {
    }
    std::lock_guard lock(metrics_mutex);
    ++published[header.value("type", "unknown")];
  };
  while (!stopping) {
    const auto now = std::chrono::steady_clock::now();
    if (now >= next_heartbeat) {
      next_heartbeat = now + period;
      json runs = {{"pending", 0}, {"running", 0}, {"paused", 0}};
      try {
        const EngineMetrics m = engine.metrics();
        for (const auto& [state, n] : m.runs_by_state) {
          if (state == proto::RunState::pending) runs["pending"] = n;
          if (state == proto::RunState::running) runs["running"] = n;
          if (state == proto::RunState::paused) runs["paused"] = n;
        }
      } catch (const std::exception&) {
      }
      json last_seq = json::object();
      for (const auto& [topic, seq] : bus.last_sequences()) last_seq[topic] = seq;
      send("sys/hb/", daemon_header("heartbeat/v1", ++heartbeat_seq),
           {{"last_seq", last_seq}, {"runs", runs}});
    }
    const auto wait = std::chrono::duration_cast<std::chrono::milliseconds>(
        std::min<std::chrono::steady_clock::duration>(next_heartbeat - now,
                                                      std::chrono::milliseconds(100)));
    auto event = queue->pop(std::max(wait, std::chrono::milliseconds(1)));
    // A burst goes out in one go, but the heartbeat stays on time.
    for (int n = 0; event && n < 1000; ++n) {
      const PublishedEvent& e = **event;
      if (e.event.kind != EventKind::snapshot) send(e.topic, event_header(e), e.event.body);
      event = queue->pop(std::chrono::milliseconds(0));
    }
    if (event) {
      const PublishedEvent& e = **event;
      if (e.event.kind != EventKind::snapshot) send(e.topic, event_header(e), e.event.body);
    }
  }
}

// ---------------------------------------------------------------------------------------------

ZmqApi::ZmqApi(RunEngine& engine, EventBus& bus, ZmqConfig config)
    : impl_(std::make_unique<Impl>(engine, bus, std::move(config))) {}

ZmqApi::~ZmqApi() { stop(); }

ZmqEndpoints ZmqApi::start() {
  Impl& s = *impl_;
  const std::string address = s.config.bind == "localhost" ? "127.0.0.1" : s.config.bind;
  const bool loopback = address == "::1" || address.rfind("127.", 0) == 0;
  const bool curve = !s.config.curve_secret_key.empty();
  // Without CURVE the PUB socket has no access control: beyond loopback it is served on
  // loopback only. With CURVE, ZAP admits its subscribers as it does the other sockets'.
  const std::string data_address = loopback || curve ? address : "127.0.0.1";
  if (curve) {
    // Before any CURVE socket binds: libzmq admits a handshake when no handler is bound.
    s.zap = std::make_unique<ZapAuthenticator>(s.context, s.config.curve_authorized_keys);
    s.zap->bind();
  }

  // Options first: a listener hands the options it was bound with to the connections it
  // accepts, so a limit set after bind() would not apply to them.
  const auto make = [&](zmq::socket_type type, const std::string& at, int port,
                        const std::function<void(zmq::socket_t&)>& configure) {
    zmq::socket_t socket(s.context, type);
    socket.set(zmq::sockopt::linger, 0);
    if (at.find(':') != std::string::npos) socket.set(zmq::sockopt::ipv6, true);
    if (curve) {
      socket.set(zmq::sockopt::curve_server, true);
      socket.set(zmq::sockopt::curve_secretkey, s.config.curve_secret_key);
      socket.set(zmq::sockopt::zap_domain, "shearcell");
    }
    configure(socket);
    const std::string endpoint = endpoint_for(at, port);
    try {
      socket.bind(endpoint);
    } catch (const zmq::error_t& e) {
      throw std::runtime_error("cannot bind ZeroMQ " + endpoint + ": " + e.what());
    }
    return socket;
  };
  const auto max_message = static_cast<int64_t>(s.config.max_message_bytes);
  s.control = make(zmq::socket_type::router, address, s.config.control_port,
                   [&](zmq::socket_t& z) { z.set(zmq::sockopt::maxmsgsize, max_message); });
  s.snapshots =
      make(zmq::socket_type::router, address, s.config.snapshot_port, [&](zmq::socket_t& z) {
        z.set(zmq::sockopt::maxmsgsize, max_message);
        z.set(zmq::sockopt::sndhwm, s.config.snapshot_high_water_mark);
      });
  s.data = make(zmq::socket_type::pub, data_address, s.config.data_port, [&](zmq::socket_t& z) {
    z.set(zmq::sockopt::sndhwm, s.config.data_high_water_mark);
  });

  if (s.zap) {
    s.zap->watch(*s.control, "control");
    s.zap->watch(*s.snapshots, "snapshot");
    s.zap->watch(*s.data, "data");
    s.zap->start();
  }

  s.endpoints.control = s.control->get(zmq::sockopt::last_endpoint);
  s.endpoints.snapshot = s.snapshots->get(zmq::sockopt::last_endpoint);
  s.endpoints.data = s.data->get(zmq::sockopt::last_endpoint);
  s.endpoints.control_port = port_of(s.endpoints.control);
  s.endpoints.snapshot_port = port_of(s.endpoints.snapshot);
  s.endpoints.data_port = port_of(s.endpoints.data);

  s.queue = s.bus.subscribe(
      s.config.event_queue_capacity,
      {EventKind::state, EventKind::obs, EventKind::profile, EventKind::log, EventKind::control});
  s.started = true;
  s.control_thread = std::thread([&s] { s.serve_requests(*s.control, false); });
  s.snapshot_thread = std::thread([&s] { s.serve_requests(*s.snapshots, true); });
  s.data_thread = std::thread([&s] { s.publish_loop(); });
  return s.endpoints;
}

void ZmqApi::stop() {
  Impl& s = *impl_;
  if (!s.started || s.stopping.exchange(true)) return;
  for (std::thread* t : {&s.control_thread, &s.snapshot_thread, &s.data_thread}) {
    if (t->joinable()) t->join();
  }
  s.bus.unsubscribe(s.queue);
  s.control.reset();
  s.snapshots.reset();
  s.data.reset();
  if (s.zap) s.zap->stop();
  s.context.close();
}

std::uint64_t ZmqApi::dropped() const { return impl_->dropped(); }

bool ZmqApi::curve() const { return impl_->zap != nullptr; }

std::vector<prometheus::MetricFamily> ZmqApi::metric_families() const {
  using metrics::add;
  const Impl& s = *impl_;
  std::vector<prometheus::MetricFamily> out;
  std::lock_guard lock(s.metrics_mutex);
  auto published = metrics::counter("shearcell_zmq_messages_total",
                                    "Messages published on the data socket, by type.");
  for (const auto& [type, n] : s.published)
    add(published, static_cast<double>(n), {{"type", type}});
  out.push_back(std::move(published));
  auto dropped = metrics::counter("shearcell_zmq_dropped_total",
                                  "Events the publisher dropped (its queue was full).");
  add(dropped, static_cast<double>(s.queue ? s.queue->dropped() : 0));
  out.push_back(std::move(dropped));
  auto requests = metrics::counter("shearcell_zmq_requests_total",
                                   "Requests on the control and snapshot sockets.");
  for (const auto& [key, n] : s.requests)
    add(requests, static_cast<double>(n), {{"type", key.first}, {"code", key.second}});
  out.push_back(std::move(requests));
  if (s.zap) {
    auto handshakes = metrics::counter(
        "shearcell_zmq_curve_handshakes_total",
        "CURVE handshakes admitted and refused (by ZAP, or failed before it: no CURVE, a wrong "
        "server key).");
    add(handshakes, static_cast<double>(s.zap->admitted()), {{"result", "admitted"}});
    add(handshakes, static_cast<double>(s.zap->refused()), {{"result", "refused"}});
    out.push_back(std::move(handshakes));
    auto revoked = metrics::counter("shearcell_zmq_revoked_requests_total",
                                    "Requests dropped: their key was removed after the handshake.");
    add(revoked, static_cast<double>(s.revoked_requests));
    out.push_back(std::move(revoked));
  }
  return out;
}

}  // namespace shearcell::server
