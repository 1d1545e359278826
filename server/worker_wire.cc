#include "worker_wire.h"

#include <sys/random.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace shearcell::server::wire {

void send(zmq::socket_t& socket, const std::string& type, const nlohmann::json& body) {
  const std::string text = body.dump();
  socket.send(zmq::buffer(type), zmq::send_flags::sndmore);
  socket.send(zmq::buffer(text), zmq::send_flags::none);
}

std::optional<Message> parse(const zmq::message_t& type, const zmq::message_t& body) {
  Message m;
  m.type = type.to_string();
  if (m.type.empty() || m.type.size() > 32) return std::nullopt;
  m.body = nlohmann::json::parse(body.to_string_view(), nullptr, /*allow_exceptions=*/false);
  if (!m.body.is_object()) return std::nullopt;
  return m;
}

std::string new_secret() {
  unsigned char bytes[32];
  std::size_t got = 0;
  while (got < sizeof bytes) {
    const ssize_t n = ::getrandom(bytes + got, sizeof bytes - got, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw std::runtime_error(std::string("getrandom: ") + std::strerror(errno));
    got += static_cast<std::size_t>(n);
  }
  return hex(std::string_view(reinterpret_cast<const char*>(bytes), sizeof bytes));
}

std::string hex(std::string_view bytes) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(2 * bytes.size());
  for (const char c : bytes) {
    const auto b = static_cast<unsigned char>(c);
    out += kHex[b >> 4];
    out += kHex[b & 0xf];
  }
  return out;
}

}  // namespace shearcell::server::wire
