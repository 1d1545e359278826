// The request envelope of the ZeroMQ control and snapshot sockets (proto/DAEMON.md, "ZeroMQ"):
// a header frame and a body frame, each a JSON object. Parsing only, no sockets, so that
// zmq_api.cc and its fuzzer (fuzz/zmq_envelope.cc) run the same code.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

namespace shearcell::server::zmq_envelope {

/// What the dispatcher needs of a request: header.type, header.seq, header.run and the body.
struct Request {
  std::string type;
  std::uint64_t seq = 0;
  std::string run;  // empty when null
  nlohmann::json body;
};

/// "shearcell/1.0" -> {1, 0}; nullopt when malformed.
std::optional<std::pair<int, int>> parse_protocol(const std::string& text);

/// One frame's JSON text. Throws proto::ProtoError(invalid_argument) starting with `name`
/// ("body: malformed JSON at byte 7").
nlohmann::json parse_frame_json(std::string_view frame, const std::string& name);

/// The request of a [header][body] pair of frames. Throws proto::ProtoError: invalid_argument
/// for a malformed header or body (naming "header.<key>" or "body"), unsupported_version for
/// another protocol major version.
Request parse_request(std::string_view header_frame, std::string_view body_frame);

/// What an error reply can echo of a header parse_request refused: its type and seq where
/// they can be read, into `request`. Never throws for any bytes.
void read_header_echo(std::string_view header_frame, Request& request);

}  // namespace shearcell::server::zmq_envelope
