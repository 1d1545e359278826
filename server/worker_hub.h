// The daemon's end of the worker socket: one ROUTER and a thread that routes the messages of
// worker processes to the channel of their run (worker_wire.h for the messages). A channel
// is opened for a run before its worker is started (or, after a daemon restart, before the
// worker of a job still running comes back), with the run's secret: a hello with another
// secret is refused and logged, and nothing else is accepted from a peer before its hello.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>
#include <zmq.hpp>

#include "worker_wire.h"

namespace shearcell::server {

class WorkerHub {
 public:
  /// One run's traffic. Thread-safe.
  class Channel {
   public:
    /// Waits up to `timeout` for messages and returns them all, oldest first.
    std::vector<wire::Message> wait(std::chrono::milliseconds timeout);
    /// Queues a message to the connected worker (dropped while none is).
    void send(const std::string& type, nlohmann::json body = nlohmann::json::object());
    bool connected() const;
    /// Seconds since the last message of the worker (a large value before the first).
    double silent_seconds() const;

   private:
    friend class WorkerHub;
    WorkerHub* hub_ = nullptr;
    std::string run_, secret_;
    mutable std::mutex mutex_;
    std::condition_variable arrived_;
    std::deque<wire::Message> inbox_;
    std::string peer_;  // routing id of the worker that said hello; empty: none
    std::chrono::steady_clock::time_point last_heard_{};
  };

  /// Binds the ROUTER at `endpoint` (tcp://host:port, port 0 for any; ipc://path).
  /// With `curve_secret` (Z85), the socket is a CURVE server: every message encrypted; any
  /// client key is admitted, the run's secret being what authenticates a worker.
  WorkerHub(zmq::context_t& context, const std::string& endpoint,
            const std::string& curve_secret = {});
  ~WorkerHub();
  WorkerHub(const WorkerHub&) = delete;
  WorkerHub& operator=(const WorkerHub&) = delete;

  /// The endpoint workers connect to (the port chosen when `endpoint` said 0).
  const std::string& endpoint() const { return endpoint_; }
  /// The channel of `run`, admitting hellos with `secret` (replacing an earlier channel).
  std::shared_ptr<Channel> open(const std::string& run, const std::string& secret);
  void close(const std::string& run);
  /// Asked for a hello of a run with no open channel: true to have the worker try again
  /// later (the run exists and may be reattached), false to refuse it (it exits).
  void set_known(std::function<bool(const std::string& run)> known);

 private:
  void loop();
  void route(const std::string& peer, wire::Message m);
  void queue_out(std::string peer, std::string type, nlohmann::json body);

  zmq::socket_t socket_;
  std::string endpoint_;
  std::mutex mutex_;  // channels_, peers_, outbox_, known_
  std::map<std::string, std::shared_ptr<Channel>> channels_;      // by run
  std::map<std::string, std::weak_ptr<Channel>> peers_;           // by routing id
  struct Out {
    std::string peer, type;
    nlohmann::json body;
  };
  std::deque<Out> outbox_;
  std::function<bool(const std::string&)> known_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

}  // namespace shearcell::server
