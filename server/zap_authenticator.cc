#include "zap_authenticator.h"

#include <spdlog/spdlog.h>

#include <array>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "shearcell/proto/curve_keys.h"

namespace shearcell::server {
namespace {

std::string json_quoted(const std::string& s) { return nlohmann::json(s).dump(); }

// What a monitor event says about a refused handshake. Both ends send their greeting at once,
// so a client without CURVE either gets its mechanism mismatch seen here or hangs up first
// (a broken pipe or reset here): the two are the same client.
std::string handshake_failure_reason(std::uint16_t event, std::uint32_t value) {
  char code[16];
  std::snprintf(code, sizeof code, "0x%08x", value);
  if (event == ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL) {
    if (value == ZMQ_PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH) return "a client without CURVE";
    if (value == ZMQ_PROTOCOL_ERROR_ZMTP_CRYPTOGRAPHIC) {
      return "a failed CURVE handshake (a wrong server key?)";
    }
    return std::string("a ZMTP protocol error ") + code;
  }
  if (value == EPIPE || value == ECONNRESET) {
    return "a client that hung up in the greeting (most often one without CURVE)";
  }
  return std::string("a handshake that failed: ") + std::strerror(static_cast<int>(value));
}

bool same_file_state(const struct ::stat& a, const struct ::stat& b) {
  return a.st_ino == b.st_ino && a.st_dev == b.st_dev && a.st_size == b.st_size &&
         a.st_mtim.tv_sec == b.st_mtim.tv_sec && a.st_mtim.tv_nsec == b.st_mtim.tv_nsec &&
         a.st_ctim.tv_sec == b.st_ctim.tv_sec && a.st_ctim.tv_nsec == b.st_ctim.tv_nsec;
}

std::string z85_of(const zmq::message_t& key) {
  if (key.size() != 32) return "";
  std::array<char, 41> text{};
  if (zmq_z85_encode(text.data(), static_cast<const std::uint8_t*>(key.data()), 32) == nullptr) {
    return "";
  }
  return text.data();
}

}  // namespace

ZapAuthenticator::ZapAuthenticator(zmq::context_t& context, std::filesystem::path authorized_keys)
    : context_(context), path_(std::move(authorized_keys)) {
  if (::stat(path_.c_str(), &seen_) != 0) {
    throw proto::KeyError(path_.string() + ": cannot read the authorized-keys file");
  }
  std::ifstream in(path_, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  if (!in) throw proto::KeyError(path_.string() + ": cannot read the authorized-keys file");
  content_ = text.str();
  proto::AuthorizedKeys read = proto::parse_authorized_keys(content_, path_.string());
  if (!read.problems.empty()) throw proto::KeyError(read.problems.front());
  keys_ = std::move(read.keys);
}

ZapAuthenticator::~ZapAuthenticator() { stop(); }

void ZapAuthenticator::refresh() {
  struct ::stat now {};
  std::lock_guard lock(mutex_);
  if (::stat(path_.c_str(), &now) != 0) {
    if (readable_) {
      spdlog::error("msg=\"authorized-keys file gone: admitting no CURVE client\" file={}",
                    json_quoted(path_.string()));
    }
    readable_ = false;
    keys_.clear();
    seen_ = {};
    return;
  }
  // File times are coarse (a few ms): two writes inside one tick with the same size look
  // alike. So for a while after a change the text itself is compared (git's "racy" rule).
  const bool racy = std::time(nullptr) - now.st_mtim.tv_sec < 2;
  if (readable_ && same_file_state(now, seen_) && !racy) return;
  std::ifstream in(path_, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  if (!in) {
    if (readable_) {
      spdlog::error("msg=\"authorized-keys file unreadable: admitting no CURVE client\" file={}",
                    json_quoted(path_.string()));
    }
    readable_ = false;
    keys_.clear();
    seen_ = {};
    return;
  }
  seen_ = now;
  if (readable_ && text.str() == content_) return;
  content_ = text.str();
  proto::AuthorizedKeys read = proto::parse_authorized_keys(content_, path_.string());
  for (const std::string& problem : read.problems) {
    spdlog::warn("msg=\"authorized-keys line skipped\" detail={}", json_quoted(problem));
  }
  keys_ = std::move(read.keys);
  readable_ = true;
  spdlog::info("msg=\"authorized keys reloaded\" file={} keys={}", json_quoted(path_.string()),
               keys_.size());
}

bool ZapAuthenticator::authorized(const std::string& z85_public_key) {
  refresh();
  std::lock_guard lock(mutex_);
  return keys_.count(z85_public_key) > 0;
}

std::size_t ZapAuthenticator::key_count() const {
  std::lock_guard lock(mutex_);
  return keys_.size();
}

void ZapAuthenticator::bind() {
  if (socket_) return;
  socket_ = std::make_unique<zmq::socket_t>(context_, zmq::socket_type::rep);
  socket_->set(zmq::sockopt::linger, 0);
  socket_->bind("inproc://zeromq.zap.01");
}

void ZapAuthenticator::watch(zmq::socket_t& socket, const std::string& name) {
  const std::string address = "inproc://shearcell-curve-monitor-" + name;
  if (zmq_socket_monitor(
          socket.handle(), address.c_str(),
          ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL | ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL) != 0) {
    throw zmq::error_t();
  }
  Monitor m;
  m.name = name;
  m.pair = std::make_unique<zmq::socket_t>(context_, zmq::socket_type::pair);
  m.pair->set(zmq::sockopt::linger, 0);
  m.pair->connect(address);
  monitors_.push_back(std::move(m));
}

void ZapAuthenticator::start() {
  if (started_) return;
  bind();
  started_ = true;
  thread_ = std::thread([this] { serve(); });
}

void ZapAuthenticator::stop() {
  if (!started_ || stopping_.exchange(true)) return;
  if (thread_.joinable()) thread_.join();
  monitors_.clear();
  socket_.reset();
}

void ZapAuthenticator::drain(std::size_t index) {
  Monitor& m = monitors_[index];
  while (true) {
    std::vector<zmq::message_t> frames;
    try {
      if (!zmq::recv_multipart(*m.pair, std::back_inserter(frames), zmq::recv_flags::dontwait)) {
        break;
      }
    } catch (const zmq::error_t&) {
      break;
    }
    if (frames.empty() || frames[0].size() < 6) continue;
    std::uint16_t event = 0;
    std::uint32_t value = 0;
    std::memcpy(&event, frames[0].data(), sizeof event);
    std::memcpy(&value, frames[0].data<char>() + 2, sizeof value);
    // MONITOR_STOPPED comes unasked when the socket closes.
    if (event != ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL &&
        event != ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL) {
      continue;
    }
    ++refused_;
    ++m.unlogged[handshake_failure_reason(event, value)];
  }
  const auto now = std::chrono::steady_clock::now();
  if (!m.unlogged.empty() && now - m.last_log >= std::chrono::seconds(1)) {
    for (const auto& [reason, count] : m.unlogged) {
      spdlog::warn("msg=\"zeromq handshake refused\" socket={} reason={} count={}", m.name,
                   json_quoted(reason), count);
    }
    m.unlogged.clear();
    m.last_log = now;
  }
}

void ZapAuthenticator::serve() {
  using Clock = std::chrono::steady_clock;
  auto next_look = Clock::now();
  while (!stopping_) {
    // Looked at even when nobody connects, so that a reload is logged when it happens.
    if (Clock::now() >= next_look) {
      refresh();
      next_look = Clock::now() + std::chrono::milliseconds(250);
    }
    std::vector<zmq::pollitem_t> items{{socket_->handle(), 0, ZMQ_POLLIN, 0}};
    for (const Monitor& m : monitors_) items.push_back({m.pair->handle(), 0, ZMQ_POLLIN, 0});
    try {
      zmq::poll(items.data(), items.size(), std::chrono::milliseconds(100));
    } catch (const zmq::error_t& e) {
      if (e.num() == ETERM) break;
      continue;
    }
    for (std::size_t k = 0; k < monitors_.size(); ++k) {
      if ((items[k + 1].revents & ZMQ_POLLIN) || !monitors_[k].unlogged.empty()) drain(k);
    }
    if (!(items[0].revents & ZMQ_POLLIN)) continue;
    std::vector<zmq::message_t> request;
    try {
      if (!zmq::recv_multipart(*socket_, std::back_inserter(request), zmq::recv_flags::dontwait)) {
        continue;
      }
    } catch (const zmq::error_t&) {
      continue;
    }
    // RFC 27: version, request id, domain, address, routing id, mechanism, credentials...
    const std::string request_id = request.size() > 1 ? request[1].to_string() : "";
    const std::string address = request.size() > 3 ? request[3].to_string() : "";
    const std::string mechanism = request.size() > 5 ? request[5].to_string() : "";
    std::string key, status = "400", text = "unknown CURVE key";
    if (request.size() < 7 || request[0].to_string() != "1.0") {
      text = "malformed ZAP request";
    } else if (mechanism != "CURVE") {
      text = "CURVE required";  // our sockets are all CURVE servers; a safeguard
    } else {
      key = z85_of(request[6]);
      if (!key.empty() && authorized(key)) status = "200", text = "OK";
    }
    if (status == "200") {
      ++admitted_;
      spdlog::debug("msg=\"curve client admitted\" peer={} key={}", address, key);
    } else {
      ++refused_;
      spdlog::warn("msg=\"curve client refused\" peer={} key={} reason={}", address,
                   key.empty() ? "none" : key, json_quoted(text));
    }
    // The user id is the key, so that a request can be checked against the list later.
    std::array<zmq::message_t, 6> reply{zmq::message_t(std::string("1.0")),
                                        zmq::message_t(request_id),
                                        zmq::message_t(status),
                                        zmq::message_t(text),
                                        zmq::message_t(key),
                                        zmq::message_t()};
    try {
      zmq::send_multipart(*socket_, reply);
    } catch (const zmq::error_t&) {
    }
  }
}

}  // namespace shearcell::server
