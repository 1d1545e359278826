#include "cli_output.h"

#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>

namespace shearcell::client {

namespace {
bool g_json_errors = false;
}  // namespace

bool wants_json_output(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) {
    const char* a = argv[i];
    if (std::strcmp(a, "--output=json") == 0 || std::strcmp(a, "-ojson") == 0) return true;
    if ((std::strcmp(a, "--output") == 0 || std::strcmp(a, "-o") == 0) && i + 1 < argc &&
        std::strcmp(argv[i + 1], "json") == 0)
      return true;
  }
  return false;
}

void set_json_errors(bool on) { g_json_errors = on; }
bool json_errors() { return g_json_errors; }

void print_error(const std::string& message, int exit_code) {
  std::fflush(stdout);
  if (g_json_errors) {
    const nlohmann::json doc = {{"error", {{"message", message}, {"exit_code", exit_code}}}};
    std::fprintf(stderr, "%s\n", doc.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
  } else {
    std::fprintf(stderr, "error: %s\n", message.c_str());
  }
}

std::string text_of(const char* format, ...) {
  va_list args;
  va_start(args, format);
  va_list copy;
  va_copy(copy, args);
  const int n = std::vsnprintf(nullptr, 0, format, copy);
  va_end(copy);
  std::string out(n > 0 ? static_cast<std::size_t>(n) : 0, '\0');
  if (n > 0) std::vsnprintf(out.data(), out.size() + 1, format, args);
  va_end(args);
  return out;
}

}  // namespace shearcell::client
