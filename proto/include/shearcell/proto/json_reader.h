// Untrusted JSON text (a scene file, a REST body, a ZeroMQ frame, a --set value) into a
// document, with one kind of error. nlohmann's own parse throws parse_error for bad syntax but
// out_of_range for a number beyond a double ("1e999"), which callers that catch parse_error let
// escape; it also names no key. This reader says where: "run.shear_strain: the number 1e999 is
// beyond the range of a double", and refuses nesting deeper than any shearcell document needs
// (a megabyte of '[' would otherwise cost recursion in whoever walks the document).
#pragma once

#include <cstddef>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <string_view>

namespace shearcell::proto {

/// Text that is not a JSON document this reader accepts. what() is the whole message;
/// key_path() the value's location ("control.pressure", "items[3]"), empty for a syntax error
/// or the top level; byte() the offset where reading stopped.
class JsonTextError : public std::runtime_error {
 public:
  JsonTextError(const std::string& message, std::string key_path, std::size_t byte)
      : std::runtime_error(message), key_path_(std::move(key_path)), byte_(byte) {}
  const std::string& key_path() const { return key_path_; }
  std::size_t byte() const { return byte_; }

 private:
  std::string key_path_;
  std::size_t byte_;
};

/// Deeper nesting is refused: scenes, control patches and messages are at most a few levels.
inline constexpr std::size_t kMaxJsonDepth = 64;

/// Parses `text` as one JSON document (nothing but whitespace after it). Throws JsonTextError.
nlohmann::json parse_json_text(std::string_view text);
/// The same, keeping the keys in the order of the text.
nlohmann::ordered_json parse_ordered_json_text(std::string_view text);

}  // namespace shearcell::proto
