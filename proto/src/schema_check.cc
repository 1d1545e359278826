// Scenes against proto/scene.schema.json itself (valijson, Debian libvalijson-dev): the file,
// not a copy of it, is the contract, so a rule the reader's own checks miss is still enforced.
#include <valijson/adapters/nlohmann_json_adapter.hpp>
#include <valijson/schema.hpp>
#include <valijson/schema_parser.hpp>
#include <valijson/validation_results.hpp>
#include <valijson/validator.hpp>

#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>

#include "json_text.h"
#include "scene_schema.h"
#include "shearcell/proto/scene.h"

namespace shearcell::proto {

namespace {

/// valijson's nlohmann adapter reads an unsigned integer above INT64_MAX as a negative one
/// (the schema's seed maximum is 2^64 - 1). In the schema such bounds become doubles; in a
/// document such values become INT64_MAX, still an integer and, like the value itself, inside
/// [0, 2^64 - 1], so the verdict is the value's. And a number with no fractional part is an
/// integer to JSON Schema (draft 6 on: 500.0 is one) but not to valijson: it goes as one.
constexpr auto kInt64Max = static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());

nlohmann::json widened_bounds(nlohmann::json j) {
  if (j.is_number_unsigned() && j.get<std::uint64_t>() > kInt64Max)
    return static_cast<double>(j.get<std::uint64_t>());
  if (j.is_object() || j.is_array())
    for (auto& item : j) item = widened_bounds(std::move(item));
  return j;
}

nlohmann::json clamped_values(nlohmann::json j) {
  if (j.is_number_unsigned() && j.get<std::uint64_t>() > kInt64Max)
    return static_cast<std::int64_t>(kInt64Max);
  if (j.is_number_float()) {
    const double v = j.get<double>();
    if (std::isfinite(v) && std::trunc(v) == v && std::abs(v) < 9.2e18)
      return static_cast<std::int64_t>(v);
    return j;
  }
  if (j.is_object() || j.is_array())
    for (auto& item : j) item = clamped_values(std::move(item));
  return j;
}

const valijson::Schema& scene_schema() {
  static const std::unique_ptr<valijson::Schema> schema = [] {
    auto s = std::make_unique<valijson::Schema>();
    const nlohmann::json document = widened_bounds(nlohmann::json::parse(detail::scene_schema_text()));
    // Draft 7's keywords are the ones the file uses (its $defs are reached as JSON pointers).
    valijson::SchemaParser parser(valijson::SchemaParser::kDraft7);
    parser.populateSchema(valijson::adapters::NlohmannJsonAdapter(document), *s);
    return s;
  }();
  return *schema;
}

/// "<root>", "[control]", "[pressure]" -> "control.pressure" (array items as "[2]").
std::string dotted(const std::vector<std::string>& context) {
  std::string out;
  for (const std::string& part : context) {
    if (part == "<root>" || part.size() < 2) continue;
    const std::string inner = part.substr(1, part.size() - 2);
    const bool index = !inner.empty() && inner.find_first_not_of("0123456789") == std::string::npos;
    if (index) {
      out += '[';
      out += inner;
      out += ']';
    } else {
      if (!out.empty()) out += '.';
      out += inner;
    }
  }
  return out;
}

const nlohmann::json* value_at(const nlohmann::json& document, const std::vector<std::string>& context) {
  const nlohmann::json* at = &document;
  for (const std::string& part : context) {
    if (part == "<root>" || part.size() < 2) continue;
    const std::string key = part.substr(1, part.size() - 2);
    if (at->is_object() && at->contains(key)) {
      at = &(*at)[key];
    } else if (at->is_array() && key.find_first_not_of("0123456789") == std::string::npos &&
               std::stoul(key) < at->size()) {
      at = &(*at)[std::stoul(key)];
    } else {
      return nullptr;
    }
  }
  return at;
}

}  // namespace

void check_scene_against_schema(const nlohmann::json& document) {
  valijson::Validator validator;
  valijson::ValidationResults results;
  const nlohmann::json checked = clamped_values(document);
  if (validator.validate(scene_schema(), valijson::adapters::NlohmannJsonAdapter(checked),
                         &results))
    return;
  // The first error is the deepest: the key itself, before the objects that contain it.
  valijson::ValidationResults::Error error;
  results.popError(error);
  const std::string path = dotted(error.context);
  std::string message = path.empty() ? std::string("scene") : path;
  message += ": ";
  message += error.description;
  if (const nlohmann::json* value = value_at(document, error.context); value && !path.empty()) {
    message += ", got ";
    message += detail::type_description(*value);
  }
  message += " (proto/scene.schema.json)";
  throw SceneError(message, path);
}

}  // namespace shearcell::proto
