// Building Prometheus metric families at scrape time (prometheus-cpp's data model, serialised
// by its TextSerializer): a family is made, samples are added with their labels, and the
// daemon's /metrics hands the lot to the serializer. Stateful metrics (request counts and
// latencies) live in a prometheus::Registry instead (daemon_metrics.h).
#pragma once

#include <prometheus/metric_family.h>

#include <cmath>
#include <string>
#include <utility>
#include <vector>

namespace shearcell::server::metrics {

using Labels = std::vector<std::pair<std::string, std::string>>;

inline prometheus::MetricFamily family(std::string name, std::string help,
                                       prometheus::MetricType type) {
  prometheus::MetricFamily f;
  f.name = std::move(name);
  f.help = std::move(help);
  f.type = type;
  return f;
}
inline prometheus::MetricFamily gauge(std::string name, std::string help) {
  return family(std::move(name), std::move(help), prometheus::MetricType::Gauge);
}
inline prometheus::MetricFamily counter(std::string name, std::string help) {
  return family(std::move(name), std::move(help), prometheus::MetricType::Counter);
}

/// One sample; a non-finite value is left out (Prometheus would store NaN, which a dashboard
/// draws as a gap anyway, and alerts on it misfire).
inline void add(prometheus::MetricFamily& f, double value, const Labels& labels = {}) {
  if (!std::isfinite(value)) return;
  prometheus::ClientMetric m;
  for (const auto& [name, v] : labels) m.label.push_back({name, v});
  if (f.type == prometheus::MetricType::Counter)
    m.counter.value = value;
  else
    m.gauge.value = value;
  f.metric.push_back(std::move(m));
}

}  // namespace shearcell::server::metrics
