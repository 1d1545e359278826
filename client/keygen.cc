#include "keygen.h"

#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli_output.h"
#include "daemon_client.h"
#include "shearcell/proto/curve_keys.h"

namespace shearcell::client {

int run_keygen(const KeygenOptions& options) {
  if (!proto::curve_available()) {
    print_error("keygen: this libzmq was built without CURVE (libsodium)", kExitBadArguments);
    return kExitBadArguments;
  }
  proto::CurveKeypair keys;
  try {
    keys = proto::generate_curve_keypair();
    proto::write_keypair_files(options.out, keys, options.force);
  } catch (const proto::KeyError& e) {
    print_error(e.what(), kExitIo);
    return kExitIo;
  }
  const std::string pub = options.out + ".pub";
  if (options.output == "json") {
    std::printf("%s\n", nlohmann::json({{"public_key", keys.public_key},
                                        {"keypair_file", options.out},
                                        {"public_key_file", pub}})
                            .dump()
                            .c_str());
  } else {
    std::printf("%s\n", keys.public_key.c_str());
    std::fprintf(stderr, "wrote %s (keypair, mode 0600) and %s (public key)\n", options.out.c_str(),
                 pub.c_str());
  }
  return kExitOk;
}

}  // namespace shearcell::client
