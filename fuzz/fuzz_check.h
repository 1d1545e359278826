// What the three fuzz targets share: how a broken invariant is reported (abort, so that
// libFuzzer saves the input as crash-<sha1> and the run fails), and the one open defect they
// may be told to step over so that it does not hide the next one.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <string>
#include <typeinfo>

#include <nlohmann/json.hpp>

namespace shearcell::fuzz {

[[noreturn]] inline void fail(const std::string& what) {
  std::fprintf(stderr, "\nINVARIANT BROKEN: %s\n", what.c_str());
  std::fflush(stderr);
  std::abort();
}

/// An exception that escaped where the contract allows only the project's error types.
[[noreturn]] inline void fail_escaped(const char* where, const std::exception& e) {
  fail(std::string(where) + " let " + typeid(e).name() + " escape: " + e.what());
}

/// Issue 14, defect 3: a JSON number too large for a double ("1e999") makes nlohmann::json
/// throw out_of_range.406 from parse, which no reader turns into its own error yet.
/// SHEARCELL_FUZZ_KNOWN=json-overflow (the Makefile's default until that is fixed) counts
/// such inputs and goes on; unset, they fail like any other escape.
inline bool known_overflow(const std::exception& e) {
  static const bool tolerated = [] {
    const char* known = std::getenv("SHEARCELL_FUZZ_KNOWN");
    return known != nullptr && std::strstr(known, "json-overflow") != nullptr;
  }();
  const auto* range = dynamic_cast<const nlohmann::json::out_of_range*>(&e);
  if (!tolerated || range == nullptr || range->id != 406) return false;
  static unsigned long seen = 0;
  const unsigned long n = ++seen;
  // Powers of two only: the count shows it is still there without flooding the log.
  if ((n & (n - 1)) == 0) {
    std::fprintf(stderr, "known defect json-overflow (issue 14.3) seen %lu times: %s\n", n,
                 e.what());
  }
  return true;
}

}  // namespace shearcell::fuzz
