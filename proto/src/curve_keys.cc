#include "shearcell/proto/curve_keys.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zmq.h>

#include <array>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

namespace shearcell::proto {
namespace {

constexpr std::size_t kZ85KeyLength = 40;

std::string trim(std::string_view s) {
  const auto first = s.find_first_not_of(" \t\r");
  if (first == std::string_view::npos) return "";
  const auto last = s.find_last_not_of(" \t\r");
  return std::string(s.substr(first, last - first + 1));
}

std::string read_file(const std::filesystem::path& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    throw KeyError(what + path.string() + ": cannot read the file (" + std::strerror(errno) + ")");
  }
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

void write_file(const std::filesystem::path& path, const std::string& text, mode_t mode,
                bool overwrite) {
  const int flags = O_WRONLY | O_CREAT | O_CLOEXEC | (overwrite ? O_TRUNC : O_EXCL);
  const int fd = ::open(path.c_str(), flags, mode);
  if (fd < 0) {
    throw KeyError(path.string() + ": cannot write the file (" + std::strerror(errno) +
                   (errno == EEXIST ? "; give --force to replace it" : "") + ")");
  }
  // open()'s mode is filtered by the umask and ignored for an existing file: set it outright,
  // before the secret goes in.
  bool ok = ::fchmod(fd, mode) == 0;
  std::size_t done = 0;
  while (ok && done < text.size()) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    ok = n > 0;
    if (ok) done += static_cast<std::size_t>(n);
  }
  const int saved = errno;
  ok = (::close(fd) == 0) && ok;
  if (!ok) {
    throw KeyError(path.string() + ": cannot write the file (" + std::strerror(saved) + ")");
  }
}

}  // namespace

bool curve_available() { return zmq_has("curve") == 1; }

bool is_z85_key(std::string_view text) {
  if (text.size() != kZ85KeyLength) return false;
  const std::string copy(text);
  std::array<std::uint8_t, 32> bytes{};
  return zmq_z85_decode(bytes.data(), copy.c_str()) != nullptr;
}

CurveKeypair generate_curve_keypair() {
  if (!curve_available()) {
    throw KeyError("this libzmq was built without CURVE (libsodium): cannot make keys");
  }
  std::array<char, kZ85KeyLength + 1> pub{}, sec{};
  if (zmq_curve_keypair(pub.data(), sec.data()) != 0) {
    throw KeyError(std::string("zmq_curve_keypair failed: ") + zmq_strerror(zmq_errno()));
  }
  return {std::string(pub.data()), std::string(sec.data())};
}

std::string keypair_file_text(const CurveKeypair& keys, const std::string& comment) {
  return "# shearcell CURVE keypair (ZeroMQ Z85)" + (comment.empty() ? "" : ": " + comment) +
         "\n# The secret key: keep this file private (mode 0600); share only the .pub file.\n"
         "public=" +
         keys.public_key + "\nsecret=" + keys.secret_key + "\n";
}

std::string public_key_file_text(const CurveKeypair& keys, const std::string& comment) {
  return keys.public_key + (comment.empty() ? "" : " " + comment) + "\n";
}

CurveKeypair read_keypair_file(const std::filesystem::path& path) {
  const std::string text = read_file(path, "");
  CurveKeypair keys;
  std::istringstream lines(text);
  std::string line;
  for (int number = 1; std::getline(lines, line); ++number) {
    const std::string t = trim(line);
    if (t.empty() || t[0] == '#') continue;
    const std::string where = path.string() + ":" + std::to_string(number) + ": ";
    const auto eq = t.find('=');
    const std::string name = eq == std::string::npos ? t : trim(t.substr(0, eq));
    if (is_z85_key(t.substr(0, t.find_first_of(" \t")))) {
      throw KeyError(where +
                     "a public key alone (a .pub file?); the keypair file of `shearcell "
                     "keygen` is needed, with its secret= line");
    }
    if (eq == std::string::npos || (name != "public" && name != "secret")) {
      throw KeyError(where +
                     "expected public=KEY or secret=KEY (a keypair file of `shearcell "
                     "keygen`)");
    }
    const std::string value = trim(t.substr(eq + 1));
    if (!is_z85_key(value)) {
      throw KeyError(where + name + ": not a CURVE key (40 Z85 characters), got " +
                     std::to_string(value.size()) + " characters");
    }
    (name == "public" ? keys.public_key : keys.secret_key) = value;
  }
  if (keys.secret_key.empty()) {
    throw KeyError(path.string() +
                   ": no secret= line (is this a .pub file? a keypair file of "
                   "`shearcell keygen` is needed)");
  }
  std::array<char, kZ85KeyLength + 1> derived{};
  if (zmq_curve_public(derived.data(), keys.secret_key.c_str()) != 0) {
    throw KeyError(path.string() + ": cannot derive the public key (" + zmq_strerror(zmq_errno()) +
                   ")");
  }
  if (keys.public_key.empty()) keys.public_key = derived.data();
  if (keys.public_key != derived.data()) {
    throw KeyError(path.string() + ": the public key is not the secret key's");
  }
  return keys;
}

std::string read_public_key(const std::string& key_or_file, const std::string& what) {
  if (is_z85_key(key_or_file)) return key_or_file;
  std::error_code ec;
  if (!std::filesystem::exists(key_or_file, ec)) {
    throw KeyError(what + ": \"" + key_or_file +
                   "\" is neither a CURVE public key (40 Z85 characters) nor a file");
  }
  const std::string text = read_file(key_or_file, what + ": ");
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    std::string t = trim(line);
    if (t.empty() || t[0] == '#') continue;
    if (t.rfind("secret=", 0) == 0) continue;
    if (t.rfind("public=", 0) == 0) t = trim(t.substr(7));
    const std::string word = t.substr(0, t.find_first_of(" \t"));
    if (is_z85_key(word)) return word;
    break;
  }
  throw KeyError(what + ": " + key_or_file +
                 ": no CURVE public key in the file (expected a .pub file of `shearcell keygen`)");
}

void write_keypair_files(const std::filesystem::path& path, const CurveKeypair& keys,
                         bool overwrite) {
  const std::string comment = path.filename().string();
  const std::filesystem::path pub = path.string() + ".pub";
  if (!overwrite) {
    std::error_code ec;
    for (const auto& p : {path, pub}) {
      if (std::filesystem::exists(p, ec)) {
        throw KeyError(p.string() + ": exists already (give --force to replace it)");
      }
    }
  }
  write_file(path, keypair_file_text(keys, comment), 0600, overwrite);
  write_file(pub, public_key_file_text(keys, comment), 0644, overwrite);
}

// A Z85 key never starts with '#': its first digit is at most 82 (2^32 / 85^4 < 83), and '#'
// is digit 84, so a comment line cannot be a key.
AuthorizedKeys parse_authorized_keys(std::string_view text, const std::string& source) {
  AuthorizedKeys out;
  std::istringstream lines{std::string(text)};
  std::string line;
  for (int number = 1; std::getline(lines, line); ++number) {
    const std::string t = trim(line);
    if (t.empty() || t[0] == '#') continue;
    const std::string word = t.substr(0, t.find_first_of(" \t"));
    if (is_z85_key(word)) {
      out.keys.insert(word);
    } else {
      out.problems.push_back(source + ":" + std::to_string(number) +
                             ": not a CURVE public key (40 Z85 characters first on the line)");
    }
  }
  return out;
}

AuthorizedKeys read_authorized_keys(const std::filesystem::path& path) {
  return parse_authorized_keys(read_file(path, ""), path.string());
}

}  // namespace shearcell::proto
