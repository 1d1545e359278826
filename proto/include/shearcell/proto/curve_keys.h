// ZeroMQ CURVE key files, read the same way by shearcelld and the CLI (proto/DAEMON.md,
// "Encryption and authentication"). Keys are libzmq's: Z85 text of 40 characters, made by
// zmq_curve_keypair and checked by zmq_z85_decode / zmq_curve_public; nothing here is crypto.
//
//   keypair file     written by `shearcell keygen --out FILE` with mode 0600:
//                      # comment lines
//                      public=<Z85 public key>
//                      secret=<Z85 secret key>
//   public-key file  FILE.pub next to it: one line "<Z85 public key> <comment>", the form of
//                    an authorized-keys line, so `cat client.key.pub >> authorized_keys` admits
//                    a client
//   authorized keys  one client public key per line, first word of the line, the rest a free
//                    comment; blank lines and lines starting with '#' are skipped
#pragma once

#include <filesystem>
#include <set>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace shearcell::proto {

/// A key file that cannot be read or is malformed; what() names the file (and line) and why.
class KeyError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct CurveKeypair {
  std::string public_key;  ///< Z85, 40 characters
  std::string secret_key;  ///< Z85, 40 characters
};

/// Whether this libzmq was built with CURVE (libsodium): zmq_has("curve").
bool curve_available();

/// 40 characters of the Z85 alphabet that decode to 32 bytes.
bool is_z85_key(std::string_view text);

/// A fresh keypair from zmq_curve_keypair. Throws KeyError when libzmq has no CURVE.
CurveKeypair generate_curve_keypair();

/// The keypair file's text (format above), with a comment line naming `comment`.
std::string keypair_file_text(const CurveKeypair& keys, const std::string& comment);
/// The public-key file's text: "<public key> <comment>\n".
std::string public_key_file_text(const CurveKeypair& keys, const std::string& comment);

/// Reads a keypair file; the secret must give the public key (zmq_curve_public), so that a
/// file edited by hand cannot pair one client's public key with another's secret.
CurveKeypair read_keypair_file(const std::filesystem::path& path);

/// A public key given on a command line: the key itself (40 Z85 characters), or a file holding
/// it (a public-key file, an authorized-keys style line, or a keypair file's public= line).
/// `what` names the option in errors ("--server-key").
std::string read_public_key(const std::string& key_or_file, const std::string& what);

/// Writes FILE (keypair, mode 0600) and FILE.pub (public key, mode 0644). Refuses to replace
/// an existing file unless `overwrite`. Throws KeyError.
void write_keypair_files(const std::filesystem::path& path, const CurveKeypair& keys,
                         bool overwrite);

struct AuthorizedKeys {
  std::set<std::string> keys;         ///< Z85 public keys
  std::vector<std::string> problems;  ///< "FILE:LINE: why", one per line that is not a key
};

/// Parses an authorized-keys text; lines that are not keys are listed in `problems`.
AuthorizedKeys parse_authorized_keys(std::string_view text, const std::string& source);
/// Reads and parses the file; throws KeyError when it cannot be read.
AuthorizedKeys read_authorized_keys(const std::filesystem::path& path);

}  // namespace shearcell::proto
