// Fuzz target: the request envelope of the daemon's ZeroMQ control and snapshot sockets
// (server/zmq_envelope.h, the code zmq_api.cc runs on every request). The bytes are the two
// frames, header and body, split at the first NUL byte (no NUL: the body is "{}"); JSON text
// cannot hold a raw NUL, so the split loses nothing a client could send as valid JSON.
//
// Invariants, each an abort when broken:
//  - parse_request returns or throws ProtoError, code invalid_argument or unsupported_version
//    (anything else would reach the client as INTERNAL);
//  - a returned request has a type, an object body, and header.seq and the protocol's major
//    version as the header says;
//  - read_header_echo, which fills the error reply of a refused request, throws nothing;
//  - the error reply built as zmq_api.cc builds it (problem_json, dumped with invalid UTF-8
//    replaced) is a JSON object carrying the code.
#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>

#include "fuzz_check.h"
#include "shearcell/proto/run.h"
#include "zmq_envelope.h"

using nlohmann::json;
using shearcell::fuzz::fail;
using shearcell::fuzz::fail_escaped;
namespace proto = shearcell::proto;
namespace envelope = shearcell::server::zmq_envelope;

namespace {

void check_accepted(const envelope::Request& r, std::string_view header_frame) {
  if (r.type.empty()) fail("accepted a request without header.type");
  if (!r.body.is_object()) fail("accepted a body that is not an object: " + r.body.dump());
  const json header = json::parse(header_frame);
  if (!header.at("seq").is_number_unsigned() || header.at("seq").get<std::uint64_t>() != r.seq) {
    fail("header.seq read as " + std::to_string(r.seq) + " from " + header.dump());
  }
  const auto version = envelope::parse_protocol(header.at("protocol").get<std::string>());
  if (!version || version->first != proto::kProtocolMajor) {
    fail("accepted protocol " + header.at("protocol").dump());
  }
  (void)r.body.dump();  // the dispatcher echoes parts of it; valid JSON in, no throw out
}

void check_refusal(const proto::ProtoError& e, std::string_view header_frame) {
  if (e.code() != proto::ErrorCode::invalid_argument &&
      e.code() != proto::ErrorCode::unsupported_version) {
    fail(std::string("refused with code ") + std::string(proto::code_name(e.code())) + ": " +
         e.what());
  }
  envelope::Request echo;
  try {
    envelope::read_header_echo(header_frame, echo);
  } catch (const std::exception& ex) {
    fail_escaped("read_header_echo", ex);
  }
  const std::string instance = (echo.type.empty() ? std::string("request") : echo.type) + "#" +
                               std::to_string(echo.seq);
  try {
    const std::string reply = proto::problem_json(e.code(), e.what(), instance)
                                  .dump(-1, ' ', false, json::error_handler_t::replace);
    const json back = json::parse(reply);
    if (back.at("code") != proto::code_name(e.code())) fail("error reply lost its code: " + reply);
  } catch (const json::exception& ex) {
    fail(std::string("the error reply is not JSON: ") + ex.what());
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const std::size_t nul = input.find('\0');
  const std::string_view header = input.substr(0, nul);
  const std::string_view body = nul == std::string_view::npos ? "{}" : input.substr(nul + 1);
  try {
    check_accepted(envelope::parse_request(header, body), header);
  } catch (const proto::ProtoError& e) {
    check_refusal(e, header);
  } catch (const std::exception& e) {
    fail_escaped("parse_request", e);
  }
  return 0;
}
