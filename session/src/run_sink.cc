#include "shearcell/session/run_sink.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

namespace shearcell::session {

namespace fs = std::filesystem;

namespace {

std::string why() { return std::strerror(errno); }

void write_all(int fd, const std::string& content, const fs::path& path) {
  std::size_t written = 0;
  while (written < content.size()) {
    const ssize_t n = ::write(fd, content.data() + written, content.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const std::string reason = why();
      ::close(fd);
      throw SinkError("cannot write " + path.string() + ": " + reason);
    }
    written += static_cast<std::size_t>(n);
  }
}

}  // namespace

void write_file_atomically(const fs::path& path, const std::string& content) {
  const fs::path temporary = path.string() + ".tmp";
  const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw SinkError("cannot write " + temporary.string() + ": " + why());
  write_all(fd, content, temporary);
  if (::fsync(fd) != 0 || ::close(fd) != 0)
    throw SinkError("cannot flush " + temporary.string() + ": " + why());
  std::error_code ec;
  fs::rename(temporary, path, ec);
  if (ec) throw SinkError("cannot rename " + temporary.string() + ": " + ec.message());
}

DirectorySink::DirectorySink(fs::path directory) : directory_(std::move(directory)) {
  std::error_code ec;
  fs::create_directories(directory_, ec);
  if (ec)
    throw SinkError("cannot create output directory " + directory_.string() + ": " + ec.message());
}

std::optional<std::string> DirectorySink::read(const std::string& name) const {
  std::ifstream in(directory_ / name, std::ios::binary);
  if (!in) return std::nullopt;
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

void DirectorySink::write(const std::string& name, const std::string& content) {
  write_file_atomically(directory_ / name, content);
}

void DirectorySink::append_control(const nlohmann::json& record) {
  const fs::path path = directory_ / "control.log";
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) throw SinkError("cannot append to " + path.string() + ": " + why());
  write_all(fd, record.dump() + "\n", path);
  if (::fsync(fd) != 0 || ::close(fd) != 0)
    throw SinkError("cannot flush " + path.string() + ": " + why());
}

void DirectorySink::clear_control() {
  std::error_code ec;
  fs::remove(directory_ / "control.log", ec);
  if (ec) throw SinkError("cannot remove " + (directory_ / "control.log").string() + ": " + ec.message());
}

std::vector<nlohmann::json> DirectorySink::control_records() const {
  std::vector<nlohmann::json> out;
  const auto text = read("control.log");
  if (!text) return out;
  std::istringstream lines(*text);
  for (std::string line; std::getline(lines, line);) {
    if (lines.eof() && !text->empty() && text->back() != '\n') break;  // torn last line
    if (line.empty()) continue;
    try {
      out.push_back(nlohmann::json::parse(line));
    } catch (const nlohmann::json::exception& e) {
      throw SinkError((directory_ / "control.log").string() + ": line " +
                      std::to_string(out.size() + 1) + " is not JSON: " + e.what());
    }
  }
  return out;
}

}  // namespace shearcell::session
