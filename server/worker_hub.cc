#include "worker_hub.h"

#include <spdlog/spdlog.h>

#include "access.h"

namespace shearcell::server {

namespace {
using Clock = std::chrono::steady_clock;
}  // namespace

std::vector<wire::Message> WorkerHub::Channel::wait(std::chrono::milliseconds timeout) {
  std::unique_lock lock(mutex_);
  arrived_.wait_for(lock, timeout, [&] { return !inbox_.empty(); });
  std::vector<wire::Message> out(std::make_move_iterator(inbox_.begin()),
                                 std::make_move_iterator(inbox_.end()));
  inbox_.clear();
  return out;
}

void WorkerHub::Channel::send(const std::string& type, nlohmann::json body) {
  std::string peer;
  {
    std::lock_guard lock(mutex_);
    peer = peer_;
  }
  if (peer.empty() || !hub_) return;
  hub_->queue_out(std::move(peer), type, std::move(body));
}

bool WorkerHub::Channel::connected() const {
  std::lock_guard lock(mutex_);
  return !peer_.empty();
}

double WorkerHub::Channel::silent_seconds() const {
  std::lock_guard lock(mutex_);
  if (last_heard_ == Clock::time_point{}) return 1e9;
  return std::chrono::duration<double>(Clock::now() - last_heard_).count();
}

WorkerHub::WorkerHub(zmq::context_t& context, const std::string& endpoint,
                     const std::string& curve_secret)
    : socket_(context, zmq::socket_type::router) {
  socket_.set(zmq::sockopt::linger, 0);
  if (!curve_secret.empty()) {
    socket_.set(zmq::sockopt::curve_server, 1);
    socket_.set(zmq::sockopt::curve_secretkey, curve_secret);
  }
  socket_.set(zmq::sockopt::sndhwm, 0);  // a status or an ack is never dropped
  socket_.set(zmq::sockopt::rcvhwm, 0);
  // A reconnecting worker keeps its routing id: the new connection takes it over.
  socket_.set(zmq::sockopt::router_handover, 1);
  socket_.bind(endpoint);
  endpoint_ = socket_.get(zmq::sockopt::last_endpoint);
  thread_ = std::thread([this] { loop(); });
}

WorkerHub::~WorkerHub() {
  stop_ = true;
  if (thread_.joinable()) thread_.join();
}

std::shared_ptr<WorkerHub::Channel> WorkerHub::open(const std::string& run,
                                                    const std::string& secret) {
  auto channel = std::make_shared<Channel>();
  channel->hub_ = this;
  channel->run_ = run;
  channel->secret_ = secret;
  std::lock_guard lock(mutex_);
  channels_[run] = channel;
  return channel;
}

void WorkerHub::close(const std::string& run) {
  std::lock_guard lock(mutex_);
  const auto it = channels_.find(run);
  if (it == channels_.end()) return;
  const std::shared_ptr<Channel> channel = it->second;
  channels_.erase(it);
  for (auto peer = peers_.begin(); peer != peers_.end();) {
    const auto held = peer->second.lock();
    peer = !held || held == channel ? peers_.erase(peer) : std::next(peer);
  }
}

void WorkerHub::set_known(std::function<bool(const std::string&)> known) {
  std::lock_guard lock(mutex_);
  known_ = std::move(known);
}

void WorkerHub::queue_out(std::string peer, std::string type, nlohmann::json body) {
  std::lock_guard lock(mutex_);
  outbox_.push_back({std::move(peer), std::move(type), std::move(body)});
}

void WorkerHub::loop() {
  while (!stop_) {
    std::deque<Out> out;
    {
      std::lock_guard lock(mutex_);
      out.swap(outbox_);
    }
    for (const Out& o : out) {
      try {
        socket_.send(zmq::buffer(o.peer), zmq::send_flags::sndmore);
        wire::send(socket_, o.type, o.body);
      } catch (const zmq::error_t& e) {
        spdlog::warn("msg=\"worker socket: send failed\" type={} error=\"{}\"", o.type, e.what());
      }
    }
    zmq::pollitem_t item{socket_.handle(), 0, ZMQ_POLLIN, 0};
    zmq::poll(&item, 1, std::chrono::milliseconds(10));
    for (int budget = 0; budget < 1000 && (item.revents & ZMQ_POLLIN); ++budget) {
      std::vector<zmq::message_t> frames;
      for (;;) {
        zmq::message_t frame;
        if (!socket_.recv(frame, zmq::recv_flags::dontwait)) break;
        const bool more = frame.more();
        frames.push_back(std::move(frame));
        if (!more) break;
      }
      if (frames.empty()) break;
      if (frames.size() != 3) continue;  // not a message of ours
      auto m = wire::parse(frames[1], frames[2]);
      if (!m) continue;
      try {
        route(frames[0].to_string(), std::move(*m));
      } catch (const std::exception& e) {
        // A message that reads as JSON but not as ours: dropped, never fatal.
        spdlog::warn("msg=\"worker socket: message dropped\" peer={} error=\"{}\"",
                     wire::hex(frames[0].to_string()), e.what());
      }
    }
  }
}

void WorkerHub::route(const std::string& peer, wire::Message m) {
  std::shared_ptr<Channel> channel;
  if (m.type == "hello") {
    const std::string run = m.body.value("run", "");
    const std::string secret = m.body.value("secret", "");
    std::function<bool(const std::string&)> known;
    {
      std::lock_guard lock(mutex_);
      if (auto it = channels_.find(run); it != channels_.end()) channel = it->second;
      known = known_;
    }
    if (!channel) {
      const bool retry = known && known(run);
      queue_out(peer, retry ? "unknown" : "refused",
                {{"reason", retry ? "the daemon is not ready for this run yet: try again"
                                  : "no such run on this daemon"}});
      return;
    }
    if (!constant_time_equal(secret, channel->secret_)) {
      spdlog::warn("msg=\"worker refused: wrong secret\" run={} peer={}",
                   nlohmann::json(run).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace),
                   wire::hex(peer));
      queue_out(peer, "refused", {{"reason", "wrong secret for run " + run}});
      return;
    }
    m.body.erase("secret");
    {
      std::lock_guard lock(mutex_);
      peers_[peer] = channel;
    }
    std::lock_guard lock(channel->mutex_);
    channel->peer_ = peer;
  } else {
    {
      std::lock_guard lock(mutex_);
      if (auto it = peers_.find(peer); it != peers_.end()) channel = it->second.lock();
    }
    bool current = false;
    if (channel) {
      std::lock_guard lock(channel->mutex_);
      current = channel->peer_ == peer;
    }
    if (!current) {
      // A worker the daemon does not know (it restarted): it says hello again.
      queue_out(peer, "who", nlohmann::json::object());
      return;
    }
  }
  {
    std::lock_guard lock(channel->mutex_);
    channel->last_heard_ = Clock::now();
    channel->inbox_.push_back(std::move(m));
  }
  channel->arrived_.notify_all();
}

}  // namespace shearcell::server
