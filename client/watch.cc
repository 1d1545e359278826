// `shearcell watch RUN`: the live view of one run, redrawn in place.
//
// What it shows and where each number comes from:
//   strain, state, phase, steps/s, the SteadyState verdict   state/v1 (r/<run>/state/)
//   progress to run.shear_strain or run.max_time (the first  state/v1's status.strain and
//   reached ends the run)                                    status.statistics.shear_time
//   "now" mu*, nu, H, P_w                                    the latest obs/v1 sample
//   "now" I                                                  gammadot d sqrt(m/P) with gammadot
//                                                            the strain rate between the last
//                                                            two samples (sim time), P the
//                                                            control pressure: obs/v1 has no I
//   averages with error bars                                 state/v1's status.observables
//   history sparklines                                       the obs/v1 samples, the earlier
//                                                            ones from observables/v1 at start
//                                                            and after a gap on the obs topic
// and under stress control (stress_ratio, shear_stress or an S/P protocol in the control):
//   Flowing / Jammed with I_w, the wall's V, the applied S/P the latest obs/v1 sample (flow,
//                                                            wall_inertial_number,
//                                                            wall_velocity, stress_ratio); the
//                                                            status's Flowing condition before
//   the protocol, mu_start, mu_stop                          state/v1's status.statistics.protocol
//                                                            (the control's protocol before it)
// A velocity-controlled run's view is as it was. --output json prints the messages as they
// come, so the same values are in its state/v1 and obs/v1 lines.
// The frame is a fixed number of lines: each redraw moves the cursor up over the last one and
// rewrites it, so that the scrollback above stays. Without a terminal (stdout piped) it
// prints one line per sample instead; with --output json, one JSON line per message.
#include <sys/ioctl.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <deque>
#include <string>
#include <vector>

#include "daemon_commands.h"
#include "interrupt.h"
#include "run_view.h"

namespace shearcell::client {

namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr std::size_t kHistory = 240;  // samples kept per series
constexpr std::size_t kSparkWidth = 32;

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

int terminal_width() {
  winsize w{};
  if (::ioctl(STDOUT_FILENO, TIOCGWINSZ, &w) == 0 && w.ws_col > 20) return w.ws_col;
  return 100;
}

/// Cuts a line to `width` display columns (UTF-8 aware).
std::string clip(const std::string& line, int width) {
  int columns = 0;
  for (std::size_t i = 0; i < line.size(); ++i) {
    if ((static_cast<unsigned char>(line[i]) & 0xC0) != 0x80) {
      if (columns == width) return line.substr(0, i);
      ++columns;
    }
  }
  return line;
}

struct Series {
  std::deque<double> values;
  void push(double v) {
    values.push_back(v);
    while (values.size() > kHistory) values.pop_front();
  }
  std::vector<double> vector() const { return {values.begin(), values.end()}; }
};

/// What the view knows about the run.
struct View {
  std::string id, name;
  json run;  // the resource as fetched at the start: its spec's targets
  std::optional<double> steady_target;
  json state;  // {status, control}
  json last_obs;
  std::optional<double> inertial_now;
  Series friction, solid_fraction, height, inertial, wall_pressure;
  Series wall_velocity, stress_ratio;  // under stress control
  std::uint64_t last_step = 0;  // of the last sample in the history
  std::optional<double> last_strain, last_time;
  std::string last_log, note;
  RunEta eta;
  std::uint64_t lost = 0;

  /// Against the run's end (run.shear_strain or run.max_time), at the latest strain.
  RunProgress progress() const {
    return RunProgress::of(run, state.value("status", json::object()),
                           number_at(last_obs, "strain"));
  }

  /// The latest strain: obs/v1 samples come more often than state/v1 messages.
  double strain() const { return progress().strain; }

  double pressure() const {
    const auto p = number_at(state, "control.pressure");
    return p && *p > 0 ? *p : 1.0;
  }

  /// Whether the moving wall is driven by its stress (the control's drive, as last published).
  bool stress_controlled() const {
    return client::stress_controlled(state.value("control", json::object()));
  }

  /// One obs sample: {step, time, strain, friction, solid_fraction, height, wall_pressure,
  /// wall_velocity, stress_ratio, wall_inertial_number, flow}.
  void add_sample(std::uint64_t step, double time, const json& sample) {
    if (step != 0 && step <= last_step) return;
    last_step = step;
    const auto strain = number_at(sample, "strain");
    if (strain && last_strain && last_time && time > *last_time && *strain >= *last_strain) {
      // The layer's mean shear rate: d(strain)/dt; I = gammadot d sqrt(m/P) in scene units.
      inertial_now = (*strain - *last_strain) / (time - *last_time) / std::sqrt(pressure());
      inertial.push(*inertial_now);
    }
    if (strain) last_strain = strain;
    last_time = time;
    const auto push = [&](Series& s, const char* key) {
      s.push(number_at(sample, key).value_or(NAN));
    };
    push(friction, "friction");
    push(solid_fraction, "solid_fraction");
    push(height, "height");
    push(wall_pressure, "wall_pressure");
    push(wall_velocity, "wall_velocity");
    push(stress_ratio, "stress_ratio");
    last_obs = sample;
  }
};

/// Fills the history from observables/v1 (the samples since `since_step`); quietly nothing
/// when the daemon has none to give.
void backfill(DaemonClient& client, View& view, std::uint64_t since_step) {
  try {
    for (int page = 0; page < 100; ++page) {
      const Message reply = client.request("observables/v1", view.id, {{"since_step", since_step}});
      const json& columns = reply.body.value("columns", json::object());
      const json& steps = columns.value("step", json::array());
      for (std::size_t i = 0; i < steps.size(); ++i) {
        json sample = json::object();
        for (const auto& [key, values] : columns.items()) {
          if (values.is_array() && i < values.size()) sample[key] = values[i];
        }
        view.add_sample(steps[i].get<std::uint64_t>(), number_at(sample, "time").value_or(0),
                        sample);
      }
      const auto next = reply.body.value("next_since_step", since_step);
      if (steps.empty() || next <= since_step) break;
      since_step = next;
    }
  } catch (const DaemonError&) {
    // NOT_FOUND (no samples yet) or an older daemon without observables/v1.
  }
}

std::vector<std::string> frame_lines(const View& v, bool unicode) {
  const json& status = v.state.value("status", json::object());
  const json& obs = status.value("observables", json());
  std::vector<std::string> lines;
  char buf[256];

  std::string head = v.id + (v.name.empty() ? "" : "  " + v.name) + "  " +
                     status.value("state", "?") + "  " + status.value("phase", "");
  head += "  generation " + number_text(number_at(status, "observed_generation"), "%.0f");
  if (const auto rate = number_at(status, "steps_per_second"); rate && *rate > 0) {
    head += "  " + number_text(rate, "%.0f") + " steps/s";
  }
  lines.push_back(head);

  const double strain = v.strain();
  const RunProgress progress = v.progress();
  if (status.value("phase", "") == "shear" && progress.target_strain) {
    const double fraction = progress.fraction();
    const int width = 24, filled = static_cast<int>(fraction * width);
    std::string bar;
    for (int i = 0; i < width; ++i)
      bar += i < filled ? (unicode ? "█" : "#") : (unicode ? "░" : "-");
    std::snprintf(buf, sizeof buf, "%s  %s %3.0f%%", progress.text().c_str(), bar.c_str(),
                  100 * fraction);
    std::string line = buf;
    if (const auto left = v.eta.seconds_left(progress)) {
      line += "  ETA " + duration_text(*left);
      if (v.steady_target)
        line += " (or sooner, once steady over " + number_text(v.steady_target, "%g") + ")";
    }
    lines.push_back(line);
  } else if (status.value("phase", "") == "shear") {
    std::snprintf(buf, sizeof buf, "strain %.2f", strain);
    lines.push_back(buf);
  } else {
    lines.push_back("preparing (" + status.value("phase", "compression") + "): step " +
                    number_text(number_at(status, "step"), "%.0f") +
                    ", t = " + number_text(number_at(status, "time"), "%.1f"));
  }

  const json steady = steady_condition(status);
  std::string verdict = "steady state: ";
  if (steady.is_null()) {
    verdict += "unknown";
  } else if (steady.value("status", "") == "True") {
    verdict += "steady since strain " + number_text(number_at(steady, "since_strain"), "%.2f");
  } else {
    verdict += steady.value("status", "") == "False" ? "transient" : "unknown";
    const std::string reason = steady.value("reason", "");
    if (!reason.empty()) verdict += " (" + reason + ")";
  }
  if (!steady.is_null() && !steady.value("message", std::string()).empty() &&
      steady.value("status", "") != "Unknown") {
    verdict += ": " + steady.value("message", std::string());
  }
  lines.push_back(verdict);
  // run.target_error: the errors reached so far on the steady part and the strain still needed.
  if (std::string line = precision_text(status); !line.empty()) {
    const auto needed = number_at(status, "statistics.precision.strain_needed");
    if (needed && *needed > 0)
      if (const auto left = v.eta.seconds_to_strain(strain + *needed))
        line += " (" + duration_text(*left) + ")";
    lines.push_back(line);
  }
  const json& control = v.state.value("control", json::object());
  if (v.stress_controlled()) {
    // The wall's state under stress control: the condition, its velocity and the S/P applied
    // at the latest sample (a protocol's, not the control's `from`).
    const auto applied = number_at(v.last_obs, "stress_ratio");
    lines.push_back("flow: " + flow_text(status, v.last_obs) +
                    "  wall V = " + number_text(number_at(v.last_obs, "wall_velocity"), "%.4g") +
                    " d/T  S/P applied = " +
                    number_text(applied ? applied : number_at(control, "stress_ratio"), "%.4g"));
    if (const std::string p = protocol_text(status, control, unicode); !p.empty())
      lines.push_back("protocol: " + p);
  }
  lines.push_back("");

  std::string range = "history";
  if (!v.friction.values.empty())
    range +=
        " (last " + std::to_string(std::min(v.friction.values.size(), kSparkWidth)) + " samples)";
  std::snprintf(buf, sizeof buf, "  %-7s %10s   %-22s %s", "", "now", "average", range.c_str());
  // "now": the last sample (I from the strain rate V/H between the last two); "average":
  // the run's statistics since the steady part began (or since the best start so far), with
  // "± ?" where the error cannot be estimated yet.
  lines.push_back(buf);
  const auto row = [&](const char* label, std::optional<double> now, const std::string& average,
                       const Series& series) {
    std::snprintf(buf, sizeof buf, "  %-7s %10s   %-22s ", label, number_text(now, "%.4g").c_str(),
                  average.c_str());
    lines.push_back(std::string(buf) + sparkline(series.vector(), kSparkWidth, unicode));
  };
  row("mu*", number_at(v.last_obs, "friction"), observable_text(obs, "bulk.friction"), v.friction);
  row("nu", number_at(v.last_obs, "solid_fraction"), observable_text(obs, "bulk.solid_fraction"),
      v.solid_fraction);
  row("I", v.inertial_now, observable_text(obs, "bulk.inertial_number"), v.inertial);
  row("H [d]", number_at(v.last_obs, "height"), observable_text(obs, "height"), v.height);
  row("P_w", number_at(v.last_obs, "wall_pressure"), observable_text(obs, "wall.pressure"),
      v.wall_pressure);
  if (v.stress_controlled()) {
    row("V [d/T]", number_at(v.last_obs, "wall_velocity"), "", v.wall_velocity);
    row("S/P", number_at(v.last_obs, "stress_ratio"), "", v.stress_ratio);
  }
  lines.push_back("");

  std::string setpoints = "control: P = " + number_text(number_at(control, "pressure"), "%g");
  if (number_at(control, "wall_velocity")) {
    setpoints += ", V = " + number_text(number_at(control, "wall_velocity"), "%g");
  }
  if (number_at(control, "inertial_number")) {
    setpoints += ", I_g = " + number_text(number_at(control, "inertial_number"), "%g");
  }
  if (number_at(control, "shear_stress")) {
    setpoints += ", S = " + number_text(number_at(control, "shear_stress"), "%g");
  }
  if (number_at(control, "stress_ratio")) {
    setpoints += ", S/P = " + number_text(number_at(control, "stress_ratio"), "%g");
  }
  setpoints += ", g = " + number_text(number_at(control, "gravity"), "%g");
  lines.push_back(setpoints);
  lines.push_back("log: " + (v.last_log.empty() ? std::string("-") : v.last_log));
  lines.push_back(v.note.empty() ? std::string("(Ctrl-C to exit)") : v.note);
  return lines;
}

/// Redraws in place: up over the previous frame, each line rewritten and cleared to its end.
class Screen {
 public:
  explicit Screen(bool tty) : tty_(tty) {
    if (tty_) std::fputs("\x1b[?25l", stdout);  // hide the cursor while drawing
  }
  ~Screen() {
    if (tty_) std::fputs("\x1b[?25h", stdout);
    std::fflush(stdout);
  }
  void draw(const std::vector<std::string>& lines) {
    const int width = terminal_width() - 1;
    std::string out;
    if (drawn_ > 0) out += "\x1b[" + std::to_string(drawn_) + "A";
    for (const std::string& line : lines) out += "\r\x1b[2K" + clip(line, width) + "\n";
    out += "\x1b[J";  // a shorter frame than the last (stress control ended): clear what is left
    std::fputs(out.c_str(), stdout);
    std::fflush(stdout);
    drawn_ = static_cast<int>(lines.size());
  }

 private:
  bool tty_;
  int drawn_ = 0;
};

std::string compact_line(const View& v) {
  const json& status = v.state.value("status", json::object());
  char buf[256];
  std::snprintf(buf, sizeof buf, "%s  %s  %s  strain %.3f  mu* %s  nu %s  I %s  H %s  %s",
                v.id.c_str(), status.value("state", "?").c_str(), status.value("phase", "").c_str(),
                v.strain(), number_text(number_at(v.last_obs, "friction"), "%.4f").c_str(),
                number_text(number_at(v.last_obs, "solid_fraction"), "%.4f").c_str(),
                number_text(v.inertial_now, "%.4f").c_str(),
                number_text(number_at(v.last_obs, "height"), "%.3f").c_str(),
                steady_since_text(status) == "-"
                    ? "unknown"
                    : (steady_since_text(status) == "transient"
                           ? "transient"
                           : ("steady since " + steady_since_text(status)).c_str()));
  std::string line = buf;
  if (v.stress_controlled()) {
    const json& control = v.state.value("control", json::object());
    const auto applied = number_at(v.last_obs, "stress_ratio");
    line += "  V " + number_text(number_at(v.last_obs, "wall_velocity"), "%.4g") + "  S/P " +
            number_text(applied ? applied : number_at(control, "stress_ratio"), "%.4g") + "  " +
            flow_text(status, v.last_obs);
    if (const std::string p = protocol_text(status, control, false); !p.empty())
      line += "  protocol " + p;
  }
  return line;
}

int watch_json(DaemonClient& client, RunFollower& follower, const Message& first) {
  std::map<std::string, std::uint64_t> printed;  // last seq printed per topic
  const auto print = [&](const Message& m) {
    auto it = printed.find(m.topic);
    if (it != printed.end() && m.seq() <= it->second) return;  // never backwards
    printed[m.topic] = m.seq();
    std::printf("%s\n",
                json{{"topic", m.topic}, {"header", m.header}, {"body", m.body}}.dump().c_str());
    std::fflush(stdout);
  };
  print(first);
  (void)client;
  while (!interrupted()) {
    if (is_terminal_state(string_at(follower.state(), "status.state"))) return kExitOk;
    const Followed f = follower.next(250ms);
    switch (f.event) {
      case FollowEvent::message:
      case FollowEvent::resynced:
      case FollowEvent::reconnected:
        print(f.message);
        break;
      case FollowEvent::gap:
        std::fprintf(stderr, "shearcell watch: %llu messages lost on %s\n",
                     static_cast<unsigned long long>(f.lost), f.topic.c_str());
        break;
      case FollowEvent::timeout:
        break;
    }
  }
  return interrupted() ? kExitInterrupted : kExitOk;
}

}  // namespace

int run_watch(DaemonClient& client, const WatchOptions& options) {
  install_interrupt_handler();
  RunFollower follower(client, options.run);
  const Message first = follower.start();
  if (options.output == "json") return watch_json(client, follower, first);

  View view;
  view.id = options.run;
  view.state = follower.state();
  try {
    view.run = client.request("get/v1", options.run, json::object()).body;
    view.name = string_at(view.run, "spec.scene.name");
    const auto steady = number_at(view.run, "spec.scene.run.steady_strain");
    if (steady && *steady > 0) view.steady_target = steady;
  } catch (const DaemonError& e) {
    if (e.code() == "NOT_FOUND") throw;
  }
  backfill(client, view, 0);

  const bool tty = ::isatty(STDOUT_FILENO) != 0;
  const bool unicode = utf8_terminal();
  Screen screen(tty);
  const auto start = Clock::now();
  double last_draw = -1e9;
  bool dirty = true;
  std::uint64_t printed_step = 0;
  while (true) {
    const json& status = view.state.value("status", json::object());
    if (status.value("phase", "") == "shear") view.eta.observe(view.progress(), seconds_since(start));
    const bool terminal = is_terminal_state(status.value("state", ""));
    if (interrupted() || terminal) view.note = "";
    if (tty && (dirty || terminal) &&
        (seconds_since(start) - last_draw >= options.refresh_seconds || terminal ||
         interrupted())) {
      screen.draw(frame_lines(view, unicode));
      last_draw = seconds_since(start);
      dirty = false;
    } else if (!tty && dirty && (view.last_step != printed_step || terminal)) {
      std::printf("%s\n", compact_line(view).c_str());
      std::fflush(stdout);
      printed_step = view.last_step;
      dirty = false;
    }
    if (terminal || interrupted()) break;

    const Followed f = follower.next(100ms);
    switch (f.event) {
      case FollowEvent::message: {
        const std::string type = f.message.type();
        if (type == "state/v1") {
          view.state = follower.state();
        } else if (type == "obs/v1") {
          view.add_sample(f.message.header.value("step", std::uint64_t{0}),
                          f.message.header.value("sim_time", 0.0), f.message.body);
        } else if (type == "log/v1") {
          view.last_log = f.message.body.value("message", "");
        } else if (type == "control/v1") {
          view.last_log = "setpoints of generation " +
                          std::to_string(f.message.body.value("generation", 0)) +
                          " took effect at step " +
                          std::to_string(f.message.body.value("step", std::uint64_t{0}));
        }
        dirty = true;
        break;
      }
      case FollowEvent::resynced:
      case FollowEvent::reconnected:
        view.state = follower.state();
        view.note =
            f.event == FollowEvent::reconnected ? "(reconnected to the stream)" : "(resynced)";
        dirty = true;
        break;
      case FollowEvent::gap:
        view.lost += f.lost;
        if (f.topic.find("/obs/") != std::string::npos) backfill(client, view, view.last_step + 1);
        view.note = "(" + std::to_string(view.lost) + " messages lost on the stream; refilled)";
        dirty = true;
        break;
      case FollowEvent::timeout:
        break;
    }
  }
  if (is_terminal_state(string_at(view.state, "status.state"))) {
    try {
      std::printf("\n%s",
                  run_result_text(client.request("get/v1", view.id, json::object()).body).c_str());
    } catch (const CommandError&) {
    }
  }
  return interrupted() ? kExitInterrupted : kExitOk;
}

}  // namespace shearcell::client
