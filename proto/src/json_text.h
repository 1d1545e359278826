// Text of values and admissible ranges in the messages of the scene and run readers, shared
// by scene.cc and run.cc (internal to proto/).
#pragma once

#include <array>
#include <charconv>
#include <cmath>
#include <limits>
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

/// An admissible range of a number, mirrored by minimum / maximum / exclusive* in the schemas.
struct Range {
  double lo = -std::numeric_limits<double>::infinity();
  bool lo_open = false;
  double hi = std::numeric_limits<double>::infinity();
  bool hi_open = false;
  /// Why each bound is where it is, for people (physical_limits.h); may be empty.
  std::string_view why_low = {}, why_high = {};

  static Range any() { return {}; }
  static Range at_least(double lo) { return {lo, false}; }
  static Range above(double lo) { return {lo, true}; }
  /// [lo, hi]
  static Range closed(double lo, double hi) { return {lo, false, hi, false}; }
  /// (lo, hi]
  static Range open_closed(double lo, double hi) { return {lo, true, hi, false}; }
  /// (lo, hi)
  static Range open(double lo, double hi) { return {lo, true, hi, true}; }
  /// The same bounds, with the reasons an error gives below and above them.
  Range because(std::string_view low, std::string_view high) const {
    Range r = *this;
    r.why_low = low, r.why_high = high;
    return r;
  }
  /// "must be in [10, 1e8], got 5" and the reason for the bound `x` is beyond, if any.
  std::string violation(double x, const std::string& got) const {
    std::string_view why = x > hi || (hi_open && x == hi) ? why_high : why_low;
    if (x <= 0 && lo > 0) why = {};  // a positive quantity given as <= 0 needs no physics
    return "must be " + describe() + ", got " + got + (why.empty() ? "" : ": " + std::string(why));
  }

  bool contains(double x) const {
    const bool lo_ok = lo_open ? x > lo : x >= lo;
    const bool hi_ok = hi_open ? x < hi : x <= hi;
    return lo_ok && hi_ok;
  }

  /// "in (0, 1]", ">= 0", "> 0", "<= 1", "< 1".
  std::string describe() const {
    const bool has_lo = std::isfinite(lo);
    const bool has_hi = std::isfinite(hi);
    if (has_lo && has_hi) {
      return std::string("in ") + (lo_open ? "(" : "[") + format_number(lo) + ", " +
             format_number(hi) + (hi_open ? ")" : "]");
    }
    if (has_lo) return std::string(lo_open ? "> " : ">= ") + format_number(lo);
    if (has_hi) return std::string(hi_open ? "< " : "<= ") + format_number(hi);
    return "a finite number";
  }
};

}  // namespace shearcell::proto::detail
