#include "shearcell/proto/observables_output.h"

#include "shearcell/proto/columns.h"

#include <cmath>
#include <cstdio>

namespace shearcell::proto {

namespace {

nlohmann::json number(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

// error is null where the steady part is too short to estimate it; effective_samples and
// correlation_strain say what it rests on.
nlohmann::json bulk(const BulkValue& v) {
  return {{"value", number(v.value)},
          {"dispersion", number(v.dispersion)},
          {"error", number(v.error)},
          {"effective_samples", number(v.effective_samples)},
          {"correlation_strain", number(v.correlation_strain)}};
}


}  // namespace

nlohmann::json observables_to_json(const Observables& o) {
  nlohmann::json j = {
      {"format", kObservablesFormat},
      {"from_strain", o.from_strain},
      {"to_strain", o.to_strain},
      {"samples", o.samples},
      {"blocks", o.blocks},
      {"central_layer", {number(o.central_from), number(o.central_to)}},
      {"height", bulk(o.height)},
      {"kinetic_energy", bulk(o.kinetic_energy)},
      {"kinetic_energy_fluctuation", number(o.kinetic_energy_fluctuation)},
      {"intermittent", o.intermittent},
      {"wall",
       {{"pressure", bulk(o.wall_pressure)},
        {"shear_stress", bulk(o.wall_shear_stress)},
        {"friction", bulk(o.wall_friction)},
        {"bottom_friction", bulk(o.bottom_wall_friction)}}},
      {"bulk", nullptr},
      {"network", nullptr},
      {"gravity", nullptr},
  };
  if (o.has_bulk) {
    j["bulk"] = nlohmann::json::object();
    for (const NamedBulkValue& n : bulk_value_names()) j["bulk"][n.name] = bulk(o.*n.member);
  }
  if (o.has_network) {
    j["network"] = {{"coordination", bulk(o.coordination)},
                    {"sliding_coordination", bulk(o.sliding_coordination)},
                    {"mobilization", bulk(o.mobilization)},
                    {"fabric_friction", bulk(o.fabric_friction)},
                    {"fabric_friction_normal", bulk(o.fabric_friction_normal)},
                    {"fabric_friction_tangential", bulk(o.fabric_friction_tangential)},
                    {"tangential_anisotropy", bulk(o.tangential_anisotropy)},
                    {"fabric_angle", bulk(o.fabric_angle)},
                    {"fabric_anisotropy", bulk(o.fabric_anisotropy)},
                    {"zeta_t_integral", number(o.zeta_t_integral)}};
  }
  if (o.shear_layer_width) j["gravity"] = {{"shear_layer_width", bulk(*o.shear_layer_width)}};
  return j;
}

std::string profiles_csv(const Observables& o) {
  return csv_text(profile_columns(), o.profile);
}

std::string angular_csv(const Observables& o) {
  return csv_text(angular_columns(), angular_rows(o.angular));
}

}  // namespace shearcell::proto
