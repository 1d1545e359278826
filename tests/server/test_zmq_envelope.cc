// The ZeroMQ request envelope (server/zmq_envelope.h): what it accepts, and that every refusal
// is a ProtoError with a client's code, never another exception (which the daemon would answer
// as INTERNAL). The cases at the end are inputs the fuzz targets found (fuzz/README.md).
#include <gtest/gtest.h>

#include <string>

#include "shearcell/proto/run.h"
#include "zmq_envelope.h"

namespace shearcell::server::zmq_envelope {
namespace {

using proto::ErrorCode;
using proto::ProtoError;

const std::string kHeader = R"({"protocol": "shearcell/1.0", "type": "get/v1", "seq": 7,
                               "run": "r-3f9a0c1b2d4e"})";

/// The code parse_request refused with; fails the test when it accepted or threw another type.
ErrorCode refusal(const std::string& header, const std::string& body) {
  try {
    parse_request(header, body);
  } catch (const ProtoError& e) {
    return e.code();
  }
  ADD_FAILURE() << "accepted " << header << " / " << body;
  return ErrorCode::internal;
}

TEST(ZmqEnvelope, ReadsTypeSeqRunAndBody) {
  const Request r = parse_request(kHeader, R"({"a": 1})");
  EXPECT_EQ(r.type, "get/v1");
  EXPECT_EQ(r.seq, 7u);
  EXPECT_EQ(r.run, "r-3f9a0c1b2d4e");
  EXPECT_EQ(r.body["a"], 1);
}

TEST(ZmqEnvelope, RefusesMalformedFrames) {
  EXPECT_EQ(refusal("{", "{}"), ErrorCode::invalid_argument);
  EXPECT_EQ(refusal("[]", "{}"), ErrorCode::invalid_argument);
  EXPECT_EQ(refusal(kHeader, "[1]"), ErrorCode::invalid_argument);
  EXPECT_EQ(refusal(R"({"protocol": "shearcell/2.0", "type": "get/v1", "seq": 1})", "{}"),
            ErrorCode::unsupported_version);
  EXPECT_EQ(refusal(R"({"protocol": "shearcell/1.0", "type": "get/v1", "seq": -1})", "{}"),
            ErrorCode::invalid_argument);
}

TEST(ZmqEnvelope, ProtocolVersions) {
  EXPECT_EQ(parse_protocol("shearcell/1.0"), (std::pair{1, 0}));
  EXPECT_EQ(parse_protocol("shearcell/12.345"), (std::pair{12, 345}));
  EXPECT_FALSE(parse_protocol("shearcell/1"));
  EXPECT_FALSE(parse_protocol("shearcell/.1"));
  EXPECT_FALSE(parse_protocol("shearcell/1.-1"));
  EXPECT_FALSE(parse_protocol("other/1.0"));
}

// Found by fuzz/control_patch.cc and fuzz/zmq_envelope.cc: a number no double holds is valid
// JSON syntax, and nlohmann's out_of_range escaped the reader.
TEST(ZmqEnvelope, NumberOverflowIsInvalidArgument) {
  EXPECT_EQ(refusal(R"({"protocol": "shearcell/1.0", "type": "get/v1", "seq": 1e999})", "{}"),
            ErrorCode::invalid_argument);
  EXPECT_EQ(refusal(kHeader, R"({"control": {"pressure": 1e999}})"), ErrorCode::invalid_argument);
  EXPECT_EQ(refusal(kHeader, R"({"x": -1e999})"), ErrorCode::invalid_argument);
  try {
    parse_frame_json("1e999", "body");
    FAIL() << "accepted 1e999";
  } catch (const ProtoError& e) {
    EXPECT_EQ(std::string(e.what()).rfind("body: ", 0), 0u) << e.what();
  }
}

// A version whose digits overflow an int: std::stoi's out_of_range escaped.
TEST(ZmqEnvelope, VersionOverflowIsMalformed) {
  EXPECT_FALSE(parse_protocol("shearcell/9999999999.0"));
  EXPECT_FALSE(parse_protocol("shearcell/1.9999999999"));
  EXPECT_EQ(refusal(R"({"protocol": "shearcell/2147483648.0", "type": "get/v1", "seq": 1})", "{}"),
            ErrorCode::invalid_argument);
}

TEST(ZmqEnvelope, HeaderEchoNeverThrows) {
  Request r;
  read_header_echo(R"({"type": "get/v1", "seq": 1e999})", r);
  read_header_echo("\xff\xfe", r);
  read_header_echo(R"({"type": "get/v1", "seq": 3})", r);
  EXPECT_EQ(r.type, "get/v1");
  EXPECT_EQ(r.seq, 3u);
}

}  // namespace
}  // namespace shearcell::server::zmq_envelope
