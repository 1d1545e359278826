#include "daemon_metrics.h"

#include <prometheus/text_serializer.h>
#include <sys/resource.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <set>
#include <sstream>

#include "metric_families.h"
#include "shearcell/proto/provenance.h"

namespace shearcell::server {

namespace {

using Clock = std::chrono::steady_clock;
using metrics::add;
using metrics::counter;
using metrics::gauge;
using metrics::Labels;
using proto::RunState;

// Latency buckets of a route, in seconds: from a cached GET (about 0.1 ms) to a submit that
// validates and stores a scene, or a snapshot that waits for a worker (seconds).
const prometheus::Histogram::BucketBoundaries kLatencyBuckets = {
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10};

/// /proc/self/stat fields 14-15 (utime, stime: clock ticks), 20 (threads), 22 (start time:
/// ticks after boot), 23 (vsize: bytes), 24 (rss: pages).
struct ProcessStat {
  double cpu_seconds = NAN, threads = NAN, start_time_seconds = NAN, virtual_bytes = NAN,
         resident_bytes = NAN;
};
ProcessStat process_stat() {
  ProcessStat p;
  std::ifstream in("/proc/self/stat");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const auto close = text.rfind(')');  // the command name may hold spaces
  if (close == std::string::npos) return p;
  std::istringstream fields(text.substr(close + 2));
  std::vector<std::string> f((std::istream_iterator<std::string>(fields)),
                             std::istream_iterator<std::string>());
  // f[0] is field 3 (state).
  if (f.size() < 22) return p;
  const double ticks = static_cast<double>(::sysconf(_SC_CLK_TCK));
  const double page = static_cast<double>(::sysconf(_SC_PAGESIZE));
  p.cpu_seconds = (std::stod(f[11]) + std::stod(f[12])) / ticks;
  p.threads = std::stod(f[17]);
  p.virtual_bytes = std::stod(f[20]);
  p.resident_bytes = std::stod(f[21]) * page;
  // Boot time from /proc/stat's btime, in seconds since the epoch.
  std::ifstream stat("/proc/stat");
  for (std::string line; std::getline(stat, line);) {
    if (line.rfind("btime ", 0) == 0) {
      p.start_time_seconds = std::stod(line.substr(6)) + std::stod(f[19]) / ticks;
      break;
    }
  }
  return p;
}

double open_fds() {
  std::error_code ec;
  double n = 0;
  for (auto it = std::filesystem::directory_iterator("/proc/self/fd", ec);
       !ec && it != std::filesystem::directory_iterator(); it.increment(ec))
    ++n;
  return ec ? NAN : n;
}

/// value and error of status.observables.bulk.<name> (null or absent: NaN).
std::pair<double, double> bulk_value(const proto::Run& run, const char* name) {
  const nlohmann::json& o = run.status.observables;
  if (!o.is_object() || !o.contains("bulk") || !o["bulk"].is_object() ||
      !o["bulk"].contains(name))
    return {NAN, NAN};
  const nlohmann::json& v = o["bulk"][name];
  const auto number = [&](const char* key) {
    return v.is_object() && v.contains(key) && v[key].is_number() ? v[key].get<double>() : NAN;
  };
  return {number("value"), number("error")};
}

/// 1 when the monitor calls the run steady, 0 when not yet (or no longer), NaN before shear.
double steady(const proto::Run& run) {
  const nlohmann::json& s = run.status.statistics;
  if (!s.is_object() || !s.contains("steady_state") || !s["steady_state"].is_object()) return NAN;
  const nlohmann::json& verdict = s["steady_state"].value("verdict", nlohmann::json());
  if (!verdict.is_string()) return NAN;
  return verdict == "steady" ? 1.0 : 0.0;
}

}  // namespace

DaemonMetrics::DaemonMetrics(const RunEngine& engine, MetricsConfig config)
    : engine_(engine),
      config_(std::move(config)),
      registry_(std::make_shared<prometheus::Registry>()),
      requests_(prometheus::BuildCounter()
                    .Name("shearcell_http_requests_total")
                    .Help("HTTP requests by route and status.")
                    .Register(*registry_)),
      latency_(prometheus::BuildHistogram()
                   .Name("shearcell_http_request_duration_seconds")
                   .Help("Time from a request's arrival to its response, by route (event "
                         "streams: until the stream ends).")
                   .Register(*registry_)) {}

void DaemonMetrics::observe_request(const std::string& route, int status, double seconds) {
  requests_.Add({{"route", route}, {"code", std::to_string(status)}}).Increment();
  prometheus::Histogram* h = nullptr;
  {
    std::lock_guard lock(requests_mutex_);
    auto& slot = latency_by_route_[route];
    if (!slot) slot = &latency_.Add({{"route", route}}, kLatencyBuckets);
    h = slot;
  }
  h->Observe(seconds);
}

std::string DaemonMetrics::label_name(const std::string& key) {
  std::string out = "label_";
  for (const char c : key)
    out += (std::isalnum(static_cast<unsigned char>(c)) || c == '_') ? c : '_';
  return out;
}

std::vector<prometheus::MetricFamily> DaemonMetrics::daemon_families() const {
  std::vector<prometheus::MetricFamily> out;
  const proto::Software software = proto::this_software();
  auto info = gauge("shearcell_build_info",
                    "Always 1; the build's version, git commit, compiler and flags as labels.");
  add(info, 1,
      {{"version", software.version},
       {"git_commit", software.git_commit},
       {"compiler", software.compiler},
       {"build_type", software.build_type},
       {"native", software.native ? "true" : "false"}});
  out.push_back(std::move(info));

  const EngineMetrics m = engine_.metrics();
  auto runs = gauge("shearcell_runs", "Runs in the store by state.");
  for (const auto& [state, n] : m.runs_by_state)
    add(runs, static_cast<double>(n), {{"state", std::string(proto::state_name(state))}});
  out.push_back(std::move(runs));
  auto finished = counter("shearcell_runs_finished_total",
                          "Runs that reached an end since the daemon started, by outcome.");
  for (const RunState s : {RunState::succeeded, RunState::failed, RunState::cancelled}) {
    const auto it = m.finished.find(s);
    add(finished, it == m.finished.end() ? 0.0 : static_cast<double>(it->second),
        {{"outcome", std::string(proto::state_name(s))}});
  }
  out.push_back(std::move(finished));
  // Families of one unlabelled sample.
  const auto one = [&out](prometheus::MetricFamily f, double value) {
    add(f, value);
    out.push_back(std::move(f));
  };
  const double busy = static_cast<double>(m.running.size());
  one(gauge("shearcell_queue_length", "Runs waiting for a worker."),
      static_cast<double>(m.queue_length));
  one(gauge("shearcell_workers", "Runs that may execute at once (--workers)."),
      static_cast<double>(config_.workers));
  one(gauge("shearcell_workers_busy", "Runs executing now."), busy);
  one(gauge("shearcell_worker_utilization_ratio",
            "Runs executing over the runs that may execute at once."),
      config_.workers ? busy / static_cast<double>(config_.workers) : NAN);
  one(gauge("shearcell_steps_per_second", "Time steps per second, all running runs."),
      m.steps_per_second);

  struct statvfs fs {};
  if (!config_.data_root.empty() && ::statvfs(config_.data_root.c_str(), &fs) == 0) {
    const double unit = static_cast<double>(fs.f_frsize);
    one(gauge("shearcell_storage_free_bytes",
              "Bytes the daemon may still write in its data root's file system."),
        static_cast<double>(fs.f_bavail) * unit);
    one(gauge("shearcell_storage_size_bytes", "Size of the data root's file system."),
        static_cast<double>(fs.f_blocks) * unit);
  }
  one(gauge("shearcell_storage_write_failing",
            "1 while some write fails for lack of space (runs wait PAUSED), else 0."),
      engine_.storage_failing() ? 1.0 : 0.0);

  const ProcessStat p = process_stat();
  one(counter("process_cpu_seconds_total", "User and system CPU time spent, seconds."),
      p.cpu_seconds);
  one(gauge("process_resident_memory_bytes", "Resident memory size in bytes."), p.resident_bytes);
  one(gauge("process_virtual_memory_bytes", "Virtual memory size in bytes."), p.virtual_bytes);
  one(gauge("process_start_time_seconds", "Start time of the process since the Unix epoch, seconds."),
      p.start_time_seconds);
  one(gauge("process_threads", "Threads of the process."), p.threads);
  one(gauge("process_open_fds", "Open file descriptors."), open_fds());
  struct rlimit limit {};
  if (::getrlimit(RLIMIT_NOFILE, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY)
    one(gauge("process_max_fds", "Maximum number of open file descriptors."),
        static_cast<double>(limit.rlim_cur));
  return out;
}

std::vector<prometheus::MetricFamily> DaemonMetrics::run_families() {
  const EngineMetrics m = engine_.metrics();
  std::map<std::string, const EngineMetrics::Progress*> running;
  for (const auto& p : m.running) running[p.run] = &p;
  std::vector<std::pair<proto::Run, const EngineMetrics::Progress*>> shown;
  {
    std::lock_guard lock(runs_mutex_);
    const auto now = Clock::now();
    for (auto it = running.begin(); it != running.end();) {
      auto run = engine_.get(it->first);
      // Stored as ended a moment before its worker lets go of it: ended, from now.
      if (!run || proto::is_terminal(run->status.state)) {
        if (run && !runs_.count(it->first)) runs_[it->first] = Kept{std::move(*run), true, now};
        it = running.erase(it);
        continue;
      }
      runs_[it->first] = Kept{std::move(*run), false, {}};
      ++it;
    }
    for (auto it = runs_.begin(); it != runs_.end();) {
      Kept& k = it->second;
      if (!running.count(it->first) && !k.ended) {
        // Its last document: how it ended (an ended run is read once more, then kept).
        if (auto run = engine_.get(it->first)) k.run = std::move(*run);
        k.ended = true;
        k.ended_at = now;
      }
      const double since =
          k.ended ? std::chrono::duration<double>(now - k.ended_at).count() : 0.0;
      if (k.ended && (since > config_.keep_finished_seconds || !engine_.get(it->first))) {
        it = runs_.erase(it);
        continue;
      }
      const auto p = running.find(it->first);
      shown.emplace_back(k.run, p == running.end() ? nullptr : p->second);
      ++it;
    }
  }

  auto info = gauge("shearcell_run_info",
                    "Always 1 for each run shown; its state and executor as labels.");
  auto is_running = gauge("shearcell_run_running", "1 while the run executes, 0 once it ended.");
  auto strain = gauge("shearcell_run_strain", "Shear strain of the run (dimensionless).");
  auto target = gauge("shearcell_run_target_strain",
                      "Shear strain at which the run stops at the latest (run.shear_strain).");
  auto steps = counter("shearcell_run_steps_total", "Time steps the run has done.");
  auto speed = gauge("shearcell_run_steps_per_second", "Time steps per second of the run.");
  auto steady_gauge = gauge("shearcell_run_steady",
                            "1 while the steady-state monitor calls the run steady, else 0.");
  struct Observable {
    const char* key;
    prometheus::MetricFamily value, error;
  };
  std::vector<Observable> observables;
  for (const auto& [key, name, what] :
       std::vector<std::tuple<const char*, const char*, const char*>>{
           {"friction", "shearcell_run_friction", "Effective friction mu* = S / P"},
           {"solid_fraction", "shearcell_run_solid_fraction", "Solid fraction nu"},
           {"inertial_number", "shearcell_run_inertial_number", "Inertial number I"}}) {
    observables.push_back(
        {key,
         gauge(name, std::string(what) + " of the central layer, averaged over the steady part "
                                         "(or the provisional one), dimensionless."),
         gauge(std::string(name) + "_error",
               std::string("Standard error of ") + what +
                   " (correlation included); absent while it cannot be estimated.")});
  }

  for (const auto& [run, progress] : shown) {
    Labels labels = {{"run", run.metadata.id}, {"name", run.spec.scene.name}};
    for (const std::string& key : config_.run_labels) {
      const auto it = run.metadata.labels.find(key);
      labels.emplace_back(label_name(key), it == run.metadata.labels.end() ? "" : it->second);
    }
    Labels with_state = labels;
    with_state.emplace_back("state", std::string(proto::state_name(run.status.state)));
    with_state.emplace_back("executor",
                            run.status.executor.kind.empty() ? "threads" : run.status.executor.kind);
    add(info, 1, with_state);
    add(is_running, progress ? 1.0 : 0.0, labels);
    add(strain, progress ? progress->strain : run.status.strain, labels);
    if (progress) add(target, progress->target_strain, labels);
    add(steps, static_cast<double>(run.status.step), labels);
    add(speed, progress ? progress->steps_per_second : 0.0, labels);
    add(steady_gauge, steady(run), labels);
    for (Observable& o : observables) {
      const auto [value, error] = bulk_value(run, o.key);
      add(o.value, value, labels);
      add(o.error, error, labels);
    }
  }
  std::vector<prometheus::MetricFamily> out;
  for (auto* f : {&info, &is_running, &strain, &target, &steps, &speed, &steady_gauge})
    out.push_back(std::move(*f));
  for (Observable& o : observables) {
    out.push_back(std::move(o.value));
    out.push_back(std::move(o.error));
  }
  return out;
}

std::string DaemonMetrics::text(const std::vector<prometheus::MetricFamily>& more) {
  std::vector<prometheus::MetricFamily> all = daemon_families();
  for (auto& f : registry_->Collect()) all.push_back(std::move(f));
  for (auto& f : run_families()) all.push_back(std::move(f));
  all.insert(all.end(), more.begin(), more.end());
  std::ostringstream out;
  prometheus::TextSerializer().Serialize(out, all);
  return out.str();
}

}  // namespace shearcell::server
