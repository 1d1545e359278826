// The daemon's data stream, before any transport: simulation workers publish events; the
// bus stamps each with its topic's next sequence number (per-topic, as the ZeroMQ Clone
// pattern wants, so a gap tells a client to resync) and a per-run event id (what SSE's
// Last-Event-ID replays after), keeps the last events of each run for replay, and hands them
// to subscribers. publish() never blocks on a subscriber: each subscriber owns a bounded
// queue with an explicit overflow policy (drop the oldest, count the drops), and the
// transports (ZeroMQ publisher thread, SSE connections) drain their queues at their pace.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <vector>

namespace shearcell::server {

enum class EventKind : std::uint8_t { state, obs, profile, log, control, snapshot };

/// "state", "obs", ...: the message type's name (type "<name>/v1").
const char* kind_name(EventKind kind);
/// The topic segment: kind_name, except that control events go out on the state topic
/// (proto/messages/control.schema.json: a follower of r/<run>/state/ sees changes in order).
const char* topic_segment(EventKind kind);
/// "r/<run>/<topic_segment(kind)>/".
std::string topic_of(const std::string& run, EventKind kind);

struct StreamEvent {
  EventKind kind = EventKind::state;
  std::string run;               ///< run id
  std::uint64_t generation = 0;  ///< of the setpoints in force
  std::uint64_t step = 0;
  double sim_time = 0;
  nlohmann::json body;  ///< the message body (proto/messages/<kind>.schema.json)
  /// Snapshot only: x, y, vx, vy, omega, r as little-endian doubles, one vector per column.
  std::vector<std::vector<double>> columns;
};

/// An event as published: its topic (topic_of), its sequence number on that topic (1, 2, ...),
/// its event id within the run (1, 2, ..., over every kind: snapshots take ids too but are
/// not kept for replay), and the wall time it was published (Unix seconds).
struct PublishedEvent {
  std::string topic;
  std::uint64_t seq = 0;
  std::uint64_t event_id = 0;
  double wall_time = 0;
  StreamEvent event;
};

/// A subscriber's bounded queue. Overflow policy: drop the oldest (counted in dropped()).
class EventQueue {
 public:
  explicit EventQueue(std::size_t capacity) : capacity_(capacity) {}
  /// Waits up to `timeout` for an event; empty on timeout or after close() (close drops what
  /// was queued).
  std::optional<std::shared_ptr<const PublishedEvent>> pop(std::chrono::milliseconds timeout);
  void close();
  bool closed() const;
  std::uint64_t dropped() const;
  std::size_t size() const;

 private:
  friend class EventBus;
  void push(std::shared_ptr<const PublishedEvent> event);
  const std::size_t capacity_;
  mutable std::mutex mutex_;
  std::condition_variable ready_;
  std::deque<std::shared_ptr<const PublishedEvent>> events_;
  std::uint64_t dropped_ = 0;
  bool closed_ = false;
};

class EventBus {
 public:
  /// Keeps the last `replay_per_run` events of each run (snapshots are never kept), for the
  /// `replay_runs` runs that published last (a long-lived daemon's finished runs do not pile
  /// up: the ring of the run quiet longest goes first; its counters stay).
  explicit EventBus(std::size_t replay_per_run = 2048, std::size_t replay_runs = 64);

  /// Stamps and fans out; never blocks on subscribers. Returns the published event, or null
  /// for an event of a run forgotten (deleted) before it came: nothing of it is kept or sent.
  std::shared_ptr<const PublishedEvent> publish(StreamEvent event);

  /// A new subscriber queue of `capacity` events (0 counts as 1). `kinds` empty: every kind;
  /// `run` empty: every run. A queue closed by its consumer is dropped at the next publish.
  std::shared_ptr<EventQueue> subscribe(std::size_t capacity, std::vector<EventKind> kinds = {},
                                        std::string run = {});
  void unsubscribe(const std::shared_ptr<EventQueue>& queue);  ///< and closes it

  /// Kept events of `run` with event_id > after (for SSE Last-Event-ID).
  std::vector<std::shared_ptr<const PublishedEvent>> replay(const std::string& run,
                                                            std::uint64_t after) const;
  /// Last sequence number of every topic (for the heartbeat).
  std::map<std::string, std::uint64_t> last_sequences() const;
  /// The last event id given to `run` (0 before its first event).
  std::uint64_t last_event_id(const std::string& run) const;
  /// Forgets a deleted run's replay buffer and counters, and drops its later events (its
  /// worker may publish until it lets go; run ids are random, never reused).
  void forget(const std::string& run);

 private:
  struct Subscription {
    std::shared_ptr<EventQueue> queue;
    std::vector<EventKind> kinds;
    std::string run;
  };
  const std::size_t replay_per_run_, replay_runs_;
  mutable std::mutex mutex_;
  std::map<std::string, std::uint64_t> topic_seq_;
  std::map<std::string, std::uint64_t> run_event_id_;
  std::map<std::string, std::deque<std::shared_ptr<const PublishedEvent>>> replay_;
  std::map<std::string, std::uint64_t> replay_touched_;  // run -> publish_count_ at its last event
  std::uint64_t publish_count_ = 0;
  std::vector<Subscription> subscriptions_;
  // The runs forgotten last, oldest first (bounded: a worker lets go within a slice).
  std::set<std::string> forgotten_;
  std::deque<std::string> forgotten_order_;
};

}  // namespace shearcell::server
