// shearcelld end to end: the real binary on free loopback ports (--http-port 0 ... and
// --ports-file), driven over HTTP with httplib::Client and over ZeroMQ with DEALER and SUB
// sockets, stopped with SIGTERM (or killed with SIGKILL to stage a crash). The scenes are
// tiny (100 grains, about a second to shear to a strain of 0.5) so the whole binary stays
// well under a minute; the "long" runs are cancelled as soon as they have served their turn.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "daemon_process.h"

namespace {

using namespace shearcell::daemon_test;

// ---------------------------------------------------------------------------------------------
// Scenes

json tiny_scene(double strain = 0.5) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

/// Runs for minutes unless cancelled.
json long_scene() { return tiny_scene(5000); }

/// The tiny packing under S/P = `stress_ratio` until `max_time` sqrt(m/P): sampled every
/// 0.5 sqrt(m/P) (a strain sample only every 0.5 of strain), a Flowing / Jammed window of 2.
json stress_scene(double stress_ratio, double max_time) {
  json scene = tiny_scene(5000);
  scene["control"] = {{"stress_ratio", stress_ratio}};
  scene["run"]["max_time"] = max_time;
  scene["run"]["sample_every_time"] = 0.5;
  scene["run"]["sample_every_strain"] = 0.5;
  scene["run"]["flow"] = {{"window", 2}};
  return scene;
}

// ---------------------------------------------------------------------------------------------
// A ZeroMQ-only client (the daemon and the request helpers: daemon_process.h)

/// A ZeroMQ-only client: a DEALER on the control socket that numbers its requests and checks
/// that each reply echoes the request's seq (a state/v1 reply carries its topic's seq instead).
class ZmqClient {
 public:
  struct Reply {
    json header, body;
    std::vector<zmq::message_t> frames;  // all of them, header and body included
    std::string type() const { return header.is_object() ? header.value("type", "") : ""; }
    /// The problem's code of an error/v1 reply, "" for any other.
    std::string code() const { return type() == "error/v1" ? body.value("code", "") : ""; }
  };

  ZmqClient(zmq::context_t& context, const std::string& endpoint)
      : dealer_(context, zmq::socket_type::dealer) {
    dealer_.set(zmq::sockopt::linger, 0);
    dealer_.connect(endpoint);
  }

  Reply request(const std::string& type, const json& body, const json& run = nullptr,
                const std::string& protocol = "shearcell/1.0") {
    const std::uint64_t seq = ++seq_;
    Reply reply;
    reply.frames = ask(dealer_, request_header(type, seq, run, protocol), body);
    EXPECT_GE(reply.frames.size(), 2u) << type << ": no reply";
    if (reply.frames.size() < 2) return reply;
    reply.header = frame_json(reply.frames[0]);
    reply.body = frame_json(reply.frames[1]);
    EXPECT_EQ(reply.header["protocol"], "shearcell/1.0");
    if (reply.type() != "state/v1") {
      EXPECT_EQ(reply.header["seq"], seq) << type;
    }
    if (reply.type() == "error/v1") {
      EXPECT_EQ(reply.body["instance"], type + "#" + std::to_string(seq));
    }
    return reply;
  }

  /// Polls get/v1 until `done` holds (or fails the test after `timeout`).
  json wait_for(const std::string& id, const std::function<bool(const json&)>& done,
                std::chrono::milliseconds timeout = 30s) {
    const auto deadline = Clock::now() + timeout;
    json run;
    while (Clock::now() < deadline) {
      const Reply r = request("get/v1", json::object(), id);
      if (r.type() == "run/v1") run = r.body;
      if (run.is_object() && done(run)) return run;
      std::this_thread::sleep_for(50ms);
    }
    ADD_FAILURE() << "timed out waiting on " << id << ": " << run.dump().substr(0, 800);
    return run;
  }

 private:
  zmq::socket_t dealer_;
  std::uint64_t seq_ = 0;
};

// ---------------------------------------------------------------------------------------------
// One daemon for the tests of the REST and ZeroMQ surface

class DaemonTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(scratch("shared"));
    daemon_ = new Daemon(*dir_, *dir_ / "data");
    daemon_->start();
  }
  static void TearDownTestSuite() {
    if (daemon_) {
      EXPECT_EQ(daemon_->terminate(), 0) << read_text(daemon_->log());
    }
    delete daemon_;
    daemon_ = nullptr;
    std::error_code ec;
    fs::remove_all(*dir_, ec);
    delete dir_;
  }
  void SetUp() override {
    ASSERT_NE(daemon_, nullptr);
    ASSERT_GT(daemon_->http_port(), 0);
  }
  static Daemon& daemon() { return *daemon_; }
  static httplib::Client http() { return daemon_->client(); }

 private:
  static inline fs::path* dir_ = nullptr;
  static inline Daemon* daemon_ = nullptr;
};

TEST_F(DaemonTest, SubmittedRunSucceedsAndServesItsData) {
  httplib::Client c = http();
  const auto r = c.Post("/v1/runs", json{{"scene", tiny_scene()}}.dump(), "application/json");
  ASSERT_TRUE(r && r->status == 201) << describe(r);
  const json created = body_of(r);
  const std::string id = created["metadata"]["id"];
  EXPECT_EQ(r->get_header_value("Location"), "/v1/runs/" + id);
  EXPECT_EQ(r->get_header_value("ETag"), "\"1\"");
  EXPECT_EQ(created["format"], "shearcell/run/v1");
  EXPECT_EQ(created["spec"]["scene"]["grains"]["count"], 100);

  const json done = wait_state(c, id, "SUCCEEDED");
  EXPECT_GE(done["status"]["strain"].get<double>(), 0.5);
  EXPECT_FALSE(done["status"]["observables"].is_null());

  // Observables as CSV: the header of ObservablesPage's columns, then the shear samples.
  const auto csv = c.Get(("/v1/runs/" + id + "/observables?format=csv").c_str());
  ASSERT_TRUE(csv && csv->status == 200) << describe(csv);
  std::istringstream lines(csv->body);
  std::string header, line;
  std::getline(lines, header);
  EXPECT_EQ(header,
            "step,time,strain,height,kinetic_energy,solid_fraction,friction,inertial_number,coordination,"
            "wall_pressure,wall_shear_stress,steady,wall_velocity,stress_ratio,wall_inertial_number,"
            "flow");
  std::vector<std::uint64_t> steps;
  while (std::getline(lines, line)) steps.push_back(std::stoull(line.substr(0, line.find(','))));
  ASSERT_GE(steps.size(), 5u);  // a sample every 0.05 of strain up to 0.5
  for (std::size_t i = 1; i < steps.size(); ++i) EXPECT_GT(steps[i], steps[i - 1]);

  // As JSON columns, and from a later step on.
  const json page = body_of(c.Get(("/v1/runs/" + id + "/observables").c_str()));
  ASSERT_TRUE(page.is_object());
  EXPECT_EQ(page["run"], id);
  EXPECT_EQ(page["columns"]["step"].size(), steps.size());
  EXPECT_EQ(page["columns"]["strain"].size(), steps.size());
  EXPECT_EQ(page["next_since_step"], steps.back() + 1);
  const std::uint64_t middle = steps[steps.size() / 2];
  const json later = body_of(
      c.Get(("/v1/runs/" + id + "/observables?since_step=" + std::to_string(middle)).c_str()));
  ASSERT_FALSE(later["columns"]["step"].empty());
  EXPECT_EQ(later["columns"]["step"][0], middle);
  EXPECT_EQ(later["columns"]["step"].size(), steps.size() - steps.size() / 2);
  expect_problem(c.Get(("/v1/runs/" + id + "/observables?since_step=x").c_str()), 400,
                 "INVALID_ARGUMENT", "since_step");

  // The profiles, as a profile/v1 body.
  const auto profile = c.Get(("/v1/runs/" + id + "/profiles/latest").c_str());
  ASSERT_TRUE(profile && profile->status == 200) << describe(profile);
  const json p = body_of(profile);
  EXPECT_FALSE(p["y"].empty());
  EXPECT_EQ(p["y"].size(), p["friction"].size());

  // The grains, as JSON columns and as raw little-endian frames.
  const json snap = body_of(c.Get(("/v1/runs/" + id + "/snapshot").c_str()));
  ASSERT_TRUE(snap.is_object());
  EXPECT_EQ(snap["body"]["count"], 100);
  EXPECT_EQ(snap["columns"]["x"].size(), 100u);
  const auto raw =
      c.Get(("/v1/runs/" + id + "/snapshot").c_str(), {{"Accept", "application/octet-stream"}});
  ASSERT_TRUE(raw && raw->status == 200) << describe(raw);
  EXPECT_EQ(raw->get_header_value("Shearcell-Count"), "100");
  EXPECT_EQ(raw->get_header_value("Shearcell-Columns"), "x,y,vx,vy,omega,r");
  ASSERT_EQ(raw->body.size(), 6u * 100u * 8u);
  double first_x = 0;
  std::memcpy(&first_x, raw->body.data(), 8);
  EXPECT_DOUBLE_EQ(first_x, snap["columns"]["x"][0].get<double>());

  // The run's files, as the offline runner writes them: every one there once it has ended.
  const json files = body_of(c.Get(("/v1/runs/" + id + "/files").c_str()));
  ASSERT_EQ(files["files"].size(), 6u) << files.dump();
  for (const json& f : files["files"]) EXPECT_TRUE(f["available"].get<bool>()) << f.dump();
  const auto summary = c.Get(("/v1/runs/" + id + "/files/summary.json").c_str());
  ASSERT_TRUE(summary && summary->status == 200) << describe(summary);
  EXPECT_EQ(summary->get_header_value("Content-Type"), "application/json");
  const json s = json::parse(summary->body);
  EXPECT_EQ(s["schema"], "shearcell/summary/v4");
  EXPECT_EQ(s["status"], "completed");
  EXPECT_EQ(s["steps"], done["status"]["step"]);
  const auto series = c.Get(("/v1/runs/" + id + "/files/timeseries.csv").c_str());
  ASSERT_TRUE(series && series->status == 200) << describe(series);
  EXPECT_EQ(series->body.rfind("step,time[T],phase,", 0), 0u);
  EXPECT_NE(series->body.find(",compression,"), std::string::npos) << "preparation rows too";
  const auto vtk = c.Get(("/v1/runs/" + id + "/files/snapshot.vtk").c_str());
  ASSERT_TRUE(vtk && vtk->status == 200) << describe(vtk);
  EXPECT_EQ(vtk->body.rfind("# vtk DataFile Version 3.0\n", 0), 0u);
  EXPECT_NE(vtk->body.find("\nLINES "), std::string::npos) << "with the contacts";
  const auto vtu = c.Get(("/v1/runs/" + id + "/files/snapshot.vtu").c_str());
  ASSERT_TRUE(vtu && vtu->status == 200) << describe(vtu);
  EXPECT_EQ(vtu->get_header_value("Content-Type"), "application/xml");
  EXPECT_NE(vtu->body.find("<VTKFile type=\"UnstructuredGrid\""), std::string::npos);
  expect_problem(c.Get(("/v1/runs/" + id + "/files/run.json").c_str()), 400, "INVALID_ARGUMENT",
                 "snapshot.vtk");
  expect_problem(c.Get("/v1/runs/r-000000000000/files/summary.json"), 404, "NOT_FOUND",
                 "r-000000000000");

  // Its log, kept: from the start to the end.
  const json log = body_of(c.Get(("/v1/runs/" + id + "/logs").c_str()));
  ASSERT_GE(log["items"].size(), 2u) << log.dump();
  EXPECT_EQ(log["total"], log["items"].size());
  EXPECT_NE(log["items"].back()["message"].get<std::string>().find("finished"), std::string::npos);
  const json last = body_of(c.Get(("/v1/runs/" + id + "/logs?tail=1").c_str()));
  ASSERT_EQ(last["items"].size(), 1u);
  EXPECT_EQ(last["items"][0], log["items"].back());
  expect_problem(c.Get(("/v1/runs/" + id + "/logs?tail=-1").c_str()), 400, "INVALID_ARGUMENT",
                 "tail");
}

/// The values of obs/v1 `body` and of the observables page's row `k` agree: the same column
/// table made both (the page's rows may have been through timeseries.csv's 10 digits).
void expect_sample_is_page_row(const json& body, const json& columns, std::size_t k) {
  for (const auto& [key, value] : body.items()) {
    SCOPED_TRACE(key);
    ASSERT_TRUE(columns.contains(key));
    const json& cell = columns[key][k];
    if (value.is_number() && cell.is_number()) {
      EXPECT_NEAR(value.get<double>(), cell.get<double>(),
                  1e-9 * std::max(1.0, std::abs(value.get<double>())));
    } else {
      EXPECT_EQ(value, cell);
    }
  }
}

TEST_F(DaemonTest, StressControlledRunStreamsWallVelocityStressRatioAndFlow) {
  // S/P = 0.3 on the tiny loose packing (stress_scene): ends at max_time.
  json scene = stress_scene(0.3, 8);
  zmq::context_t context;
  zmq::socket_t sub(context, zmq::socket_type::sub);
  sub.set(zmq::sockopt::subscribe, "r/");
  sub.connect(daemon().zmq_endpoint("data"));
  std::this_thread::sleep_for(300ms);
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  const std::vector<SseEvent> events = read_events(daemon(), id, std::nullopt);
  const json done = wait_state(c, id, "SUCCEEDED");
  const auto published = receive(sub, 30s, [&](const std::vector<Published>& got) {
    for (const Published& p : got) {
      if (p.topic == "r/" + id + "/state/" && p.header["type"] == "state/v1" &&
          p.body["status"]["state"] == "SUCCEEDED")
        return true;
    }
    return false;
  });

  const json page = body_of(c.Get(("/v1/runs/" + id + "/observables").c_str()));
  const json& columns = page["columns"];
  const std::size_t n = columns["step"].size();
  ASSERT_GE(n, 10u);
  for (const char* key : {"wall_velocity", "stress_ratio", "wall_inertial_number", "flow"}) {
    ASSERT_EQ(columns[key].size(), n) << key;
  }
  // The page: the applied S/P, the wall's velocity, and the condition by the criterion.
  std::size_t time_samples = 0, known = 0;
  for (std::size_t k = 0; k < n; ++k) {
    SCOPED_TRACE(k);
    EXPECT_NEAR(columns["stress_ratio"][k].get<double>(), 0.3, 1e-12);
    EXPECT_TRUE(columns["wall_velocity"][k].is_number());
    const std::string flow = columns["flow"][k];
    const json& wall_inertial = columns["wall_inertial_number"][k];
    if (flow == "unknown") {
      EXPECT_TRUE(wall_inertial.is_null());
    } else {
      ++known;
      ASSERT_TRUE(wall_inertial.is_number());
      EXPECT_EQ(flow, wall_inertial.get<double>() < 1e-5 ? "jammed" : "flowing");
    }
    if (columns["friction"][k].is_null()) ++time_samples;
  }
  EXPECT_EQ(columns["flow"][0], "unknown");  // before one window of shear
  EXPECT_GT(known, n / 2);
  EXPECT_GT(time_samples, 0u) << "the time samples of stress control are on the page";
  // The summary's condition is the last sample's.
  const json summary =
      json::parse(c.Get(("/v1/runs/" + id + "/files/summary.json").c_str())->body);
  EXPECT_EQ(summary["flow"]["condition"], columns["flow"][n - 1]);
  const auto csv = c.Get(("/v1/runs/" + id + "/observables?format=csv").c_str());
  ASSERT_TRUE(csv && csv->status == 200) << describe(csv);
  EXPECT_NE(csv->body.find(",0.3,"), std::string::npos);

  // obs/v1 on ZeroMQ and on the event stream: every sample of the page, time samples too,
  // with the page's values.
  const auto row_of = [&](std::uint64_t step) {
    for (std::size_t k = 0; k < n; ++k)
      if (columns["step"][k] == step) return k;
    ADD_FAILURE() << "no page row at step " << step;
    return std::size_t{0};
  };
  std::size_t zmq_obs = 0;
  for (const Published& p : published) {
    if (p.topic != "r/" + id + "/obs/") continue;
    ++zmq_obs;
    const std::size_t k = row_of(p.header["step"]);
    EXPECT_NEAR(p.header["sim_time"].get<double>(), columns["time"][k].get<double>(), 1e-6);
    expect_sample_is_page_row(p.body, columns, k);
  }
  EXPECT_EQ(zmq_obs, n);
  std::size_t sse_obs = 0;
  for (const SseEvent& e : events) {
    if (e.event != "obs") continue;
    ++sse_obs;
    expect_sample_is_page_row(e.data["body"], columns, row_of(e.data["header"]["step"]));
  }
  EXPECT_EQ(sse_obs, n);
  EXPECT_EQ(done["status"]["state"], "SUCCEEDED");
}

// A live control change puts a running run on an S/P ramp (control.protocol): from the step
// it takes effect the applied S/P follows the ramp on a clock started there, the control
// history records it, and summary.json's protocol block reports it. Bad protocols are
// refused naming the key, over REST and ZeroMQ.
TEST_F(DaemonTest, ALiveControlChangeStartsAnSOverPRamp) {
  json scene = stress_scene(0.1, 16);
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  wait_shearing(c, id);
  const std::string path = "/v1/runs/" + id;
  expect_problem(c.Patch(path.c_str(), R"({"protocol": {"kind": "ramp", "rate": 5}})",
                         "application/merge-patch+json"),
                 400, "INVALID_ARGUMENT", "control.protocol.rate");
  expect_problem(c.Patch(path.c_str(),
                         R"({"protocol": {"kind": "ramp", "from": 0.1}, "inertial_number": 0.1})",
                         "application/merge-patch+json"),
                 400, "INVALID_ARGUMENT", "control.protocol and control.inertial_number");
  zmq::context_t context;
  ZmqClient zc(context, daemon().zmq_endpoint("control"));
  const auto refused =
      zc.request("patch/v1", {{"control", {{"protocol", {{"kind", "sweep"}}}}}}, id);
  EXPECT_EQ(refused.code(), "INVALID_ARGUMENT");
  EXPECT_NE(refused.body.dump().find("control.protocol.kind"), std::string::npos)
      << refused.body.dump();

  const json ramp = {{"kind", "ramp"}, {"from", 0.1}, {"to", 0.3}, {"rate", 0.05}, {"hold", 1.0}};
  const auto patched = c.Patch(path.c_str(), {{"If-Match", "\"1\""}}, json{{"protocol", ramp}}.dump(),
                               "application/merge-patch+json");
  ASSERT_TRUE(patched && patched->status == 200) << describe(patched);
  const json run = body_of(patched);
  EXPECT_EQ(run["metadata"]["generation"], 2);
  EXPECT_EQ(run["spec"]["control"]["protocol"], ramp);
  EXPECT_EQ(run["spec"]["control"]["stress_ratio"], 0.1);

  const json done = wait_state(c, id, "SUCCEEDED");
  EXPECT_EQ(done["status"]["observed_generation"], 2);
  const json summary = json::parse(c.Get((path + "/files/summary.json").c_str())->body);
  // The history: the scene's, then the change that started the ramp.
  const json& history = summary["control"]["history"];
  ASSERT_EQ(history.size(), 2u) << history.dump();
  const json& change = history[1];
  EXPECT_EQ(change["generation"], 2);
  EXPECT_EQ(change["control"]["protocol"], ramp);
  EXPECT_EQ(change["source"]["via"], "rest");
  EXPECT_EQ(summary["control"]["in_effect"]["protocol"], ramp);
  // The protocol block: its clock started at the change (P = 1: sqrt(m/P) = T).
  const double shear_start = summary["preparation"]["shear_start_time"];
  const double start = change["time"].get<double>() - shear_start;
  const json& p = summary["protocol"];
  ASSERT_TRUE(p.is_object()) << summary.dump();
  EXPECT_EQ(p["kind"], "ramp");
  EXPECT_EQ(p["from"], 0.1);
  EXPECT_EQ(p["to"], 0.3);
  EXPECT_TRUE(p["active"].get<bool>());
  EXPECT_NEAR(p["start_time"].get<double>(), start, 1e-9);
  EXPECT_NEAR(p["end_time"].get<double>(), start + 1.0 + 0.2 / 0.05, 1e-9);
  ASSERT_LT(start + 5.0, 16.0) << "the ramp ends before max_time";
  EXPECT_NEAR(p["stress_ratio"].get<double>(), 0.3, 1e-12);
  EXPECT_TRUE(p.contains("mu_start") && p.contains("mu_stop"));

  // The applied S/P at each sample: 0.1 up to the change, then the ramp on its clock.
  const json page = body_of(c.Get((path + "/observables").c_str()));
  const json& columns = page["columns"];
  const std::uint64_t change_step = change["step"];
  std::size_t before = 0, ramping = 0, after = 0;
  for (std::size_t k = 0; k < columns["step"].size(); ++k) {
    SCOPED_TRACE(k);
    const std::uint64_t step = columns["step"][k];
    const double ratio = columns["stress_ratio"][k];
    if (step <= change_step) {
      EXPECT_NEAR(ratio, 0.1, 1e-12);
      ++before;
      continue;
    }
    const double t = columns["time"][k].get<double>() - shear_start - start;  // since the change
    const double expected = t < 1.0 ? 0.1 : std::min(0.3, 0.1 + 0.05 * (t - 1.0));
    EXPECT_NEAR(ratio, expected, 1e-3) << "t = " << t;
    if (t > 1.0 && expected < 0.3) ++ramping;
    if (expected == 0.3) ++after;
  }
  EXPECT_GT(before, 0u);
  EXPECT_GE(ramping, 5u);
  EXPECT_GE(after, 2u);
}

// A merge patch that leaves control.protocol out keeps a live protocol on its clock (DAEMON.md,
// A live protocol): a pressure change mid-ramp neither restarts nor ends the ramp, and S/P at
// every sample after it still follows the ramp started by the earlier change.
TEST_F(DaemonTest, APressureOnlyPatchKeepsALiveRampOnItsClock) {
  json scene = stress_scene(0.1, 450);
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  wait_shearing(c, id);
  const std::string path = "/v1/runs/" + id;
  // A slow ramp (400 sqrt(m/P), a few seconds here), so that the pressure change lands on it.
  const json ramp = {{"kind", "ramp"}, {"from", 0.1}, {"to", 0.3}, {"rate", 0.0005}, {"hold", 0.5}};
  const auto started = c.Patch(path.c_str(), json{{"protocol", ramp}}.dump(),
                               "application/merge-patch+json");
  ASSERT_TRUE(started && started->status == 200) << describe(started);
  wait_for(c, id, [](const json& r) { return r["status"].value("observed_generation", 0) >= 2; });
  std::this_thread::sleep_for(400ms);
  const auto pressed = c.Patch(path.c_str(), R"({"pressure": 1.2})", "application/merge-patch+json");
  ASSERT_TRUE(pressed && pressed->status == 200) << describe(pressed);
  const json patched = body_of(pressed);
  EXPECT_EQ(patched["metadata"]["generation"], 3);
  EXPECT_EQ(patched["spec"]["control"]["protocol"], ramp) << "the patch keeps the protocol";
  EXPECT_EQ(patched["spec"]["control"]["pressure"], 1.2);

  wait_state(c, id, "SUCCEEDED");
  const json summary = json::parse(c.Get((path + "/files/summary.json").c_str())->body);
  const json& history = summary["control"]["history"];
  ASSERT_EQ(history.size(), 3u) << history.dump();
  EXPECT_EQ(history[2]["control"]["protocol"], ramp);
  EXPECT_EQ(history[2]["control"]["pressure"], 1.2);
  const double shear_start = summary["preparation"]["shear_start_time"];
  const double start = history[1]["time"].get<double>() - shear_start;  // the ramp's clock
  const std::uint64_t ramp_step = history[1]["step"], pressure_step = history[2]["step"];
  // The protocol block still reports the ramp started at generation 2, not at 3.
  EXPECT_NEAR(summary["protocol"]["start_time"].get<double>(), start, 1e-9);
  EXPECT_TRUE(summary["protocol"]["active"].get<bool>());

  const json page = body_of(c.Get((path + "/observables").c_str()));
  const json& columns = page["columns"];
  std::size_t ramping_before = 0, ramping_after = 0;
  for (std::size_t k = 0; k < columns["step"].size(); ++k) {
    const std::uint64_t step = columns["step"][k];
    if (step <= ramp_step) continue;
    SCOPED_TRACE(k);
    // Since the ramp's change, in sqrt(m/P) of the scene's pressure (1: T), whatever P now is.
    const double t = columns["time"][k].get<double>() - shear_start - start;
    const double expected = t < 0.5 ? 0.1 : std::min(0.3, 0.1 + 0.0005 * (t - 0.5));
    EXPECT_NEAR(columns["stress_ratio"][k].get<double>(), expected, 1e-3) << "t = " << t;
    if (expected > 0.1 && expected < 0.3) ++(step <= pressure_step ? ramping_before : ramping_after);
  }
  EXPECT_GE(ramping_before, 3u);
  EXPECT_GE(ramping_after, 10u) << "the pressure change came after the ramp's end";
}

// A stress-controlled run whose wall passes run.flow.runaway_inertial_number fails, its
// status.error naming the key, its value and the S/P (the runaway, not the blow-up guard's
// time step).
TEST_F(DaemonTest, AWallPastTheRunawayCapFailsTheRunNamingTheKey) {
  json scene = stress_scene(0.5, 200);
  scene["run"]["flow"]["runaway_inertial_number"] = 0.002;
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  const json failed = wait_state(c, id, "FAILED");
  const std::string error = failed["status"].value("error", "");
  EXPECT_NE(error.find("run.flow.runaway_inertial_number = 0.002"), std::string::npos)
      << failed["status"].dump();
  EXPECT_NE(error.find("S/P = 0.5"), std::string::npos) << error;
  EXPECT_NE(error.find("runs away under stress control"), std::string::npos) << error;
  EXPECT_EQ(failed["spec"]["scene"]["run"]["flow"]["runaway_inertial_number"], 0.002);
}

TEST_F(DaemonTest, SubmitWithAKnownRequestIdReturnsThatRun) {
  httplib::Client c = http();
  const json body = {{"scene", tiny_scene()}, {"request_id", "idem-" + std::to_string(::getpid())}};
  const json first = submit(c, body, 201);
  const auto again = c.Post("/v1/runs", body.dump(), "application/json");
  ASSERT_TRUE(again && again->status == 200) << describe(again);
  EXPECT_EQ(body_of(again)["metadata"]["id"], first["metadata"]["id"]);
  EXPECT_EQ(again->get_header_value("Location"),
            "/v1/runs/" + first["metadata"]["id"].get<std::string>());

  // The Idempotency-Key header does the same for a bare scene.
  const std::string key = "key-" + std::to_string(::getpid());
  const auto a =
      c.Post("/v1/runs", {{"Idempotency-Key", key}}, tiny_scene().dump(), "application/json");
  const auto b =
      c.Post("/v1/runs", {{"Idempotency-Key", key}}, tiny_scene().dump(), "application/json");
  ASSERT_TRUE(a && a->status == 201) << describe(a);
  ASSERT_TRUE(b && b->status == 200) << describe(b);
  EXPECT_EQ(body_of(a)["metadata"]["id"], body_of(b)["metadata"]["id"]);
  EXPECT_EQ(body_of(a)["metadata"]["request_id"], key);
}

TEST_F(DaemonTest, ListFiltersByStateAndLabelsAndPages) {
  httplib::Client c = http();
  const std::string suite = "suite-" + std::to_string(::getpid());
  std::vector<std::string> ids;
  for (const char* k : {"a", "a", "b"}) {
    ids.push_back(submit(
        c, {{"scene", tiny_scene()}, {"labels", {{"suite", suite}, {"k", k}}}})["metadata"]["id"]);
  }
  for (const std::string& id : ids) wait_state(c, id, "SUCCEEDED");

  const auto list = [&](const std::string& query) {
    const auto r = c.Get(("/v1/runs?" + query).c_str());
    EXPECT_TRUE(r && r->status == 200) << query << ": " << describe(r);
    return body_of(r);
  };
  const auto ids_of = [](const json& page) {
    std::vector<std::string> out;
    for (const json& run : page["runs"]) out.push_back(run["metadata"]["id"]);
    return out;
  };
  EXPECT_EQ(ids_of(list("label_selector=suite%3D" + suite)), ids);  // creation order
  EXPECT_EQ(ids_of(list("label_selector=suite=" + suite + ",k=b")),
            std::vector<std::string>{ids[2]});
  EXPECT_EQ(ids_of(list("label=k%3Da,suite%3D" + suite)),
            (std::vector<std::string>{ids[0], ids[1]}));
  EXPECT_EQ(ids_of(list("state=SUCCEEDED&label_selector=suite%3D" + suite)), ids);
  EXPECT_TRUE(ids_of(list("state=running&label_selector=suite%3D" + suite)).empty());

  const json page1 = list("limit=2&label_selector=suite%3D" + suite);
  EXPECT_EQ(ids_of(page1), (std::vector<std::string>{ids[0], ids[1]}));
  const std::string token = page1["next_page_token"];
  ASSERT_FALSE(token.empty());
  const json page2 = list("limit=2&label_selector=suite%3D" + suite +
                          "&page_token=" + httplib::detail::encode_query_param(token));
  EXPECT_EQ(ids_of(page2), std::vector<std::string>{ids[2]});
  EXPECT_EQ(page2["next_page_token"], "");

  expect_problem(c.Get("/v1/runs?state=DONE"), 400, "INVALID_ARGUMENT", "state");
  expect_problem(c.Get("/v1/runs?limit=0"), 400, "INVALID_ARGUMENT", "limit");
  expect_problem(c.Get("/v1/runs?label_selector=Bad%3Dx"), 400, "INVALID_ARGUMENT");
  expect_problem(c.Get("/v1/runs?page_token=garbage"), 400, "INVALID_ARGUMENT");
}

TEST_F(DaemonTest, PatchChecksIfMatchAndTheStreamAnnouncesTheStep) {
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", long_scene()}})["metadata"]["id"];
  wait_shearing(c, id);

  zmq::context_t context;
  zmq::socket_t sub(context, zmq::socket_type::sub);
  sub.set(zmq::sockopt::subscribe, "r/" + id + "/state/");
  sub.connect(daemon().zmq_endpoint("data"));
  std::this_thread::sleep_for(300ms);  // the subscription reaches the publisher

  const auto stale = c.Patch(("/v1/runs/" + id).c_str(), {{"If-Match", "\"7\""}},
                             R"({"pressure": 1.5})", "application/merge-patch+json");
  expect_problem(stale, 412, "PRECONDITION_FAILED");
  expect_problem(
      c.Patch(("/v1/runs/" + id).c_str(), R"({"pressure": -1})", "application/merge-patch+json"),
      400, "INVALID_ARGUMENT", "control.pressure");

  const auto patched = c.Patch(("/v1/runs/" + id).c_str(), {{"If-Match", "\"1\""}},
                               R"({"pressure": 1.5})", "application/merge-patch+json");
  ASSERT_TRUE(patched && patched->status == 200) << describe(patched);
  EXPECT_EQ(patched->get_header_value("ETag"), "\"2\"");
  const json run = body_of(patched);
  EXPECT_EQ(run["metadata"]["generation"], 2);
  EXPECT_EQ(run["spec"]["control"]["pressure"], 1.5);

  // The worker applies it between two steps and says at which one, on the state topic.
  const auto got = receive(sub, 15s, [](const std::vector<Published>& m) {
    for (const Published& p : m) {
      if (p.header["type"] == "control/v1" && p.body["generation"] == 2) return true;
    }
    return false;
  });
  std::optional<Published> control;
  for (const Published& p : got) {
    if (p.header["type"] == "control/v1" && p.body["generation"] == 2) control = p;
  }
  ASSERT_TRUE(control) << "no control/v1 of generation 2 in " << got.size() << " messages";
  EXPECT_EQ(control->topic, "r/" + id + "/state/");
  EXPECT_GT(control->body["step"].get<std::uint64_t>(), 0u);
  EXPECT_EQ(control->header["step"], control->body["step"]);
  EXPECT_EQ(control->body["control"]["pressure"], 1.5);
  const json seen =
      wait_for(c, id, [](const json& r) { return r["status"]["observed_generation"] == 2; });
  EXPECT_EQ(get_run(c, id)["metadata"]["generation"], 2);
  (void)seen;

  const auto cancelled = c.Post(("/v1/runs/" + id + ":cancel").c_str());
  ASSERT_TRUE(cancelled && cancelled->status == 200) << describe(cancelled);
}

TEST_F(DaemonTest, PauseResumeCancelDeleteFollowTheStateTable) {
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", long_scene()}})["metadata"]["id"];
  const std::string path = "/v1/runs/" + id;
  wait_shearing(c, id);

  const auto post = [&](const std::string& action) {
    return c.Post((path + ":" + action).c_str());
  };
  auto r = post("pause");
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  EXPECT_EQ(state_of(body_of(r)), "PAUSED");
  EXPECT_TRUE(fs::exists(daemon().data_root() / "runs" / id / "checkpoint.bin"));
  r = post("pause");  // already paused: no change
  ASSERT_TRUE(r && r->status == 200) << describe(r);

  r = post("resume");
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  EXPECT_TRUE(state_of(body_of(r)) == "PENDING" || state_of(body_of(r)) == "RUNNING");
  wait_state(c, id, "RUNNING");

  r = post("cancel");
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  EXPECT_EQ(state_of(body_of(r)), "CANCELLED");
  r = post("cancel");  // again: no change
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  expect_problem(post("pause"), 409, "CONFLICT");
  expect_problem(post("resume"), 409, "CONFLICT");
  expect_problem(c.Patch(path.c_str(), R"({"pressure": 2})", "application/merge-patch+json"), 409,
                 "CONFLICT");
  expect_problem(post("explode"), 404, "NOT_FOUND");

  r = c.Delete(path.c_str());
  ASSERT_TRUE(r && r->status == 204) << describe(r);
  expect_problem(c.Get(path.c_str()), 404, "NOT_FOUND");
  expect_problem(c.Delete(path.c_str()), 404, "NOT_FOUND");
  EXPECT_FALSE(fs::exists(daemon().data_root() / "runs" / id));
}

TEST_F(DaemonTest, PendingRunsPauseAndLiveRunsAreCancelledWhenDeleted) {
  httplib::Client c = http();
  // Both workers busy with two long runs, so that a third one waits PENDING.
  const std::string a = submit(c, {{"scene", long_scene()}})["metadata"]["id"];
  const std::string b = submit(c, {{"scene", long_scene()}})["metadata"]["id"];
  wait_state(c, a, "RUNNING");
  wait_state(c, b, "RUNNING");
  const std::string queued = submit(c, {{"scene", long_scene()}})["metadata"]["id"];
  EXPECT_EQ(state_of(get_run(c, queued)), "PENDING");

  // Pause of a PENDING run: PAUSED without ever having run; resume queues it again.
  auto r = c.Post(("/v1/runs/" + queued + ":pause").c_str());
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  const json paused = body_of(r);
  EXPECT_EQ(state_of(paused), "PAUSED");
  EXPECT_EQ(paused["status"]["step"], 0);
  EXPECT_FALSE(paused["status"].contains("start_time"));
  r = c.Post(("/v1/runs/" + queued + ":resume").c_str());
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  EXPECT_EQ(state_of(body_of(r)), "PENDING");  // both workers are still busy

  // DELETE of a RUNNING run cancels it, then deletes it: its worker takes the queued run.
  r = c.Delete(("/v1/runs/" + a).c_str());
  ASSERT_TRUE(r && r->status == 204) << describe(r);
  expect_problem(c.Get(("/v1/runs/" + a).c_str()), 404, "NOT_FOUND");
  EXPECT_FALSE(fs::exists(daemon().data_root() / "runs" / a));
  wait_state(c, queued, "RUNNING");

  // A PAUSED one and a RUNNING one the same way.
  r = c.Post(("/v1/runs/" + b + ":pause").c_str());
  ASSERT_TRUE(r && r->status == 200) << describe(r);
  EXPECT_EQ(state_of(body_of(r)), "PAUSED");
  for (const std::string& id : {b, queued}) {
    r = c.Delete(("/v1/runs/" + id).c_str());
    ASSERT_TRUE(r && r->status == 204) << describe(r);
    expect_problem(c.Get(("/v1/runs/" + id).c_str()), 404, "NOT_FOUND");
  }
}

TEST_F(DaemonTest, ZmqOnlyClientDrivesARunFromSubmitToDelete) {
  zmq::context_t context;
  ZmqClient zc(context, daemon().zmq_endpoint("control"));

  auto reply = zc.request("hello/v1", hello_body());
  ASSERT_EQ(reply.type(), "hello_reply/v1");
  EXPECT_EQ(reply.body["protocol"], "shearcell/1.0");
  EXPECT_EQ(reply.body["formats"]["run"], "shearcell/run/v1");
  EXPECT_EQ(reply.body["formats"]["submit_reply"], "submit_reply/v1");
  const std::string data_endpoint = reply.body["endpoints"]["data"];
  reply = zc.request("version/v1", hello_body());
  EXPECT_EQ(reply.type(), "hello_reply/v1");

  // Submit: created, then the same run again for the same request id.
  const std::string suite = "zmq-" + std::to_string(::getpid());
  const json create = {
      {"scene", long_scene()}, {"labels", {{"suite", suite}}}, {"request_id", "req-" + suite}};
  reply = zc.request("submit/v1", create);
  ASSERT_EQ(reply.type(), "submit_reply/v1") << reply.body.dump();
  EXPECT_EQ(reply.body["created"], true);
  const std::string id = reply.body["run"]["metadata"]["id"];
  EXPECT_EQ(reply.header["run"], id);
  EXPECT_EQ(reply.body["run"]["format"], "shearcell/run/v1");
  EXPECT_EQ(reply.body["run"]["spec"]["scene"]["grains"]["count"], 100);
  EXPECT_EQ(reply.body["run"]["metadata"]["labels"]["suite"], suite);
  reply = zc.request("submit/v1", create);
  ASSERT_EQ(reply.type(), "submit_reply/v1");
  EXPECT_EQ(reply.body["created"], false);
  EXPECT_EQ(reply.body["run"]["metadata"]["id"], id);

  // Follow it on the data socket from now on.
  zmq::socket_t sub(context, zmq::socket_type::sub);
  sub.set(zmq::sockopt::subscribe, "r/" + id + "/");
  sub.connect(data_endpoint);

  // List it by its label, and get it.
  reply = zc.request("list/v1", {{"label_selector", "suite=" + suite}});
  ASSERT_EQ(reply.type(), "list_reply/v1") << reply.body.dump();
  EXPECT_TRUE(reply.header["run"].is_null());
  ASSERT_EQ(reply.body["runs"].size(), 1u);
  EXPECT_EQ(reply.body["runs"][0]["metadata"]["id"], id);
  EXPECT_EQ(reply.body["next_page_token"], "");
  reply = zc.request("list/v1", {{"label_selector", "suite=" + suite},
                                 {"state", "succeeded"},
                                 {"limit", 5},
                                 {"page_token", nullptr}});
  ASSERT_EQ(reply.type(), "list_reply/v1") << reply.body.dump();
  EXPECT_TRUE(reply.body["runs"].empty());
  reply = zc.request("get/v1", json::object(), id);
  ASSERT_EQ(reply.type(), "run/v1") << reply.body.dump();
  EXPECT_EQ(reply.body["metadata"]["id"], id);
  EXPECT_EQ(reply.header["generation"], reply.body["metadata"]["generation"]);
  zc.wait_for(id, [](const json& r) {
    return r["status"]["state"] == "RUNNING" && r["status"]["phase"] == "shear";
  });

  // Patch it: a stale generation is refused, the right one accepted and announced.
  reply = zc.request("patch/v1", {{"control", {{"pressure", 1.5}}}, {"if_generation", 7}}, id);
  EXPECT_EQ(reply.code(), "PRECONDITION_FAILED");
  reply = zc.request("patch/v1", {{"control", {{"pressure", 1.5}}}, {"if_generation", 1}}, id);
  ASSERT_EQ(reply.type(), "state/v1") << reply.body.dump();
  EXPECT_EQ(reply.header["generation"], 2);
  EXPECT_EQ(reply.body["control"]["pressure"], 1.5);

  // obs/v1 on the data socket, the setpoint change in order on the state topic, a profile.
  std::vector<std::uint64_t> obs_steps;
  bool control_seen = false, profile_seen = false;
  receive(sub, 30s, [&](const std::vector<Published>& got) {
    obs_steps.clear();
    control_seen = profile_seen = false;
    for (const Published& p : got) {
      EXPECT_EQ(p.header["run"], id);
      if (p.topic == "r/" + id + "/obs/") obs_steps.push_back(p.header["step"]);
      if (p.header["type"] == "control/v1" && p.body["generation"] == 2) control_seen = true;
      if (p.header["type"] == "profile/v1") profile_seen = true;
    }
    return obs_steps.size() >= 3 && control_seen && profile_seen;
  });
  ASSERT_GE(obs_steps.size(), 3u);
  EXPECT_TRUE(control_seen);
  EXPECT_TRUE(profile_seen);

  // The samples seen live are in observables/v1, REST's column document.
  reply = zc.request("observables/v1", {{"since_step", 0}}, id);
  ASSERT_EQ(reply.type(), "observables_reply/v1") << reply.body.dump();
  EXPECT_EQ(reply.body["run"], id);
  EXPECT_EQ(reply.body["since_step"], 0);
  const json& steps = reply.body["columns"]["step"];
  for (const std::uint64_t step : obs_steps) {
    EXPECT_NE(std::find(steps.begin(), steps.end(), json(step)), steps.end()) << step;
  }
  for (const auto& [name, column] : reply.body["columns"].items()) {
    EXPECT_EQ(column.size(), steps.size()) << name;
  }
  EXPECT_EQ(reply.body["next_since_step"], steps.back().get<std::uint64_t>() + 1);
  reply = zc.request("observables/v1", {{"since_step", obs_steps[1]}, {"limit", 1}}, id);
  ASSERT_EQ(reply.type(), "observables_reply/v1") << reply.body.dump();
  ASSERT_EQ(reply.body["columns"]["step"].size(), 1u);
  EXPECT_EQ(reply.body["columns"]["step"][0], obs_steps[1]);
  EXPECT_EQ(reply.body["next_since_step"], obs_steps[1] + 1);

  reply = zc.request("profile/v1", json::object(), id);
  ASSERT_EQ(reply.type(), "profile/v1") << reply.body.dump();
  EXPECT_FALSE(reply.body["y"].empty());
  EXPECT_EQ(reply.body["y"].size(), reply.body["friction"].size());

  // The grains, on the control socket too.
  reply = zc.request("get_snapshot/v1", json::object(), id);
  ASSERT_EQ(reply.type(), "snapshot/v1") << reply.body.dump();
  EXPECT_EQ(reply.body["count"], 100);
  ASSERT_EQ(reply.frames.size(), 8u);
  EXPECT_EQ(reply.frames[2].size(), 100u * 8u);

  // Its files while it runs: the series so far and the grains now; no summary yet.
  reply = zc.request("list_files/v1", json::object(), id);
  ASSERT_EQ(reply.type(), "files_reply/v1") << reply.body.dump();
  std::map<std::string, bool> available;
  for (const json& f : reply.body["files"]) available[f["name"]] = f["available"];
  EXPECT_TRUE(available["timeseries.csv"]);
  EXPECT_TRUE(available["snapshot.vtk"]);
  EXPECT_FALSE(available["summary.json"]);
  reply = zc.request("get_file/v1", {{"name", "timeseries.csv"}}, id);
  ASSERT_EQ(reply.type(), "file/v1") << reply.body.dump();
  ASSERT_EQ(reply.frames.size(), 3u);
  EXPECT_EQ(reply.frames[2].size(), reply.body["bytes"].get<std::size_t>());
  EXPECT_EQ(reply.frames[2].to_string().rfind("step,time[T],phase,", 0), 0u);
  reply = zc.request("get_file/v1", {{"name", "snapshot.vtk"}}, id);
  ASSERT_EQ(reply.type(), "file/v1") << reply.body.dump();
  EXPECT_EQ(reply.body["media_type"], "text/plain; charset=utf-8");
  const std::string vtk = reply.frames[2].to_string();
  const std::size_t points = vtk.find("\nPOINTS ");
  ASSERT_NE(points, std::string::npos);
  EXPECT_GT(std::stoi(vtk.substr(points + 8)), 100) << "the wall grains as well";
  reply = zc.request("get_file/v1", {{"name", "summary.json"}}, id);
  EXPECT_EQ(reply.code(), "NOT_FOUND");
  EXPECT_NE(reply.body.dump().find("written when the run ends"), std::string::npos);
  EXPECT_EQ(zc.request("get_file/v1", json::object(), id).code(), "INVALID_ARGUMENT");
  EXPECT_EQ(zc.request("get_file/v1", {{"name", "../run.json"}}, id).code(), "INVALID_ARGUMENT");
  reply = zc.request("get_logs/v1", json::object(), id);
  ASSERT_EQ(reply.type(), "logs_reply/v1") << reply.body.dump();
  ASSERT_FALSE(reply.body["items"].empty());
  EXPECT_EQ(reply.body["items"][0]["source"], "worker");

  // Delete it while it runs: cancelled first, then gone.
  reply = zc.request("delete/v1", json::object(), id);
  ASSERT_EQ(reply.type(), "delete_reply/v1") << reply.body.dump();
  EXPECT_EQ(reply.body["run"], id);
  EXPECT_EQ(reply.body["cancelled"], true);
  EXPECT_EQ(reply.header["run"], id);
  EXPECT_EQ(zc.request("get/v1", json::object(), id).code(), "NOT_FOUND");
  EXPECT_EQ(zc.request("delete/v1", json::object(), id).code(), "NOT_FOUND");
  reply = zc.request("list/v1", {{"label_selector", "suite=" + suite}});
  ASSERT_EQ(reply.type(), "list_reply/v1");
  EXPECT_TRUE(reply.body["runs"].empty());
  EXPECT_FALSE(fs::exists(daemon().data_root() / "runs" / id));
}

TEST_F(DaemonTest, ZmqRunRequestsRefuseWithTheRestCodes) {
  zmq::context_t context;
  ZmqClient zc(context, daemon().zmq_endpoint("control"));
  const std::string nobody = "r-000000000000";

  // Not found, for every request about a run.
  for (const char* type : {"get/v1", "delete/v1", "observables/v1", "profile/v1", "get_snapshot/v1",
                           "pause/v1", "resume/v1", "cancel/v1"}) {
    const auto reply = zc.request(type, json::object(), nobody);
    EXPECT_EQ(reply.code(), "NOT_FOUND") << type << ": " << reply.body.dump();
    EXPECT_EQ(reply.body["status"], 404);
  }
  EXPECT_EQ(zc.request("get/v1", json::object()).code(), "INVALID_ARGUMENT");  // header.run

  // Another major version of the protocol, on any request.
  auto reply = zc.request("list/v1", json::object(), nullptr, "shearcell/2.0");
  EXPECT_EQ(reply.code(), "UNSUPPORTED_VERSION");
  EXPECT_EQ(reply.body["status"], 400);
  reply = zc.request("submit/v1", {{"scene", tiny_scene()}}, nullptr, "shearcell/3.1");
  EXPECT_EQ(reply.code(), "UNSUPPORTED_VERSION");

  // A bad scene names its key, wrapped or bare; a scene over the daemon's limit is too large.
  json bad = tiny_scene();
  bad["grains"]["count"] = -5;
  reply = zc.request("submit/v1", {{"scene", bad}});
  EXPECT_EQ(reply.code(), "INVALID_ARGUMENT");
  EXPECT_EQ(reply.body["detail"].get<std::string>().rfind("scene.grains.count", 0), 0u)
      << reply.body.dump();
  reply = zc.request("submit/v1", {{"material", {{"frction", 0.4}}}});
  EXPECT_EQ(reply.code(), "INVALID_ARGUMENT");
  EXPECT_NE(reply.body["detail"].get<std::string>().find("material.frction"), std::string::npos)
      << reply.body.dump();
  bad = tiny_scene();
  bad["grains"]["count"] = 10000000;
  reply = zc.request("submit/v1", bad);
  EXPECT_EQ(reply.code(), "PAYLOAD_TOO_LARGE") << reply.body.dump();
  reply = zc.request("submit/v1", {{"scene", tiny_scene()}}, "r-0123456789ab");
  EXPECT_EQ(reply.code(), "INVALID_ARGUMENT");  // the daemon gives the id

  // List parameters, named.
  for (const auto& [body, key] :
       std::vector<std::pair<json, std::string>>{{{{"state", "DONE"}}, "state"},
                                                 {{{"limit", 0}}, "limit"},
                                                 {{{"limit", -1}}, "limit"},
                                                 {{{"label_selector", "Bad=x"}}, "label_selector"},
                                                 {{{"page_token", "garbage"}}, ""},
                                                 {{{"bogus", 1}}, "bogus"}}) {
    reply = zc.request("list/v1", body);
    EXPECT_EQ(reply.code(), "INVALID_ARGUMENT") << body.dump();
    EXPECT_EQ(reply.body["detail"].get<std::string>().rfind(key, 0), 0u) << reply.body.dump();
  }
}

TEST_F(DaemonTest, ErrorsAreProblemDocuments) {
  httplib::Client c = http();
  expect_problem(c.Get("/v1/runs/r-000000000000"), 404, "NOT_FOUND", "r-000000000000");
  expect_problem(c.Get("/v1/runs/r-000000000000/observables"), 404, "NOT_FOUND");
  expect_problem(c.Post("/v1/runs/r-000000000000:pause"), 404, "NOT_FOUND");
  expect_problem(c.Get("/v1/runs/..%2F..%2Fetc/snapshot"), 404, "NOT_FOUND");
  expect_problem(c.Get("/v2/nothing"), 404, "NOT_FOUND");

  json bad = tiny_scene();
  bad["grains"]["count"] = -5;
  expect_problem(c.Post("/v1/runs", json{{"scene", bad}}.dump(), "application/json"), 400,
                 "INVALID_ARGUMENT", "scene.grains.count");
  expect_problem(
      c.Post("/v1/runs", json{{"material", {{"frction", 0.4}}}}.dump(), "application/json"), 400,
      "INVALID_ARGUMENT", "material.frction");
  expect_problem(c.Post("/v1/runs", R"({"scene": {"grains": )", "application/json"), 400,
                 "INVALID_ARGUMENT", "byte");
  bad = tiny_scene();
  bad["grains"]["count"] = 10000000;
  expect_problem(c.Post("/v1/runs", bad.dump(), "application/json"), 413, "PAYLOAD_TOO_LARGE",
                 "grains.count");

  std::string huge = R"({"scene": {}, "labels": {"pad": ")" + std::string(2 << 20, 'x') + "\"}}";
  expect_problem(c.Post("/v1/runs", huge, "application/json"), 413, "PAYLOAD_TOO_LARGE");
  // The connection is still good for the next request.
  const auto ok = c.Get("/livez");
  ASSERT_TRUE(ok && ok->status == 200) << describe(ok);
}

TEST_F(DaemonTest, ServiceRoutes) {
  httplib::Client c = http();
  const json info = body_of(c.Get("/v1"));
  EXPECT_EQ(info["service"], "shearcelld");
  EXPECT_EQ(info["api"], "v1");
  EXPECT_EQ(info["protocols"], json::array({"shearcell/1.0"}));
  EXPECT_EQ(info["formats"]["run"], "shearcell/run/v1");
  EXPECT_EQ(info["zmq"]["control"], daemon().zmq_endpoint("control"));

  const json openapi = body_of(c.Get("/v1/openapi.json"));
  EXPECT_EQ(openapi["openapi"], "3.1.0");
  EXPECT_TRUE(openapi["paths"].contains("/v1/runs/{id}/events"));

  const auto live = c.Get("/livez");
  ASSERT_TRUE(live && live->status == 200);
  EXPECT_EQ(live->body, "ok\n");
  const auto ready = c.Get("/readyz");
  ASSERT_TRUE(ready && ready->status == 200);

  // A request is counted by httplib's logger, after its response went out: the count of
  // GET /v1 may come a moment after the client has its answer.
  const std::string counted = "shearcell_http_requests_total{code=\"200\",route=\"GET /v1\"} ";
  httplib::Result metrics = c.Get("/metrics");
  for (const auto deadline = Clock::now() + 10s;
       metrics && metrics->body.find(counted) == std::string::npos && Clock::now() < deadline;
       metrics = c.Get("/metrics"))
    std::this_thread::sleep_for(20ms);
  ASSERT_TRUE(metrics && metrics->status == 200) << describe(metrics);
  EXPECT_NE(metrics->get_header_value("Content-Type").find("text/plain"), std::string::npos);
  for (const char* line :
       {"shearcell_runs{state=\"RUNNING\"} ", "shearcell_queue_length ",
        "shearcell_events_dropped_total{consumer=\"sse\"} ", "# TYPE shearcell_run_strain gauge",
        "shearcell_http_requests_total{code=\"200\",route=\"GET /v1\"} "}) {
    EXPECT_NE(metrics->body.find(line), std::string::npos) << line << "\n" << metrics->body;
  }
}

TEST_F(DaemonTest, EventsArriveInOrderAndReplayAfterLastEventId) {
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", tiny_scene()}})["metadata"]["id"];
  // From the start: the current state first, then everything until the run is done, when
  // the server ends the stream.
  const std::vector<SseEvent> all = read_events(daemon(), id, std::nullopt);
  ASSERT_GE(all.size(), 5u);
  EXPECT_EQ(all.front().event, "state");
  std::uint64_t previous = 0;
  std::size_t obs = 0;
  for (std::size_t i = 0; i < all.size(); ++i) {
    const SseEvent& e = all[i];
    if (i == 0 && !e.id) continue;  // the state before the run's first event has no id
    ASSERT_TRUE(e.id) << e.event;
    EXPECT_GT(*e.id, previous);
    previous = *e.id;
    EXPECT_TRUE(e.data.contains("header") && e.data.contains("body")) << e.data.dump();
    EXPECT_EQ(e.data["header"]["protocol"], "shearcell/1.0");
    EXPECT_EQ(e.data["header"]["run"], id);
    EXPECT_EQ(e.data["header"]["type"], e.event + "/v1");
    if (e.event == "obs") ++obs;
  }
  EXPECT_GE(obs, 5u);
  std::string last_state;  // the stream ends once the run is done
  for (const SseEvent& e : all) {
    if (e.event == "state") last_state = e.data["body"]["status"]["state"];
  }
  EXPECT_EQ(last_state, "SUCCEEDED");

  // Reconnecting after the middle one replays only the later ones, all of them.
  const std::uint64_t middle = *all[all.size() / 2].id;
  const std::vector<SseEvent> rest = read_events(daemon(), id, middle);
  ASSERT_FALSE(rest.empty());
  EXPECT_EQ(*rest.front().id, middle + 1);
  std::size_t later = 0;
  for (const SseEvent& e : all) later += e.id && *e.id > middle ? 1 : 0;
  EXPECT_EQ(rest.size(), later);
  for (const SseEvent& e : rest) {
    ASSERT_TRUE(e.id);
    EXPECT_GT(*e.id, middle);
  }
  expect_problem(c.Get(("/v1/runs/" + id + "/events").c_str(), {{"Last-Event-ID", "x"}}), 400,
                 "INVALID_ARGUMENT", "Last-Event-ID");
}

TEST_F(DaemonTest, ZmqHelloVersionsAndErrors) {
  zmq::context_t context;
  zmq::socket_t dealer(context, zmq::socket_type::dealer);
  dealer.set(zmq::sockopt::linger, 0);
  dealer.connect(daemon().zmq_endpoint("control"));

  auto reply = ask(dealer, request_header("hello/v1", 1), hello_body());
  ASSERT_EQ(reply.size(), 2u);
  json header = frame_json(reply[0]), body = frame_json(reply[1]);
  EXPECT_EQ(header["type"], "hello_reply/v1");
  EXPECT_EQ(header["seq"], 1);
  EXPECT_TRUE(header["run"].is_null());
  EXPECT_EQ(body["protocol"], "shearcell/1.0");
  EXPECT_EQ(body["endpoints"]["data"], daemon().zmq_endpoint("data"));
  EXPECT_EQ(body["heartbeat_interval"], 1.0);

  reply = ask(dealer, request_header("hello/v1", 2, nullptr, "shearcell/2.0"), hello_body());
  ASSERT_EQ(reply.size(), 2u);
  header = frame_json(reply[0]);
  body = frame_json(reply[1]);
  EXPECT_EQ(header["type"], "error/v1");
  EXPECT_EQ(header["seq"], 2);
  EXPECT_EQ(body["code"], "UNSUPPORTED_VERSION");
  EXPECT_EQ(body["status"], 400);
  EXPECT_EQ(body["instance"], "hello/v1#2");

  reply = ask(dealer, request_header("hello/v1", 3),
              {{"client", "x"}, {"protocols", {"shearcell/2.1"}}, {"token", nullptr}});
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[1])["code"], "UNSUPPORTED_VERSION");

  reply = ask(dealer, request_header("get_state/v1", 4, "r-000000000000"), json::object());
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[1])["code"], "NOT_FOUND");

  reply = ask(dealer, request_header("create/v1", 5), json::object());
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[1])["code"], "INVALID_ARGUMENT");

  // A REQ socket's delimiter frame is handled too.
  zmq::socket_t req(context, zmq::socket_type::req);
  req.set(zmq::sockopt::linger, 0);
  req.connect(daemon().zmq_endpoint("control"));
  reply = ask(req, request_header("hello/v1", 9), hello_body());
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[0])["type"], "hello_reply/v1");
}

TEST_F(DaemonTest, ZmqDataStreamHasConsecutiveSeqAndHeartbeats) {
  zmq::context_t context;
  zmq::socket_t sub(context, zmq::socket_type::sub);
  sub.set(zmq::sockopt::subscribe, "r/");
  sub.set(zmq::sockopt::subscribe, "sys/hb/");
  sub.connect(daemon().zmq_endpoint("data"));
  std::this_thread::sleep_for(300ms);

  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", tiny_scene()}})["metadata"]["id"];
  const std::string obs_topic = "r/" + id + "/obs/";
  const std::string state_topic = "r/" + id + "/state/";
  const auto got = receive(sub, 30s, [&](const std::vector<Published>& m) {
    bool done = false, beat_after = false;
    for (const Published& p : m) {
      if (p.topic == state_topic && p.header["type"] == "state/v1" &&
          p.body["status"]["state"] == "SUCCEEDED") {
        done = true;
      }
      if (done && p.topic == "sys/hb/") beat_after = true;
    }
    return done && beat_after;
  });
  std::vector<std::uint64_t> obs_seq;
  std::optional<json> last_heartbeat;
  for (const Published& p : got) {
    EXPECT_EQ(p.header["protocol"], "shearcell/1.0");
    if (p.topic == obs_topic) {
      EXPECT_EQ(p.header["type"], "obs/v1");
      EXPECT_EQ(p.header["run"], id);
      EXPECT_TRUE(p.body.contains("friction") && p.body.contains("steady")) << p.body.dump();
      obs_seq.push_back(p.header["seq"]);
    }
    if (p.topic == "sys/hb/") {
      EXPECT_EQ(p.header["type"], "heartbeat/v1");
      EXPECT_TRUE(p.header["run"].is_null());
      last_heartbeat = p.body;
    }
  }
  ASSERT_GE(obs_seq.size(), 5u);
  EXPECT_EQ(obs_seq.front(), 1u);  // a new run's topic starts at 1
  for (std::size_t i = 1; i < obs_seq.size(); ++i) EXPECT_EQ(obs_seq[i], obs_seq[i - 1] + 1);
  ASSERT_TRUE(last_heartbeat) << "no heartbeat";
  EXPECT_EQ((*last_heartbeat)["last_seq"][obs_topic], obs_seq.back());
  EXPECT_TRUE((*last_heartbeat)["runs"].contains("running"));

  // get_state/v1: the state with the state topic's last seq (the Clone pattern's snapshot).
  zmq::socket_t dealer(context, zmq::socket_type::dealer);
  dealer.set(zmq::sockopt::linger, 0);
  dealer.connect(daemon().zmq_endpoint("control"));
  const auto reply = ask(dealer, request_header("get_state/v1", 1, id), json::object());
  ASSERT_EQ(reply.size(), 2u);
  const json header = frame_json(reply[0]);
  EXPECT_EQ(header["type"], "state/v1");
  EXPECT_EQ(header["seq"], (*last_heartbeat)["last_seq"][state_topic]);
  EXPECT_EQ(frame_json(reply[1])["status"]["state"], "SUCCEEDED");
}

TEST_F(DaemonTest, ZmqSnapshotFramesDecodeToColumns) {
  httplib::Client c = http();
  const std::string id = submit(c, {{"scene", long_scene()}})["metadata"]["id"];
  wait_shearing(c, id);

  zmq::context_t context;
  zmq::socket_t dealer(context, zmq::socket_type::dealer);
  dealer.set(zmq::sockopt::linger, 0);
  dealer.connect(daemon().zmq_endpoint("snapshot"));
  const auto reply = ask(dealer, request_header("get_snapshot/v1", 3, id), json::object());
  ASSERT_EQ(reply.size(), 8u);
  const json header = frame_json(reply[0]), body = frame_json(reply[1]);
  EXPECT_EQ(header["type"], "snapshot/v1");
  EXPECT_EQ(header["seq"], 3);
  EXPECT_GT(header["step"].get<std::uint64_t>(), 0u);
  EXPECT_EQ(body["count"], 100);
  EXPECT_EQ(body["dtype"], "<f8");
  EXPECT_EQ(body["columns"], json::array({"x", "y", "vx", "vy", "omega", "r"}));
  const double length = body["cell_length"], height = body["height"];
  EXPECT_DOUBLE_EQ(length, 10.0);
  std::map<std::string, std::vector<double>> columns;
  for (std::size_t k = 0; k < 6; ++k) {
    const zmq::message_t& frame = reply[2 + k];
    ASSERT_EQ(frame.size(), 100u * 8u) << body["columns"][k];
    std::vector<double> values(100);
    std::memcpy(values.data(), frame.data(), frame.size());  // little-endian on this host
    columns[body["columns"][k]] = values;
  }
  for (std::size_t i = 0; i < 100; ++i) {
    EXPECT_GE(columns["x"][i], -0.5);
    EXPECT_LE(columns["x"][i], length + 0.5);
    EXPECT_GT(columns["y"][i], -1.0);
    EXPECT_LT(columns["y"][i], height + 1.0);
    EXPECT_GE(columns["r"][i], 0.4 - 1e-12);  // diameters in [0.8, 1.2] d
    EXPECT_LE(columns["r"][i], 0.6 + 1e-12);
  }
  const auto cancelled = c.Post(("/v1/runs/" + id + ":cancel").c_str());
  ASSERT_TRUE(cancelled && cancelled->status == 200) << describe(cancelled);

  // A run without grains yet, and an unknown one.
  const auto missing =
      ask(dealer, request_header("get_snapshot/v1", 4, "r-000000000000"), json::object());
  ASSERT_EQ(missing.size(), 2u);
  EXPECT_EQ(frame_json(missing[1])["code"], "NOT_FOUND");
}

// ---------------------------------------------------------------------------------------------
// Durability: a crash and a clean stop both leave runs that resume

TEST(DaemonDurability, RunsSurviveKillAndSigterm) {
  const fs::path dir = scratch("durability");
  const fs::path data = dir / "data";
  Daemon d(dir, data);
  d.start();
  auto c = std::make_unique<httplib::Client>("127.0.0.1", d.http_port());
  c->set_read_timeout(30, 0);

  // One daemon per data root: a second one is refused (I/O error, exit 4).
  const pid_t second =
      spawn({SHEARCELLD, "--data-root", data.string(), "--http-port", "0", "--no-zmq"},
            dir / "second.log");
  EXPECT_EQ(wait_exit(second, 10s), 4) << read_text(dir / "second.log");
  EXPECT_NE(read_text(dir / "second.log").find("cannot open the store"), std::string::npos)
      << read_text(dir / "second.log");

  // Three runs: one done before the crash, one that the crash interrupts and that then runs
  // to its end, and a long one that also meets the SIGTERM.
  const std::string done = submit(*c, {{"scene", tiny_scene()}})["metadata"]["id"];
  wait_state(*c, done, "SUCCEEDED");
  const std::string crashed = submit(*c, {{"scene", tiny_scene(16)}})["metadata"]["id"];
  const std::string long_run = submit(*c, {{"scene", long_scene()}})["metadata"]["id"];
  wait_shearing(*c, long_run, 0.5);
  wait_shearing(*c, crashed, 1.5);
  // Checkpoints come every 0.5 s of wall time, not of strain: on an idle machine the tiny
  // scene passes strain 1.5 before its first one. Both runs have one before the crash.
  for (const auto deadline = Clock::now() + 20s;
       Clock::now() < deadline && !(fs::exists(data / "runs" / crashed / "checkpoint.bin") &&
                                    fs::exists(data / "runs" / long_run / "checkpoint.bin"));)
    std::this_thread::sleep_for(20ms);

  // kill -9 while both are RUNNING.
  d.kill9();
  ASSERT_TRUE(fs::exists(data / "runs" / crashed / "checkpoint.bin"));
  ASSERT_TRUE(fs::exists(data / "runs" / long_run / "checkpoint.bin"));
  const auto restart = [&] {
    d.start();
    c = std::make_unique<httplib::Client>("127.0.0.1", d.http_port());
    c->set_read_timeout(30, 0);
  };
  restart();
  const json listed = body_of(c->Get("/v1/runs"));
  std::vector<std::string> ids;
  for (const json& r : listed["runs"]) ids.push_back(r["metadata"]["id"]);
  EXPECT_EQ(ids, (std::vector<std::string>{done, crashed, long_run}));
  const json finished = get_run(*c, done);
  EXPECT_EQ(state_of(finished), "SUCCEEDED");
  const json summary = json::parse(read_text(data / "runs" / done / "summary.json"));
  EXPECT_EQ(summary["status"], "completed");
  EXPECT_FALSE(finished["status"]["observables"].is_null());

  // Both resume from their checkpoints (the worker says so on the log topic, whose events the
  // new daemon replays from id 1); the interrupted one runs to its end.
  const auto says_resumed = [&](const std::string& id) {
    for (const SseEvent& e : read_events(d, id, 0, 500, 2s)) {
      if (e.event == "log" && e.data["body"]["message"].get<std::string>().find(
                                  "resumed from checkpoint") != std::string::npos) {
        return true;
      }
    }
    return false;
  };
  EXPECT_TRUE(says_resumed(crashed));
  const json end = wait_state(*c, crashed, "SUCCEEDED", 60s);
  EXPECT_GE(end["status"]["strain"].get<double>(), 16.0);
  EXPECT_EQ(json::parse(read_text(data / "runs" / crashed / "summary.json"))["status"],
            "completed");
  EXPECT_TRUE(says_resumed(long_run));
  // Event ids restarted with the daemon: an old Last-Event-ID gets resync, then the state.
  const std::vector<SseEvent> resync = read_events(d, long_run, 1000000, 2);
  ASSERT_EQ(resync.size(), 2u);
  EXPECT_EQ(resync[0].event, "resync");
  EXPECT_EQ(resync[1].event, "state");

  // SIGTERM: exit 0, the long run left RUNNING with a checkpoint written at the stop.
  const double strain_before = get_run(*c, long_run)["status"]["strain"];
  wait_shearing(*c, long_run, strain_before + 0.5);
  const auto checkpoint = data / "runs" / long_run / "checkpoint.bin";
  const auto before = fs::last_write_time(checkpoint);
  ASSERT_EQ(d.terminate(), 0) << read_text(d.log());
  const json stored = json::parse(read_text(data / "runs" / long_run / "run.json"));
  EXPECT_EQ(stored["status"]["state"], "RUNNING");
  EXPECT_GE(fs::last_write_time(checkpoint), before);
  EXPECT_NE(read_text(d.log()).find("msg=\"stopped\""), std::string::npos);

  // It resumes again, from where it stopped.
  restart();
  EXPECT_TRUE(says_resumed(long_run));
  wait_shearing(*c, long_run, stored["status"]["strain"].get<double>() + 0.2);
  const auto cancelled = c->Post(("/v1/runs/" + long_run + ":cancel").c_str());
  ASSERT_TRUE(cancelled && cancelled->status == 200) << describe(cancelled);
  EXPECT_EQ(d.terminate(), 0);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

// ---------------------------------------------------------------------------------------------
// Configuration and authentication

TEST(DaemonConfig, ExposedAddressWithoutTokenExits2) {
  const fs::path dir = scratch("exposed");
  const fs::path log = dir / "log";
  const pid_t pid = spawn(
      {SHEARCELLD, "--bind", "0.0.0.0", "--data-root", (dir / "data").string(), "--http-port", "0"},
      log);
  EXPECT_EQ(wait_exit(pid, 10s), 2);
  const std::string text = read_text(log);
  EXPECT_NE(text.find("0.0.0.0"), std::string::npos) << text;
  EXPECT_NE(text.find("token"), std::string::npos) << text;
  EXPECT_FALSE(fs::exists(dir / "data"));  // refused before touching anything

  const pid_t bad = spawn({SHEARCELLD, "--http-port", "70000"}, log);
  EXPECT_EQ(wait_exit(bad, 10s), 2);
  EXPECT_NE(read_text(log).find("--http-port"), std::string::npos) << read_text(log);

  std::ofstream(dir / "config.json") << R"({"http_port": 0, "workerz": 3})";
  const pid_t typo = spawn({SHEARCELLD, "--config", (dir / "config.json").string()}, log);
  EXPECT_EQ(wait_exit(typo, 10s), 2);
  EXPECT_NE(read_text(log).find("workerz"), std::string::npos) << read_text(log);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

// The config file's keys are the flags, read by the flags' own options: a value out of a
// flag's range fails as the flag does, saying that it came from the file; the environment
// beats the file, and a flag beats both.
TEST(DaemonConfig, TheConfigFileIsReadAsTheFlagsUnderThem) {
  const fs::path dir = scratch("config_flags");
  const fs::path log = dir / "log";
  std::ofstream(dir / "range.json") << R"({"workers": 5000, "http_port": 0})";
  const pid_t range = spawn({SHEARCELLD, "--config", (dir / "range.json").string()}, log);
  EXPECT_EQ(wait_exit(range, 10s), 2);
  EXPECT_NE(read_text(log).find("--workers (from --config " + (dir / "range.json").string() +
                                "): Value 5000 not in range 0 to 1024"),
            std::string::npos)
      << read_text(log);
  const pid_t flag_range = spawn({SHEARCELLD, "--workers", "5000"}, log);
  EXPECT_EQ(wait_exit(flag_range, 10s), 2);  // the same check on the flag
  EXPECT_NE(read_text(log).find("--workers: Value 5000 not in range"), std::string::npos);
  std::ofstream(dir / "object.json") << R"({"token": {"secret": 1}})";
  const pid_t object = spawn({SHEARCELLD, "--config", (dir / "object.json").string()}, log);
  EXPECT_EQ(wait_exit(object, 10s), 2);
  EXPECT_NE(read_text(log).find("config.token: expected a string"), std::string::npos);

  std::ofstream(dir / "config.json") << R"({"token": "from-file", "checkpoint_every_seconds": 5})";
  const auto status_with = [](httplib::Client& c, const std::string& token) {
    const auto r = c.Get("/v1/runs", {{"Authorization", "Bearer " + token}});
    return r ? r->status : -1;
  };
  ::setenv("SHEARCELL_TOKEN", "from-env", 1);
  {
    Daemon d(dir, dir / "data", {"--config", (dir / "config.json").string()});
    d.start();
    httplib::Client c = d.client();
    EXPECT_EQ(status_with(c, "from-env"), 200);
    EXPECT_EQ(status_with(c, "from-file"), 401);
    d.terminate();
  }
  {
    fs::create_directories(dir / "second");  // its own ports file
    Daemon d(dir / "second", dir / "data",
             {"--config", (dir / "config.json").string(), "--token", "from-flag"});
    d.start();
    httplib::Client c = d.client();
    EXPECT_EQ(status_with(c, "from-flag"), 200);
    EXPECT_EQ(status_with(c, "from-env"), 401);
    d.terminate();
  }
  ::unsetenv("SHEARCELL_TOKEN");
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST(DaemonConfig, TokenIsRequiredOnEveryApiRoute) {
  const fs::path dir = scratch("token");
  // The token from a config file; a flag would override it.
  std::ofstream(dir / "config.json") << R"({"token": "s3cret", "workers": 1})";
  Daemon d(dir, dir / "data", {"--config", (dir / "config.json").string()});
  d.start();
  httplib::Client c = d.client();

  expect_problem(c.Get("/v1/runs"), 401, "UNAUTHENTICATED");
  expect_problem(c.Get("/v1"), 401, "UNAUTHENTICATED");
  expect_problem(c.Get("/metrics"), 401, "UNAUTHENTICATED");
  expect_problem(c.Post("/v1/runs", tiny_scene().dump(), "application/json"), 401,
                 "UNAUTHENTICATED");
  expect_problem(c.Get("/v1/runs", {{"Authorization", "Bearer wrong"}}), 401, "UNAUTHENTICATED");
  const auto ok = c.Get("/v1/runs", {{"Authorization", "Bearer s3cret"}});
  ASSERT_TRUE(ok && ok->status == 200) << describe(ok);
  const auto live = c.Get("/livez");
  ASSERT_TRUE(live && live->status == 200);
  const auto ready = c.Get("/readyz");
  ASSERT_TRUE(ready && ready->status == 200);

  // ZeroMQ: nothing but hello before hello with the token.
  zmq::context_t context;
  zmq::socket_t dealer(context, zmq::socket_type::dealer);
  dealer.set(zmq::sockopt::linger, 0);
  dealer.connect(d.zmq_endpoint("control"));
  auto reply = ask(dealer, request_header("get_state/v1", 1, "r-000000000000"), json::object());
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[1])["code"], "UNAUTHENTICATED");
  reply = ask(dealer, request_header("hello/v1", 2), hello_body("nope"));
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[1])["code"], "UNAUTHENTICATED");
  reply = ask(dealer, request_header("hello/v1", 3), hello_body("s3cret"));
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[0])["type"], "hello_reply/v1");
  reply = ask(dealer, request_header("get_state/v1", 4, "r-000000000000"), json::object());
  ASSERT_EQ(reply.size(), 2u);
  EXPECT_EQ(frame_json(reply[1])["code"], "NOT_FOUND");

  EXPECT_EQ(d.terminate(), 0);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

}  // namespace
