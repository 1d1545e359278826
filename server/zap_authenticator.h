// The ZAP handler (ZeroMQ RFC 27) of shearcelld's CURVE sockets: libzmq asks it, over
// inproc://zeromq.zap.01 in the sockets' context, whether a client that completed the CURVE
// handshake may connect. It admits the public keys of the authorised-keys file and refuses
// every other (status 400, logged with the peer's address and key).
//
// Rotation without a restart: the file is looked at (stat) before each answer and a few
// times a second, and read again when it changed, so an added key is admitted and a removed
// one refused from the next handshake on. A line that is not a key is skipped with a warning
// at a reload (so one typo cannot lock every client out or keep a revoked key in), while at
// start it is an error. A file that cannot be read at a reload admits nobody until it can.
// Connections already made are not cut by ZAP itself; the ZeroMQ side checks the key of
// every request against authorized() for that (zmq_api.cc). Handshakes that fail before ZAP
// is asked (no CURVE at all, a wrong server key) are logged from socket monitors.
#pragma once

#include <sys/stat.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

namespace zmq {
class context_t;
class socket_t;
}  // namespace zmq

namespace shearcell::server {

class ZapAuthenticator {
 public:
  /// Reads the authorised keys; throws proto::KeyError when the file cannot be read or a line
  /// is not a key.
  ZapAuthenticator(zmq::context_t& context, std::filesystem::path authorized_keys);
  ~ZapAuthenticator();  ///< stop()
  ZapAuthenticator(const ZapAuthenticator&) = delete;
  ZapAuthenticator& operator=(const ZapAuthenticator&) = delete;

  /// Binds inproc://zeromq.zap.01. Before the CURVE sockets bind: a handshake that finds no
  /// handler is admitted by libzmq.
  void bind();
  /// Also logs the handshakes that never reach ZAP (a client without CURVE, a wrong server
  /// key) on `socket` (named `name` in the log), through a monitor of it. Before start().
  void watch(zmq::socket_t& socket, const std::string& name);
  /// Starts answering (bind() first if not done).
  void start();
  /// Joins the thread and closes its socket (before the context is closed). Idempotent.
  void stop();

  /// Whether `z85_public_key` is in the file as it is now (reloaded if it changed).
  bool authorized(const std::string& z85_public_key);
  std::size_t key_count() const;
  std::uint64_t admitted() const { return admitted_; }
  std::uint64_t refused() const { return refused_; }

 private:
  void serve();
  /// Reads the file again when its stat changed.
  void refresh();
  /// Logs a monitor's handshake failures, at most one line a second per socket.
  void drain(std::size_t monitor);

  struct Monitor {
    std::string name;
    std::unique_ptr<zmq::socket_t> pair;
    std::map<std::string, std::uint64_t> unlogged;  ///< failures since the last line, by reason
    std::chrono::steady_clock::time_point last_log{};
  };

  zmq::context_t& context_;
  std::unique_ptr<zmq::socket_t> socket_;
  std::vector<Monitor> monitors_;
  const std::filesystem::path path_;
  mutable std::mutex mutex_;
  std::set<std::string> keys_;
  std::string content_;  ///< the file's text when last read
  struct ::stat seen_ {};
  bool readable_ = true;
  std::thread thread_;
  std::atomic<bool> stopping_{false};
  bool started_ = false;
  std::atomic<std::uint64_t> admitted_{0}, refused_{0};
};

}  // namespace shearcell::server
