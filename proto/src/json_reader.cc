#include "shearcell/proto/json_reader.h"

#include <optional>
#include <vector>

namespace shearcell::proto {

namespace {

// nlohmann's DOM builder, plus the path of the value being read, so that an error can name
// it. Every event is forwarded; the path is only turned into text when something goes wrong.
template <typename json>
class PathTrackingSax {
 public:
  using number_integer_t = typename json::number_integer_t;
  using number_unsigned_t = typename json::number_unsigned_t;
  using number_float_t = typename json::number_float_t;
  using binary_t = typename json::binary_t;

  explicit PathTrackingSax(json& result) : dom_(result, /*allow_exceptions=*/false) {}

  bool null() { return scalar(dom_.null()); }
  bool boolean(bool v) { return scalar(dom_.boolean(v)); }
  bool number_integer(number_integer_t v) { return scalar(dom_.number_integer(v)); }
  bool number_unsigned(number_unsigned_t v) { return scalar(dom_.number_unsigned(v)); }
  bool number_float(number_float_t v, const std::string& s) {
    return scalar(dom_.number_float(v, s));
  }
  bool string(std::string& v) { return scalar(dom_.string(v)); }
  bool binary(binary_t& v) { return scalar(dom_.binary(v)); }
  bool start_object(std::size_t n) { return open(true) && dom_.start_object(n); }
  bool key(std::string& k) {
    frames_.back().key = k;
    return dom_.key(k);
  }
  bool end_object() { return close(dom_.end_object()); }
  bool start_array(std::size_t n) { return open(false) && dom_.start_array(n); }
  bool end_array() { return close(dom_.end_array()); }

  bool parse_error(std::size_t position, const std::string& token,
                   const nlohmann::detail::exception& e) {
    const std::string where = path();
    const std::string prefix = where.empty() ? "" : where + ": ";
    if (e.id == 406) {  // out_of_range: number overflow
      error_.emplace(prefix + "the number " + token +
                         " is beyond the range of a double (about 1.8e308)",
                     where, position);
    } else {
      std::string detail = e.what();  // "[json.exception.parse_error.101] parse error at ..."
      if (const auto end = detail.find("] "); detail.starts_with("[json.") && end != detail.npos)
        detail.erase(0, end + 2);
      error_.emplace("malformed JSON: syntax error at byte " + std::to_string(position) + ": " +
                         detail,
                     "", position);
    }
    return false;
  }

  const std::optional<JsonTextError>& error() const { return error_; }

 private:
  struct Frame {
    bool object;
    std::string key;
    std::size_t index = 0;  // arrays: the values read so far, i.e. the current one's index
  };

  bool scalar(bool ok) {
    if (!frames_.empty() && !frames_.back().object) ++frames_.back().index;
    return ok;
  }
  bool open(bool object) {
    if (frames_.size() >= kMaxJsonDepth) {
      const std::string where = path();
      error_.emplace((where.empty() ? "" : where + ": ") + "nested deeper than " +
                         std::to_string(kMaxJsonDepth) + " levels",
                     where, 0);
      return false;
    }
    frames_.push_back({object, {}, 0});
    return true;
  }
  bool close(bool ok) {
    frames_.pop_back();
    return scalar(ok);
  }
  std::string path() const {
    std::string out;
    for (const Frame& f : frames_) {
      if (f.object) {
        if (f.key.empty() && &f == &frames_.back()) break;  // before the first key
        out += (out.empty() ? "" : ".") + f.key;
      } else {
        out += "[" + std::to_string(f.index) + "]";
      }
    }
    return out;
  }

  nlohmann::detail::json_sax_dom_parser<json> dom_;
  std::vector<Frame> frames_;
  std::optional<JsonTextError> error_;
};

template <typename json>
json parse(std::string_view text) {
  json result;
  PathTrackingSax<json> sax(result);
  const bool ok = json::sax_parse(text.begin(), text.end(), &sax, json::input_format_t::json,
                                  /*strict=*/true);
  if (sax.error()) throw *sax.error();
  if (!ok) throw JsonTextError("malformed JSON", "", 0);  // not reached: every failure is named
  return result;
}

}  // namespace

nlohmann::json parse_json_text(std::string_view text) { return parse<nlohmann::json>(text); }

nlohmann::ordered_json parse_ordered_json_text(std::string_view text) {
  return parse<nlohmann::ordered_json>(text);
}

}  // namespace shearcell::proto
