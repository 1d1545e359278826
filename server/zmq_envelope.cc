#include "zmq_envelope.h"

#include <cctype>
#include <charconv>
#include <system_error>

#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/run.h"

namespace shearcell::server::zmq_envelope {

using nlohmann::json;
using proto::ErrorCode;
using proto::ProtoError;

std::optional<std::pair<int, int>> parse_protocol(const std::string& text) {
  const std::string prefix = "shearcell/";
  if (text.rfind(prefix, 0) != 0) return std::nullopt;
  const std::string version = text.substr(prefix.size());
  const std::size_t dot = version.find('.');
  if (dot == std::string::npos || dot == 0 || dot + 1 == version.size()) return std::nullopt;
  for (std::size_t i = 0; i < version.size(); ++i) {
    if (i != dot && !std::isdigit(static_cast<unsigned char>(version[i]))) return std::nullopt;
  }
  if (version.size() > 12) return std::nullopt;
  // Digits that overflow an int are malformed too (std::stoi threw out_of_range, so that
  // "shearcell/9999999999.0" was answered INTERNAL).
  int major = 0, minor = 0;
  const char* begin = version.data();
  const char* end = begin + version.size();
  if (std::from_chars(begin, begin + dot, major).ec != std::errc() ||
      std::from_chars(begin + dot + 1, end, minor).ec != std::errc()) {
    return std::nullopt;
  }
  return std::pair{major, minor};
}

json parse_frame_json(std::string_view frame, const std::string& name) {
  try {
    return proto::parse_json_text(frame);
  } catch (const proto::JsonTextError& e) {
    // A number no double holds ("1e999") names its key, as a syntax error its byte.
    throw ProtoError(ErrorCode::invalid_argument,
                     name + (e.key_path().empty() ? ": " : ".") + e.what());
  }
}

Request parse_request(std::string_view header_frame, std::string_view body_frame) {
  Request r;
  json header = parse_frame_json(header_frame, "header");
  if (!header.is_object()) throw ProtoError(ErrorCode::invalid_argument, "header: not an object");
  if (header.contains("seq") && header["seq"].is_number_unsigned()) {
    r.seq = header["seq"].get<std::uint64_t>();
  }
  if (header.contains("type") && header["type"].is_string()) r.type = header["type"];
  if (header.contains("run") && header["run"].is_string()) r.run = header["run"];
  if (!header.contains("protocol") || !header["protocol"].is_string()) {
    throw ProtoError(ErrorCode::invalid_argument,
                     "header.protocol: required, \"shearcell/<major>.<minor>\"");
  }
  const auto version = parse_protocol(header["protocol"]);
  if (!version) {
    throw ProtoError(ErrorCode::invalid_argument,
                     "header.protocol: expected \"shearcell/<major>.<minor>\", got " +
                         header["protocol"].dump());
  }
  if (version->first != proto::kProtocolMajor) {
    throw ProtoError(ErrorCode::unsupported_version, "header.protocol: this daemon speaks " +
                                                         std::string(proto::kProtocol) + ", got " +
                                                         header["protocol"].get<std::string>());
  }
  if (r.type.empty()) {
    throw ProtoError(ErrorCode::invalid_argument, "header.type: required, e.g. \"hello/v1\"");
  }
  if (!header.contains("seq") || !header["seq"].is_number_unsigned()) {
    throw ProtoError(ErrorCode::invalid_argument, "header.seq: required, an integer >= 0");
  }
  r.body = parse_frame_json(body_frame, "body");
  if (!r.body.is_object()) throw ProtoError(ErrorCode::invalid_argument, "body: not an object");
  return r;
}

void read_header_echo(std::string_view header_frame, Request& request) {
  try {
    const json h = json::parse(header_frame);
    if (h.is_object()) {
      if (h.contains("type") && h["type"].is_string()) request.type = h["type"];
      if (h.contains("seq") && h["seq"].is_number_unsigned()) request.seq = h["seq"];
    }
  } catch (const json::exception&) {
  }
}

}  // namespace shearcell::server::zmq_envelope
