// `shearcell keygen --out FILE`: a CURVE keypair for ZeroMQ (libzmq's zmq_curve_keypair),
// written as FILE (public= and secret=, mode 0600) and FILE.pub (the public key, one line: what
// the daemon's --curve-authorized-keys lists, or what a client's --server-key names). The
// public key is printed too. Format: proto/include/shearcell/proto/curve_keys.h.
#pragma once

#include <string>

namespace shearcell::client {

struct KeygenOptions {
  std::string out;
  bool force = false;            ///< replace FILE and FILE.pub
  std::string output = "table";  ///< json: {"public_key", "keypair_file", "public_key_file"}
};

/// Exit codes: 0 written, 2 no CURVE in this libzmq, 4 a file could not be written (or
/// exists, without --force).
int run_keygen(const KeygenOptions& options);

}  // namespace shearcell::client
