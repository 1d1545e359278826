// What GET /metrics exposes, in Prometheus' text format (prometheus-cpp serialises it), named
// by Prometheus' conventions (counters end in _total, units in the name: _seconds, _bytes,
// _ratio; `promtool check metrics` is clean, tested):
//  - the daemon: shearcell_build_info, runs by state, finished runs by outcome, the queue,
//    the workers and their utilisation, steps per second, the data root's free space and the
//    writes failing for lack of it;
//  - the process: process_cpu_seconds_total, _resident_memory_bytes, _virtual_memory_bytes,
//    _open_fds, _max_fds, _start_time_seconds, _threads (from /proc/self);
//  - HTTP: requests by route and status, and their latency as a histogram by route;
//  - each run that runs, and for `keep_finished_seconds` after it ended (a dashboard still
//    shows how it ended): strain, steps, steps per second, the steady verdict and the live
//    mu*, nu and I with their errors, labelled with the run's id, its scene's name and the
//    user labels named in `run_labels` (label/<key> becomes label_<key>; a whitelist keeps
//    the number of series bounded).
// The transports add their own families (event streams, the ZeroMQ sockets) per scrape.
#pragma once

#include <prometheus/counter.h>
#include <prometheus/family.h>
#include <prometheus/histogram.h>
#include <prometheus/metric_family.h>
#include <prometheus/registry.h>

#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "run_engine.h"

namespace shearcell::server {

struct MetricsConfig {
  std::filesystem::path data_root;     ///< whose file system's free space is shown
  std::size_t workers = 1;             ///< runs that may execute at once
  double keep_finished_seconds = 600;  ///< a run's series stay this long after it ended
  /// User label keys copied onto every per-run series ("lab", "project").
  std::vector<std::string> run_labels;
};

class DaemonMetrics {
 public:
  DaemonMetrics(const RunEngine& engine, MetricsConfig config);

  /// One HTTP request: its route ("GET /v1/runs/{id}"), status and how long it took.
  void observe_request(const std::string& route, int status, double seconds);

  /// Every family, the daemon's, the process' and the runs', then `more`, as Prometheus text.
  std::string text(const std::vector<prometheus::MetricFamily>& more = {});

  /// The Prometheus label name of a user label key: "label_" + the key with every character
  /// outside [A-Za-z0-9_] as "_". Empty for a key that is not whitelisted.
  static std::string label_name(const std::string& key);

 private:
  struct Kept {
    proto::Run run;
    bool ended = false;
    std::chrono::steady_clock::time_point ended_at;
  };
  std::vector<prometheus::MetricFamily> daemon_families() const;
  std::vector<prometheus::MetricFamily> run_families();

  const RunEngine& engine_;
  const MetricsConfig config_;
  std::shared_ptr<prometheus::Registry> registry_;
  prometheus::Family<prometheus::Counter>& requests_;
  prometheus::Family<prometheus::Histogram>& latency_;
  std::mutex requests_mutex_;
  std::map<std::string, prometheus::Histogram*> latency_by_route_;
  std::mutex runs_mutex_;
  std::map<std::string, Kept> runs_;  ///< running, or ended less than keep_finished_seconds ago
};

}  // namespace shearcell::server
