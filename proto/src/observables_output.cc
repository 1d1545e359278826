#include "shearcell/proto/observables_output.h"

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

std::string format_row(std::initializer_list<double> values) {
  std::string line;
  char cell[32];
  for (double v : values) {
    if (!line.empty()) line += ',';
    if (std::isfinite(v)) {
      std::snprintf(cell, sizeof cell, "%.8g", v);
      line += cell;
    } else {
      line += "nan";
    }
  }
  return line + '\n';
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
                    {"zeta_t_integral", number(o.zeta_t_integral)}};
  }
  if (o.shear_layer_width) j["gravity"] = {{"shear_layer_width", bulk(*o.shear_layer_width)}};
  return j;
}

nlohmann::json instant_to_json(const InstantObservables& now) {
  return {{"strain", now.strain},
          {"height", now.height},
          {"kinetic_energy", now.kinetic_energy},
          {"solid_fraction", number(now.solid_fraction)},
          {"friction", number(now.friction)},
          {"coordination", number(now.coordination)}};
}

std::string profiles_csv(const Observables& o) {
  std::string out =
      "y[d],solid_fraction,velocity_x[d/T],velocity_y[d/T],shear_rate[1/T],rotation[1/T],"
      "velocity_fluctuation[d/T],rotation_fluctuation[1/T],contact_xx[m/T^2],contact_xy[m/T^2],"
      "contact_yx[m/T^2],contact_yy[m/T^2],kinetic_xx[m/T^2],kinetic_xy[m/T^2],"
      "kinetic_yy[m/T^2],sigma_xx[m/T^2],sigma_yy[m/T^2],sigma_xy[m/T^2],pressure[m/T^2],"
      "shear_stress[m/T^2],inertial_number,friction\n";
  for (const ProfileRow& r : o.profile)
    out += format_row({r.y, r.solid_fraction, r.velocity_x, r.velocity_y, r.shear_rate,
                       r.rotation, r.velocity_fluctuation, r.rotation_fluctuation, r.contact_xx,
                       r.contact_xy, r.contact_yx, r.contact_yy, r.kinetic_xx, r.kinetic_xy,
                       r.kinetic_yy, r.sigma_xx, r.sigma_yy, r.sigma_xy, r.pressure,
                       r.shear_stress, r.inertial_number, r.friction});
  return out;
}

std::string angular_csv(const Observables& o) {
  std::string out = "phi[rad],rho[1/rad],zeta_n[1/rad],zeta_t[1/rad],xi_n,xi_t\n";
  const AngularDistribution& a = o.angular;
  for (std::size_t k = 0; k < a.phi.size(); ++k)
    out += format_row({a.phi[k], a.rho[k], a.zeta_n[k], a.zeta_t[k], a.xi_n[k], a.xi_t[k]});
  return out;
}

}  // namespace shearcell::proto
