// The measured observables as the files and messages other tools read: the "observables"
// object of summary.json (format "shearcell/observables/v1"), profiles.csv and angular.csv.
// Names and units are documented in proto/OUTPUTS.md; change them only with a new version.
#pragma once

#include <string>

#include <nlohmann/json.hpp>

#include "shearcell/core/observables.h"

namespace shearcell::proto {

inline constexpr const char* kObservablesFormat = "shearcell/observables/v1";

/// Every bulk value as {"value", "dispersion", "error"} (null where undefined).
nlohmann::json observables_to_json(const Observables& o);

/// One row per bin; the first line names the columns with their units.
std::string profiles_csv(const Observables& o);
/// One row per angular bin of phi in [0, pi).
std::string angular_csv(const Observables& o);

}  // namespace shearcell::proto
