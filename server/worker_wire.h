// The worker socket's messages (proto/DAEMON.md, "Worker processes"): two frames, the type
// and a JSON body; a ROUTER of the daemon and one DEALER per worker process, whose routing
// id names its run and attempt. A worker authenticates with its run's secret, which the
// daemon writes to <run dir>/.worker-secret (mode 0600) before it starts the worker.
//
//   worker -> daemon                        daemon -> worker
//   hello     {run, secret, attempt, pid,   assign   {run, config}   start the driver
//              host, running, acked}        welcome  {acked}         a reattach: go on
//   status    {seq, status, publish}        control  {control, generation, source}
//   shown     {seq, status}                 pause, cancel, abandon, stop  {}
//   event     {seq, event}                  snapshot {request, file}
//   log       {seq, level, message, run}    heartbeat {acked}
//   space     {seq, waiting, status, path, os_error}
//   rows      {reset, series}               refused  {reason}         the worker exits
//   progress  {strain, target_strain, steps_per_second, profile?}
//   snapshot  {request, snapshot|null}
//   released  {seq, stopped}                the driver let go; the worker exits after the ack
//   heartbeat {}
//
// Messages with a seq are kept by the worker until a heartbeat acks them, and sent again
// after a reconnection (a daemon restart): the daemon drops those it has seen, so a run's
// status, events and logs arrive once each whatever happens to the daemon meanwhile.
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <zmq.hpp>

namespace shearcell::server::wire {

struct Message {
  std::string type;
  nlohmann::json body;
};

/// The two frames of a message (after the routing id, on the ROUTER side).
void send(zmq::socket_t& socket, const std::string& type, const nlohmann::json& body);
/// A message from its two frames; empty when they do not read (a malformed message is
/// dropped, never fatal).
std::optional<Message> parse(const zmq::message_t& type, const zmq::message_t& body);

/// 64 hex digits from the OS's random source: a run's worker secret.
std::string new_secret();
/// Lowercase hex of `bytes` (secrets; routing ids in the log, ROUTER-made ones are binary).
std::string hex(std::string_view bytes);

/// The name of the secret file in a run's directory (store-owned: it starts with '.').
inline constexpr const char* kSecretFile = ".worker-secret";

}  // namespace shearcell::server::wire
