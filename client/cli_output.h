// How every command speaks: human text by default; with `--output json` (`-o json`) its result
// as one JSON document on stdout, and its errors as JSON on stderr too, so that a script
// never has to parse prose. `-o` means `--output` on every command.
#pragma once

#include <string>

namespace shearcell::client {

/// Whether the command line asks for `--output json` (-o json, --output=json, -ojson), read
/// before parsing, so that even an argument error can be reported as JSON.
bool wants_json_output(int argc, char** argv);
void set_json_errors(bool on);
bool json_errors();

/// "error: MESSAGE" on stderr, or with json_errors() one line {"error": {"message", "exit_code"}}.
void print_error(const std::string& message, int exit_code);
/// printf into a string (for messages).
std::string text_of(const char* format, ...) __attribute__((format(printf, 1, 2)));

}  // namespace shearcell::client
