// The event bus: per-topic sequence numbers, per-run event ids and replay after one, filters,
// and the overflow policy of a slow subscriber (drop the oldest, count, never block publish).
#include <gtest/gtest.h>

#include <chrono>
#include <thread>

#include "event_bus.h"

namespace shearcell::server {
namespace {

StreamEvent event(EventKind kind, const std::string& run, int n = 0) {
  StreamEvent e;
  e.kind = kind;
  e.run = run;
  e.generation = 1;
  e.step = static_cast<std::uint64_t>(n);
  e.body = {{"n", n}};
  return e;
}

TEST(EventBus, SequencePerTopicEventIdPerRun) {
  EventBus bus;
  const auto a1 = bus.publish(event(EventKind::state, "r-a"));
  const auto a2 = bus.publish(event(EventKind::obs, "r-a"));
  const auto a3 = bus.publish(event(EventKind::obs, "r-a"));
  const auto b1 = bus.publish(event(EventKind::obs, "r-b"));
  const auto a4 = bus.publish(event(EventKind::control, "r-a"));
  const auto a5 = bus.publish(event(EventKind::log, "r-a"));

  EXPECT_EQ(a1->topic, "r/r-a/state/");
  EXPECT_EQ(a2->topic, "r/r-a/obs/");
  EXPECT_EQ(a5->topic, "r/r-a/log/");
  EXPECT_EQ(a4->topic, "r/r-a/state/") << "control/v1 goes out on the state topic";
  EXPECT_EQ(a4->event.kind, EventKind::control);

  EXPECT_EQ(a1->seq, 1u);
  EXPECT_EQ(a2->seq, 1u);
  EXPECT_EQ(a3->seq, 2u);
  EXPECT_EQ(b1->seq, 1u) << "another run's topic counts on its own";
  EXPECT_EQ(a4->seq, 2u) << "after the state event on the same topic";
  EXPECT_EQ(a5->seq, 1u);

  EXPECT_EQ(a1->event_id, 1u);
  EXPECT_EQ(a2->event_id, 2u);
  EXPECT_EQ(a3->event_id, 3u);
  EXPECT_EQ(b1->event_id, 1u);
  EXPECT_EQ(a4->event_id, 4u);
  EXPECT_EQ(a5->event_id, 5u);
  EXPECT_EQ(bus.last_event_id("r-a"), 5u);
  EXPECT_EQ(bus.last_event_id("r-none"), 0u);
  EXPECT_GT(a1->wall_time, 1.6e9);

  const auto last = bus.last_sequences();
  EXPECT_EQ(last.at("r/r-a/state/"), 2u);
  EXPECT_EQ(last.at("r/r-a/obs/"), 2u);
  EXPECT_EQ(last.at("r/r-b/obs/"), 1u);
  EXPECT_EQ(last.at("r/r-a/log/"), 1u);
}

TEST(EventBus, ReplayAfterAnEventIdKeepsNoSnapshotsAndIsBounded) {
  EventBus bus(4);
  for (int n = 1; n <= 3; ++n) bus.publish(event(EventKind::obs, "r-a", n));
  StreamEvent snap = event(EventKind::snapshot, "r-a", 4);
  snap.columns = {{1.0, 2.0}};
  const auto s = bus.publish(std::move(snap));
  EXPECT_EQ(s->event_id, 4u);
  EXPECT_EQ(s->topic, "r/r-a/snapshot/");

  auto replayed = bus.replay("r-a", 1);
  ASSERT_EQ(replayed.size(), 2u) << "events 2 and 3; the snapshot is not kept";
  EXPECT_EQ(replayed[0]->event_id, 2u);
  EXPECT_EQ(replayed[1]->event_id, 3u);
  EXPECT_EQ(bus.replay("r-a", 0).size(), 3u);
  EXPECT_TRUE(bus.replay("r-a", 4).empty());
  EXPECT_TRUE(bus.replay("r-unknown", 0).empty());

  for (int n = 5; n <= 10; ++n) bus.publish(event(EventKind::state, "r-a", n));
  replayed = bus.replay("r-a", 0);
  ASSERT_EQ(replayed.size(), 4u) << "the ring keeps the last 4";
  EXPECT_EQ(replayed.front()->event_id, 7u);
  EXPECT_EQ(replayed.back()->event_id, 10u);

  bus.publish(event(EventKind::state, "r-b"));
  bus.forget("r-a");
  EXPECT_TRUE(bus.replay("r-a", 0).empty());
  EXPECT_EQ(bus.last_event_id("r-a"), 0u);
  const auto last = bus.last_sequences();
  EXPECT_EQ(last.count("r/r-a/state/"), 0u);
  EXPECT_EQ(last.count("r/r-a/obs/"), 0u);
  EXPECT_EQ(last.at("r/r-b/state/"), 1u) << "other runs are untouched";
  // A deleted run's worker may still publish until it lets go: none of that is kept or sent.
  const auto subscriber = bus.subscribe(8);
  EXPECT_EQ(bus.publish(event(EventKind::state, "r-a")), nullptr);
  EXPECT_TRUE(bus.replay("r-a", 0).empty());
  EXPECT_EQ(bus.last_event_id("r-a"), 0u);
  EXPECT_EQ(subscriber->size(), 0u);
  EXPECT_EQ(bus.publish(event(EventKind::state, "r-b"))->seq, 2u);
  EXPECT_EQ(subscriber->size(), 1u);
}

TEST(EventBus, ReplayRingsAreKeptForTheRunsThatPublishedLast) {
  EventBus bus(10, 2);
  bus.publish(event(EventKind::state, "r-a"));
  bus.publish(event(EventKind::state, "r-b"));
  bus.publish(event(EventKind::state, "r-a"));  // r-b is now the quietest
  bus.publish(event(EventKind::state, "r-c"));
  EXPECT_EQ(bus.replay("r-a", 0).size(), 2u);
  EXPECT_TRUE(bus.replay("r-b", 0).empty()) << "the ring of the run quiet longest goes";
  EXPECT_EQ(bus.replay("r-c", 0).size(), 1u);
  EXPECT_EQ(bus.publish(event(EventKind::state, "r-b"))->seq, 2u) << "its counters stay";
  EXPECT_EQ(bus.replay("r-b", 0).size(), 1u);
  EXPECT_TRUE(bus.replay("r-a", 0).empty());
}

TEST(EventBus, SubscribersFilterByKindAndRun) {
  EventBus bus;
  const auto all = bus.subscribe(100);
  const auto obs_only = bus.subscribe(100, {EventKind::obs});
  const auto run_b = bus.subscribe(100, {}, "r-b");
  const auto state_of_a = bus.subscribe(100, {EventKind::state, EventKind::control}, "r-a");

  bus.publish(event(EventKind::state, "r-a"));
  bus.publish(event(EventKind::obs, "r-a"));
  bus.publish(event(EventKind::obs, "r-b"));
  bus.publish(event(EventKind::control, "r-a"));

  EXPECT_EQ(all->size(), 4u);
  EXPECT_EQ(obs_only->size(), 2u);
  EXPECT_EQ(run_b->size(), 1u);
  EXPECT_EQ(state_of_a->size(), 2u);

  const auto first = all->pop(std::chrono::milliseconds(0));
  ASSERT_TRUE(first.has_value());
  EXPECT_EQ((*first)->event.kind, EventKind::state);
  EXPECT_EQ(all->size(), 3u);

  bus.unsubscribe(obs_only);
  EXPECT_TRUE(obs_only->closed());
  bus.publish(event(EventKind::obs, "r-a"));
  EXPECT_FALSE(obs_only->pop(std::chrono::milliseconds(0)).has_value());
  EXPECT_EQ(all->size(), 4u);
}

TEST(EventBus, PopWaitsTimesOutAndWakesOnClose) {
  EventBus bus;
  const auto queue = bus.subscribe(10);
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_FALSE(queue->pop(std::chrono::milliseconds(30)).has_value());
  EXPECT_GE(std::chrono::steady_clock::now() - t0, std::chrono::milliseconds(25));

  std::thread producer([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    bus.publish(event(EventKind::log, "r-a", 7));
  });
  const auto got = queue->pop(std::chrono::seconds(10));
  producer.join();
  ASSERT_TRUE(got.has_value());
  EXPECT_EQ((*got)->event.body["n"], 7);

  std::thread closer([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    queue->close();
  });
  const auto t1 = std::chrono::steady_clock::now();
  EXPECT_FALSE(queue->pop(std::chrono::seconds(10)).has_value());
  closer.join();
  EXPECT_LT(std::chrono::steady_clock::now() - t1, std::chrono::seconds(5)) << "close wakes pop";
}

TEST(EventBus, SlowSubscriberDropsOldestAndNeverBlocksPublish) {
  EventBus bus(16);
  const auto slow = bus.subscribe(10);  // never drained while publishing
  const auto fast = bus.subscribe(20000);

  const auto t0 = std::chrono::steady_clock::now();
  std::uint64_t last_seq = 0;
  bool consecutive = true;
  for (int n = 1; n <= 10000; ++n) {
    const auto e = bus.publish(event(EventKind::obs, "r-a", n));
    consecutive = consecutive && e->seq == last_seq + 1;
    last_seq = e->seq;
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LT(seconds, 2.0) << "publishing must not wait for the slow subscriber";
  EXPECT_TRUE(consecutive) << "the bus numbers every event, whatever a subscriber drops";
  EXPECT_EQ(last_seq, 10000u);

  EXPECT_EQ(slow->dropped(), 9990u);
  EXPECT_EQ(slow->size(), 10u);
  EXPECT_EQ(fast->dropped(), 0u);
  EXPECT_EQ(fast->size(), 10000u);
  // The slow queue kept the newest 10, in order.
  for (std::uint64_t seq = 9991; seq <= 10000; ++seq) {
    const auto e = slow->pop(std::chrono::milliseconds(0));
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ((*e)->seq, seq);
  }
  EXPECT_FALSE(slow->pop(std::chrono::milliseconds(0)).has_value());
}

TEST(EventBus, ConcurrentPublishersKeepEachTopicConsecutive) {
  EventBus bus(8);
  const auto queue = bus.subscribe(100000);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&bus] {
      for (int n = 0; n < 2000; ++n) bus.publish(event(EventKind::obs, "r-a", n));
    });
  for (auto& t : threads) t.join();
  std::uint64_t expected = 1;
  while (const auto e = queue->pop(std::chrono::milliseconds(0))) {
    ASSERT_EQ((*e)->seq, expected) << "a subscriber sees a topic in sequence order";
    EXPECT_EQ((*e)->event_id, expected);
    ++expected;
  }
  EXPECT_EQ(expected, 8001u);
}

}  // namespace
}  // namespace shearcell::server
