#include "shearcell/core/flow_condition.h"

#include <cmath>
#include <istream>
#include <limits>
#include <ostream>

#include "byte_stream.h"

namespace shearcell {

const char* flow_state_name(FlowState s) {
  switch (s) {
    case FlowState::flowing: return "flowing";
    case FlowState::jammed: return "jammed";
    default: return "unknown";
  }
}

std::vector<FlowEpisode> flow_episodes(const std::vector<FlowTransition>& transitions,
                                       double strain_now, double min_strain) {
  std::vector<FlowEpisode> out;
  for (std::size_t i = 0; i < transitions.size(); ++i) {
    if (transitions[i].to != FlowState::flowing) continue;
    const FlowTransition* end = i + 1 < transitions.size() ? &transitions[i + 1] : nullptr;
    const double strain = (end ? end->strain : strain_now) - transitions[i].strain;
    if (std::abs(strain) >= min_strain) out.push_back({&transitions[i], end, std::abs(strain)});
  }
  return out;
}

void FlowCondition::add(std::uint64_t step, double time, double strain, double pressure,
                        double stress_ratio) {
  const double inertial_time = 1.0 / std::sqrt(pressure);  // sqrt(m/P), m = 1
  const double window = def_.window * inertial_time;
  window_.push_back({time, strain});
  // Keep the last sample at or before t - W as the window's start.
  while (window_.size() >= 2 && window_[1].time <= time - window) window_.pop_front();
  last_time_ = time, last_strain_ = strain, last_pressure_ = pressure;
  const Point& start = window_.front();
  if (time - start.time < window) return;  // W has not passed since the first sample yet
  wall_inertial_number_ = std::abs(strain - start.strain) / (time - start.time) * inertial_time;
  const FlowState now = wall_inertial_number_ < def_.jammed_inertial_number ? FlowState::jammed
                                                                            : FlowState::flowing;
  if (now == state_) return;
  transitions_.push_back({state_, now, step, time, strain, stress_ratio, wall_inertial_number_});
  state_ = now;
  if (now == FlowState::jammed) jam_time_ = time, jam_strain_ = strain;
}

double FlowCondition::creep_inertial_number() const {
  if (state_ != FlowState::jammed || !(last_time_ > jam_time_))
    return std::numeric_limits<double>::quiet_NaN();
  return std::abs(last_strain_ - jam_strain_) / (last_time_ - jam_time_) /
         std::sqrt(last_pressure_);
}

namespace {
constexpr char kFlowMagic[8] = {'S', 'C', 'F', 'L', 'O', 'W', '0', '1'};
}

void FlowCondition::save(std::ostream& out) const {
  bytes::Writer w;
  w.raw(std::string_view(kFlowMagic, sizeof kFlowMagic));
  w(static_cast<std::uint64_t>(window_.size()));
  for (const Point& p : window_) w(p.time), w(p.strain);
  w(state_), w(wall_inertial_number_), w(last_time_), w(last_strain_), w(last_pressure_);
  w(jam_time_), w(jam_strain_);
  w(static_cast<std::uint64_t>(transitions_.size()));
  for (const FlowTransition& t : transitions_)
    w(t.from), w(t.to), w(t.step), w(t.time), w(t.strain), w(t.stress_ratio),
        w(t.wall_inertial_number);
  out.write(w.bytes().data(), static_cast<std::streamsize>(w.bytes().size()));
}

FlowCondition FlowCondition::load(const FlowConditionDef& def, std::istream& in) {
  FlowCondition c(def);
  bytes::Reader r(bytes::StreamSource(in), "flow condition checkpoint");
  char magic[8];
  for (char& m : magic) r(m);
  if (!std::equal(magic, magic + 8, kFlowMagic)) r.fail("is not one (bad magic)");
  std::uint64_t n = 0;
  r(n);
  if (n > (std::uint64_t{1} << 24)) r.fail("is corrupt (window samples)");
  c.window_.resize(static_cast<std::size_t>(n));
  for (Point& p : c.window_) r(p.time), r(p.strain);
  r(c.state_), r(c.wall_inertial_number_), r(c.last_time_), r(c.last_strain_), r(c.last_pressure_);
  r(c.jam_time_), r(c.jam_strain_);
  r(n);
  if (n > (std::uint64_t{1} << 24)) r.fail("is corrupt (transitions)");
  c.transitions_.resize(static_cast<std::size_t>(n));
  for (FlowTransition& t : c.transitions_)
    r(t.from), r(t.to), r(t.step), r(t.time), r(t.strain), r(t.stress_ratio),
        r(t.wall_inertial_number);
  if (c.state_ > FlowState::jammed) r.fail("is corrupt (state)");
  return c;
}

}  // namespace shearcell
