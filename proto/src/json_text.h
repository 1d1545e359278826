// Text of values in the messages of the scene and run readers, shared by scene.cc and
// run.cc (internal to proto/).
#pragma once

#include <array>
#include <charconv>
#include <cmath>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

namespace shearcell::proto::detail {

/// Shortest text that reads back as `x`; integral values are written without an exponent.
inline std::string format_number(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  std::array<char, 64> buf{};
  const auto fmt = (x == std::floor(x) && std::fabs(x) < 1e16) ? std::chars_format::fixed
                                                               : std::chars_format::general;
  const auto res = std::to_chars(buf.data(), buf.data() + buf.size(), x, fmt);
  return std::string(buf.data(), res.ptr);
}

/// `s` as a JSON string. Invalid UTF-8 in what a client sent is replaced, not thrown on: an
/// error message about bad input must not itself fail.
inline std::string json_quoted(std::string_view s) {
  return nlohmann::json(std::string(s))
      .dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

/// "string", "boolean", "object", ... as a reader of the format would say it; numbers by value.
inline std::string type_description(const nlohmann::json& v) {
  if (v.is_number_float()) return format_number(v.get<double>());
  if (v.is_number()) return "integer " + v.dump();
  return v.type_name();
}

}  // namespace shearcell::proto::detail
