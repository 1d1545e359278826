// Fuzz target: the scene reader, as the CLI reaches it (load_scene_file: bytes of a file) and
// as the daemon does (parse_create_request: the JSON body of POST /v1/runs and submit/v1).
//
// Invariants, each an abort when broken:
//  - load_scene_file returns a Scene or throws SceneError (scene.h); nothing else escapes.
//  - parse_create_request of the same document returns or throws ProtoError(invalid_argument)
//    (run.h), and for a bare scene agrees with load_scene_file: the same scene, or both refuse.
//  - an accepted scene reads back unchanged from the text of scene_to_json
//    (scene.h: parse_scene(scene_to_json(s)) == s).
#include <unistd.h>

#include <cstdint>
#include <optional>
#include <cstdlib>
#include <string>
#include <string_view>

#include "fuzz_check.h"
#include "shearcell/proto/run.h"
#include "shearcell/proto/scene.h"

using nlohmann::json;
using shearcell::fuzz::fail;
using shearcell::fuzz::fail_escaped;
namespace proto = shearcell::proto;

namespace {

// One scratch file per process, rewritten for every input: load_scene_file reads a path. It is
// unlinked at once and read through /proc/self/fd, so that a crash leaves nothing behind.
std::string scratch_path;
int scratch_fd = -1;

void write_scratch(const std::uint8_t* data, std::size_t size) {
  if (ftruncate(scratch_fd, 0) != 0 || pwrite(scratch_fd, data, size, 0) != ssize_t(size)) {
    fail("cannot write the scratch file " + scratch_path);
  }
}

// Through the text, the way a scene travels (summary.json, run.json, the CLI's files): it
// also catches numbers that do not survive their own formatting.
void check_round_trip(const proto::Scene& scene) {
  std::string written;
  try {
    written = proto::scene_to_json(scene).dump();
    if (!(proto::parse_scene(json::parse(written)) == scene)) {
      fail("an accepted scene reads back as another: " + written);
    }
  } catch (const std::exception& e) {
    fail(std::string("an accepted scene does not read back: ") + e.what() + ": " + written);
  }
}

// The daemon's reading of the same document. `loaded`: what load_scene_file made of it.
void check_create_request(const json& document, const std::optional<proto::Scene>& loaded) {
  // Labels or request_id may be refused in a wrapped body whose scene is fine, and its scene
  // is not the document: only a bare scene has an answer to agree with.
  const bool bare = !(document.is_object() &&
                      (document.contains("scene") || document.contains("labels") ||
                       document.contains("request_id")));
  try {
    const proto::CreateRequest request = proto::parse_create_request(document);
    if (bare && !loaded) fail("parse_create_request accepted a scene load_scene_file refuses");
    if (bare && !(request.scene == *loaded)) {
      fail("parse_create_request and load_scene_file read different scenes");
    }
    if (!bare) check_round_trip(request.scene);
  } catch (const proto::ProtoError& e) {
    if (e.code() != proto::ErrorCode::invalid_argument) {
      fail(std::string("parse_create_request refused with code ") +
           std::string(proto::code_name(e.code())) + ": " + e.what());
    }
    if (bare && loaded) fail(std::string("only parse_create_request refused: ") + e.what());
  } catch (const std::exception& e) {
    fail_escaped("parse_create_request", e);
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  const char* tmp = std::getenv("TMPDIR");
  std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/shearcell-fuzz-XXXXXX";
  scratch_fd = mkstemp(pattern.data());
  if (scratch_fd < 0) fail("cannot create a scratch file like " + pattern);
  unlink(pattern.c_str());
  scratch_path = "/proc/self/fd/" + std::to_string(scratch_fd);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  write_scratch(data, size);
  std::optional<proto::Scene> loaded;
  try {
    loaded = proto::load_scene_file(scratch_path);
  } catch (const proto::SceneError&) {
  } catch (const std::exception& e) {
    fail_escaped("load_scene_file", e);
  }
  if (loaded) check_round_trip(*loaded);

  // The daemon parses the body as JSON first (rest_api.cc, zmq_envelope.cc); only documents
  // reach parse_create_request.
  json document;
  try {
    document = json::parse(std::string_view(reinterpret_cast<const char*>(data), size));
  } catch (const json::exception&) {
    return 0;
  }
  check_create_request(document, loaded);
  return 0;
}
