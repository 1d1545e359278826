// The one binary form of every part of a checkpoint (the simulation, the runner, the
// observables' sums, the steady-state monitor): little-endian fixed-width fields (a field is
// as wide as its C++ type; bool one byte), lengths as u64 before strings and vectors, and one
// 64-bit checksum for the parts that carry one. Readers check every length against what is
// left, so a truncated or corrupt checkpoint is a CheckpointError, never a crash.
#pragma once

#include <bit>
#include <cstdint>
#include <cstring>
#include <istream>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "shearcell/core/checkpoint.h"

namespace shearcell::bytes {

/// FNV-1a 64 of `bytes` (the checksum of the framed parts).
inline std::uint64_t checksum(std::string_view bytes) {
  std::uint64_t hash = 1469598103934665603ull;
  for (unsigned char c : bytes) hash = (hash ^ c) * 1099511628211ull;
  return hash;
}

template <typename T>
concept Scalar = std::is_arithmetic_v<T> || std::is_enum_v<T>;

/// The unsigned integer of T's width holding T's bits.
template <Scalar T>
auto bits_of(T v) {
  if constexpr (std::is_enum_v<T>) {
    return bits_of(static_cast<std::underlying_type_t<T>>(v));
  } else if constexpr (sizeof(T) == 1) {
    return std::bit_cast<std::uint8_t>(v);
  } else if constexpr (sizeof(T) == 2) {
    return std::bit_cast<std::uint16_t>(v);
  } else if constexpr (sizeof(T) == 4) {
    return std::bit_cast<std::uint32_t>(v);
  } else {
    static_assert(sizeof(T) == 8);
    return std::bit_cast<std::uint64_t>(v);
  }
}

class Writer {
 public:
  void unsigned_le(std::uint64_t value, std::size_t width) {
    for (std::size_t i = 0; i < width; ++i)
      bytes_.push_back(static_cast<char>((value >> (8 * i)) & 0xff));
  }
  template <Scalar T>
  void operator()(const T& v) {
    if constexpr (std::is_same_v<T, bool>)
      unsigned_le(v ? 1 : 0, 1);
    else
      unsigned_le(static_cast<std::uint64_t>(bits_of(v)), sizeof(T));
  }
  void operator()(const std::string& v) {
    unsigned_le(v.size(), 8);
    bytes_ += v;
  }
  template <Scalar T>
  void operator()(const std::vector<T>& values) {
    unsigned_le(values.size(), 8);
    if constexpr (std::endian::native == std::endian::little && !std::is_same_v<T, bool>) {
      bytes_.append(reinterpret_cast<const char*>(values.data()), values.size() * sizeof(T));
    } else {
      for (const T& v : values) (*this)(v);
    }
  }
  template <typename T>
  void operator()(const std::vector<T>& values) {
    unsigned_le(values.size(), 8);
    for (const T& v : values) (*this)(v);
  }
  /// A vector whose length is state: written as any vector (the reader bounds it).
  void bounded(const std::vector<double>& values, std::uint64_t) { (*this)(values); }
  void raw(std::string_view bytes) { bytes_ += bytes; }
  const std::string& bytes() const { return bytes_; }

 private:
  std::string bytes_;
};

/// Bytes from a string (a framed part's payload)...
class StringSource {
 public:
  explicit StringSource(std::string_view bytes) : bytes_(bytes) {}
  bool take(char* out, std::size_t n) {
    if (n > bytes_.size() - offset_) return false;
    std::memcpy(out, bytes_.data() + offset_, n);
    offset_ += n;
    return true;
  }
  std::uint64_t remaining() const { return bytes_.size() - offset_; }

 private:
  std::string_view bytes_;
  std::size_t offset_ = 0;
};

/// ... or straight from the checkpoint's stream (the parts without a frame).
class StreamSource {
 public:
  explicit StreamSource(std::istream& in) : in_(in) {}
  bool take(char* out, std::size_t n) {
    return static_cast<bool>(in_.read(out, static_cast<std::streamsize>(n)));
  }
  std::uint64_t remaining() const { return std::uint64_t{1} << 40; }  // unknown: a bound

 private:
  std::istream& in_;
};

/// Reads what Writer wrote. `what` names the part in errors ("steady-state checkpoint").
/// With `fixed_vectors`, a vector keeps the size it has (sized from the configuration before
/// the state is read): a stored length that differs means the state is not that
/// configuration's.
template <typename Source>
class Reader {
 public:
  Reader(Source source, std::string what, bool fixed_vectors = false)
      : source_(std::move(source)), what_(std::move(what)), fixed_vectors_(fixed_vectors) {}

  std::uint64_t unsigned_le(std::size_t width) {
    unsigned char buffer[8] = {};
    if (width > 8 || !source_.take(reinterpret_cast<char*>(buffer), width)) fail("is truncated");
    std::uint64_t value = 0;
    for (std::size_t i = 0; i < width; ++i) value |= std::uint64_t{buffer[i]} << (8 * i);
    return value;
  }
  template <Scalar T>
  void operator()(T& v) {
    const std::uint64_t raw = unsigned_le(sizeof(T));
    if constexpr (std::is_same_v<T, bool>) {
      v = raw != 0;
    } else {
      using Bits = decltype(bits_of(v));
      const auto b = static_cast<Bits>(raw);
      if constexpr (std::is_enum_v<T>)
        v = static_cast<T>(std::bit_cast<std::underlying_type_t<T>>(b));
      else
        v = std::bit_cast<T>(b);
    }
  }
  void operator()(std::string& v) {
    const std::uint64_t n = unsigned_le(8);
    if (n > source_.remaining() || n > (std::uint64_t{1} << 20)) fail("is corrupt (string length)");
    v.resize(static_cast<std::size_t>(n));
    if (n > 0 && !source_.take(v.data(), v.size())) fail("is truncated");
  }
  template <typename T>
  void operator()(std::vector<T>& values) {
    const std::uint64_t n = unsigned_le(8);
    if (fixed_vectors_) {
      if (n != values.size()) fail("does not match its configuration");
    } else {
      if (n > source_.remaining() / (Scalar<T> ? sizeof(T) : 1)) fail("is truncated");
      values.resize(static_cast<std::size_t>(n));
    }
    for (T& v : values) (*this)(v);
  }
  /// A vector whose length is state, not configuration: at most `max` elements.
  void bounded(std::vector<double>& values, std::uint64_t max) {
    const std::uint64_t n = unsigned_le(8);
    if (n > max || n * 8 > source_.remaining()) fail("is corrupt (stored samples)");
    values.resize(static_cast<std::size_t>(n));
    for (double& v : values) (*this)(v);
  }
  bool at_end() const { return source_.remaining() == 0; }
  [[noreturn]] void fail(const std::string& why) const { throw CheckpointError(what_ + " " + why); }

 private:
  Source source_;
  std::string what_;
  bool fixed_vectors_;
};

}  // namespace shearcell::bytes
