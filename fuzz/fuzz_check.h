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

}  // namespace shearcell::fuzz
