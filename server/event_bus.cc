// One mutex guards the bus (counters, replay rings, subscriber list) and each queue has its
// own. publish() holds the bus mutex while it stamps an event and pushes it to the matching
// queues, so every subscriber sees each topic's events in sequence order; a push only takes
// the queue's mutex for a deque operation (a consumer never holds it while it works), so a
// slow consumer costs publish nothing but the drop of its oldest event.
#include "event_bus.h"

#include <algorithm>

namespace shearcell::server {

namespace {

double unix_seconds_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

bool wants(const std::vector<EventKind>& kinds, EventKind kind) {
  return kinds.empty() || std::find(kinds.begin(), kinds.end(), kind) != kinds.end();
}

}  // namespace

const char* kind_name(EventKind kind) {
  switch (kind) {
    case EventKind::state:
      return "state";
    case EventKind::obs:
      return "obs";
    case EventKind::profile:
      return "profile";
    case EventKind::log:
      return "log";
    case EventKind::control:
      return "control";
    case EventKind::snapshot:
      return "snapshot";
  }
  return "unknown";
}

const char* topic_segment(EventKind kind) {
  // proto/messages/control.schema.json: control/v1 goes out on the state topic, so that a
  // follower of r/<run>/state/ sees setpoint changes in order with the states around them.
  return kind == EventKind::control ? "state" : kind_name(kind);
}

std::string topic_of(const std::string& run, EventKind kind) {
  return "r/" + run + "/" + topic_segment(kind) + "/";
}

// ---------------------------------------------------------------------------------------------
// EventQueue

void EventQueue::push(std::shared_ptr<const PublishedEvent> event) {
  {
    std::lock_guard lock(mutex_);
    if (closed_) return;
    // Overflow policy: drop the oldest. A capacity of 0 behaves as 1 (the latest event).
    while (!events_.empty() && events_.size() >= std::max<std::size_t>(capacity_, 1)) {
      events_.pop_front();
      ++dropped_;
    }
    events_.push_back(std::move(event));
  }
  ready_.notify_one();
}

std::optional<std::shared_ptr<const PublishedEvent>> EventQueue::pop(
    std::chrono::milliseconds timeout) {
  std::unique_lock lock(mutex_);
  ready_.wait_for(lock, timeout, [&] { return closed_ || !events_.empty(); });
  if (closed_ || events_.empty()) return std::nullopt;
  auto event = std::move(events_.front());
  events_.pop_front();
  return event;
}

void EventQueue::close() {
  {
    std::lock_guard lock(mutex_);
    closed_ = true;
    events_.clear();
  }
  ready_.notify_all();
}

bool EventQueue::closed() const {
  std::lock_guard lock(mutex_);
  return closed_;
}

std::uint64_t EventQueue::dropped() const {
  std::lock_guard lock(mutex_);
  return dropped_;
}

std::size_t EventQueue::size() const {
  std::lock_guard lock(mutex_);
  return events_.size();
}

// ---------------------------------------------------------------------------------------------
// EventBus

// Far more deletions than can happen while one deleted run's worker finishes its slice.
constexpr std::size_t kForgottenKept = 4096;

EventBus::EventBus(std::size_t replay_per_run, std::size_t replay_runs)
    : replay_per_run_(replay_per_run), replay_runs_(std::max<std::size_t>(replay_runs, 1)) {}

std::shared_ptr<const PublishedEvent> EventBus::publish(StreamEvent event) {
  auto published = std::make_shared<PublishedEvent>();
  published->topic = topic_of(event.run, event.kind);
  published->wall_time = unix_seconds_now();
  const EventKind kind = event.kind;
  const std::string run = event.run;
  published->event = std::move(event);

  std::lock_guard lock(mutex_);
  if (forgotten_.contains(run)) return nullptr;
  published->seq = ++topic_seq_[published->topic];
  published->event_id = ++run_event_id_[run];
  std::shared_ptr<const PublishedEvent> shared = std::move(published);
  if (kind != EventKind::snapshot && replay_per_run_ > 0) {
    auto& ring = replay_[run];
    ring.push_back(shared);
    while (ring.size() > replay_per_run_) ring.pop_front();
    replay_touched_[run] = ++publish_count_;
    if (replay_.size() > replay_runs_) {  // O(runs), only when a new run pushes one out
      const auto quiet =
          std::min_element(replay_touched_.begin(), replay_touched_.end(),
                           [](const auto& a, const auto& b) { return a.second < b.second; });
      replay_.erase(quiet->first);
      replay_touched_.erase(quiet);
    }
  }
  // Closed queues (their consumer went away without unsubscribing) are pruned here.
  std::erase_if(subscriptions_, [](const Subscription& s) { return s.queue->closed(); });
  for (const Subscription& s : subscriptions_) {
    if (!wants(s.kinds, kind) || (!s.run.empty() && s.run != run)) continue;
    s.queue->push(shared);
  }
  return shared;
}

std::shared_ptr<EventQueue> EventBus::subscribe(std::size_t capacity, std::vector<EventKind> kinds,
                                                std::string run) {
  auto queue = std::make_shared<EventQueue>(capacity);
  std::lock_guard lock(mutex_);
  subscriptions_.push_back({queue, std::move(kinds), std::move(run)});
  return queue;
}

void EventBus::unsubscribe(const std::shared_ptr<EventQueue>& queue) {
  {
    std::lock_guard lock(mutex_);
    std::erase_if(subscriptions_, [&](const Subscription& s) { return s.queue == queue; });
  }
  if (queue) queue->close();
}

std::vector<std::shared_ptr<const PublishedEvent>> EventBus::replay(const std::string& run,
                                                                    std::uint64_t after) const {
  std::lock_guard lock(mutex_);
  std::vector<std::shared_ptr<const PublishedEvent>> out;
  const auto it = replay_.find(run);
  if (it == replay_.end()) return out;
  for (const auto& e : it->second)
    if (e->event_id > after) out.push_back(e);
  return out;
}

std::map<std::string, std::uint64_t> EventBus::last_sequences() const {
  std::lock_guard lock(mutex_);
  return topic_seq_;
}

std::uint64_t EventBus::last_event_id(const std::string& run) const {
  std::lock_guard lock(mutex_);
  const auto it = run_event_id_.find(run);
  return it == run_event_id_.end() ? 0 : it->second;
}

void EventBus::forget(const std::string& run) {
  const std::string prefix = "r/" + run + "/";
  std::lock_guard lock(mutex_);
  replay_.erase(run);
  replay_touched_.erase(run);
  run_event_id_.erase(run);
  std::erase_if(topic_seq_, [&](const auto& entry) { return entry.first.starts_with(prefix); });
  if (forgotten_.insert(run).second) forgotten_order_.push_back(run);
  while (forgotten_order_.size() > kForgottenKept) {
    forgotten_.erase(forgotten_order_.front());
    forgotten_order_.pop_front();
  }
}

}  // namespace shearcell::server
