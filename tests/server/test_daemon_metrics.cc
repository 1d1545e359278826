// /metrics of a real daemon (issue 16, server/daemon_metrics.h): Prometheus' own linter
// (`promtool check metrics`) finds nothing to fix; a run's series carry its id, name and the
// whitelisted user labels while it runs, say how it ended, and go once kept long enough; the
// finished-runs counter counts its end; the request latency is a histogram by route; and every
// metric that docker/prometheus/rules.yml and the Grafana dashboard name is one the daemon
// exposes (or a rule records), so neither queries a name that does not exist.
#include <cstdio>
#include <fstream>
#include <regex>
#include <set>

#include "../client/run_shell.h"
#include "executor_reference.h"

namespace shearcell::daemon_test {
namespace {


bool have_promtool() { return std::system("command -v promtool >/dev/null 2>&1") == 0; }

#define REQUIRE_PROMTOOL()                                                              \
  do {                                                                                  \
    if (!have_promtool()) {                                                             \
      const char* ci = std::getenv("CI");                                               \
      if (ci && std::string(ci) == "true") FAIL() << "CI: promtool missing (make test)"; \
      GTEST_SKIP() << "promtool missing (Debian: prometheus)";                          \
    }                                                                                   \
  } while (0)

std::string scrape(httplib::Client& c) {
  const auto r = c.Get("/metrics");
  if (!r || r->status != 200) return {};
  return r->body;
}

/// The sample lines of `text` whose series starts with `prefix` (name and labels).
std::vector<std::string> samples(const std::string& text, const std::string& prefix) {
  std::vector<std::string> out;
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line);)
    if (line.rfind(prefix, 0) == 0) out.push_back(line);
  return out;
}

/// The value of the one sample of `series` (name{labels} exactly as written), or NaN.
double value_of(const std::string& text, const std::string& series) {
  for (const std::string& line : samples(text, series + " "))
    return std::stod(line.substr(series.size() + 1));
  return std::nan("");
}

/// Names of the families `text` declares (# TYPE lines).
std::set<std::string> families(const std::string& text) {
  std::set<std::string> out;
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line);) {
    if (line.rfind("# TYPE ", 0) != 0) continue;
    std::istringstream words(line.substr(7));
    std::string name;
    words >> name;
    out.insert(name);
  }
  return out;
}

const fs::path kSourceDir = fs::path(SHEARCELL_PROTO_DIR).parent_path();

TEST(DaemonMetrics, PromtoolIsCleanAndARunsSeriesLiveWhileItRunsAndAWhileAfter) {
  const fs::path dir = scratch("metrics_daemon");
  Daemon d(dir, dir / "data",
           {"--metrics-run-labels", "lab,project", "--metrics-keep-seconds", "4"});
  d.start();
  auto c = d.client();
  const std::string id =
      submit(c, {{"scene", tiny_run_scene(8)}, {"labels", {{"lab", "grenoble"}}}})["metadata"]["id"];
  wait_shearing(c, id, 1);
  const std::string running = scrape(c);
  ASSERT_FALSE(samples(running, "shearcell_run_running{run=\"" + id + "\"").empty()) << running;
  const std::string name = get_run(c, id)["spec"]["scene"].value("name", "");
  const std::string series =
      "{run=\"" + id + "\",name=\"" + name + "\",label_lab=\"grenoble\",label_project=\"\"}";
  EXPECT_EQ(value_of(running, "shearcell_run_running" + series), 1.0) << running;
  EXPECT_GT(value_of(running, "shearcell_run_strain" + series), 1.0);
  EXPECT_EQ(value_of(running, "shearcell_run_target_strain" + series), 8.0);
  EXPECT_GT(value_of(running, "shearcell_run_steps_total" + series), 0.0);
  EXPECT_EQ(value_of(running, "shearcell_workers_busy"), 1.0);
  EXPECT_EQ(value_of(running, "shearcell_runs{state=\"RUNNING\"}"), 1.0);

  wait_state(c, id, "SUCCEEDED", 120s);
  const std::string ended = scrape(c);
  EXPECT_EQ(value_of(ended, "shearcell_run_running" + series), 0.0) << ended;
  EXPECT_FALSE(samples(ended, "shearcell_run_info{run=\"" + id + "\"").empty());
  EXPECT_NE(samples(ended, "shearcell_run_info{run=\"" + id + "\"")[0].find("state=\"SUCCEEDED\""),
            std::string::npos);
  EXPECT_EQ(value_of(ended, "shearcell_runs_finished_total{outcome=\"SUCCEEDED\"}"), 1.0);
  EXPECT_EQ(value_of(ended, "shearcell_runs_finished_total{outcome=\"FAILED\"}"), 0.0);
  EXPECT_GT(value_of(ended, "shearcell_run_friction" + series), 0.0) << "the live mu*";
  EXPECT_GE(value_of(ended,
                     "shearcell_http_request_duration_seconds_count{route=\"POST /v1/runs\"}"),
            1.0);
  EXPECT_FALSE(samples(ended, "shearcell_http_request_duration_seconds_bucket{route=\"GET "
                              "/v1/runs/{id}\",le=\"0.001\"}")
                   .empty())
      << ended;
  EXPECT_GT(value_of(ended, "process_resident_memory_bytes"), 1e6);
  EXPECT_GT(value_of(ended, "shearcell_storage_free_bytes"), 0.0);
  EXPECT_EQ(samples(ended, "shearcell_steps_per_second_total").size(), 0u)
      << "a gauge is not named like a counter";

  // Kept 4 s after its end (--metrics-keep-seconds), then gone.
  std::this_thread::sleep_for(4500ms);
  scrape(c);  // a scrape notices the age
  const std::string later = scrape(c);
  EXPECT_TRUE(samples(later, "shearcell_run_info{run=\"" + id + "\"").empty()) << later;

  REQUIRE_PROMTOOL();
  const fs::path file = dir / "metrics.txt";
  std::ofstream(file) << ended;
  const auto lint =
      shearcell::testing::run_shell("promtool check metrics < " + file.string() + " 2>&1");
  EXPECT_EQ(lint.exit_code, 0) << lint.output;
  EXPECT_EQ(lint.output, "") << "promtool has advice:\n" << lint.output;
}

TEST(DaemonMetrics, EveryMetricTheRulesAndTheDashboardNameIsExposedOrRecorded) {
  const fs::path dir = scratch("metrics_names");
  Daemon d(dir, dir / "data");
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", tiny_run_scene(4)}})["metadata"]["id"];
  wait_state(c, id, "SUCCEEDED", 120s);  // its series are kept after it ended
  const std::set<std::string> exposed = families(scrape(c));
  ASSERT_TRUE(exposed.count("shearcell_run_friction_error")) << "declared even while absent";

  const std::string rules = read_text(kSourceDir / "docker/prometheus/rules.yml");
  std::set<std::string> recorded = {"up"};  // Prometheus' own
  const std::regex record(R"(record:\s*(\S+))");
  for (auto it = std::sregex_iterator(rules.begin(), rules.end(), record);
       it != std::sregex_iterator(); ++it)
    recorded.insert((*it)[1]);
  ASSERT_GE(recorded.size(), 4u);

  const std::regex name(R"((shearcell[:_][a-z0-9_:]+|process_[a-z_]+))");
  std::string queries;
  const std::regex expr(R"(expr:\s*(.+))");
  for (auto it = std::sregex_iterator(rules.begin(), rules.end(), expr);
       it != std::sregex_iterator(); ++it)
    queries += std::string((*it)[1]) + "\n";
  const json dashboard = json::parse(read_text(kSourceDir / "docker/grafana/shearcell.json"));
  std::size_t targets = 0;
  for (const json& panel : dashboard["panels"])
    for (const json& t : panel.value("targets", json::array())) {
      queries += t["expr"].get<std::string>() + "\n";
      ++targets;
    }
  for (const json& v : dashboard["templating"]["list"])
    if (v.contains("definition")) queries += v["definition"].get<std::string>() + "\n";
  ASSERT_GE(targets, 15u);

  std::set<std::string> unknown;
  std::size_t names = 0;
  for (auto it = std::sregex_iterator(queries.begin(), queries.end(), name);
       it != std::sregex_iterator(); ++it) {
    std::string n = (*it)[1];
    ++names;
    if (recorded.count(n) || exposed.count(n)) continue;
    for (const char* suffix : {"_bucket", "_count", "_sum"}) {
      const std::string s = suffix;
      if (n.size() > s.size() && n.compare(n.size() - s.size(), s.size(), s) == 0 &&
          exposed.count(n.substr(0, n.size() - s.size())))
        n.clear();
    }
    if (!n.empty()) unknown.insert(n);
  }
  EXPECT_GT(names, 20u);
  std::string list;
  for (const auto& n : unknown) list += " " + n;
  EXPECT_TRUE(unknown.empty()) << "named by the rules or the dashboard, exposed by nobody:" << list;
}

}  // namespace
}  // namespace shearcell::daemon_test
