#include "snapshot_reader.h"

#include <charconv>
#include <cmath>
#include <fstream>
#include <iterator>
#include <map>
#include <string>
#include <string_view>
#include <system_error>
#include <utility>

namespace shearcell::client {

namespace {

namespace fs = std::filesystem;

// One named data array of POINT_DATA or CELL_DATA, flattened (components per tuple).
struct DataArray {
  int components = 1;
  std::vector<double> values;
};
using DataArrays = std::map<std::string, DataArray>;

// Whitespace-separated tokens with line numbers, so that every error can point at a line.
class Tokens {
 public:
  Tokens(std::string text, const fs::path& path) : text_(std::move(text)), path_(path) {}

  // `at_line`: the line the error is on; 0, the line of the last token read.
  [[noreturn]] void fail(const std::string& what, int at_line = 0) const {
    throw SnapshotError(path_.string() + ": line " + std::to_string(at_line ? at_line : line_) +
                        ": " + what);
  }

  // The next whole line, without its newline (the three header lines); `number` is its line.
  std::string line(int& number) {
    number = line_;
    if (pos_ >= text_.size()) fail("unexpected end of file in the header");
    const std::size_t end = std::min(text_.find('\n', pos_), text_.size());
    std::string out = text_.substr(pos_, end - pos_);
    if (!out.empty() && out.back() == '\r') out.pop_back();
    pos_ = end + 1;
    ++line_;
    return out;
  }

  // Empty at the end of the file.
  std::string_view peek() {
    skip_space();
    std::size_t end = pos_;
    while (end < text_.size() && !is_space(text_[end])) ++end;
    return std::string_view(text_).substr(pos_, end - pos_);
  }

  std::string_view next(const char* context) {
    const std::string_view token = peek();
    if (token.empty()) fail(std::string("unexpected end of file in ") + context);
    pos_ += token.size();
    return token;
  }

  void expect(std::string_view word, const char* context) {
    const std::string_view token = next(context);
    if (token != word)
      fail("expected " + std::string(word) + " in " + context + ", found '" + std::string(token) +
           "'");
  }

  double number(const char* context) {
    const std::string_view token = next(context);
    double value = 0;
    const auto [end, error] = std::from_chars(token.data(), token.data() + token.size(), value);
    if (error != std::errc() || end != token.data() + token.size() || !std::isfinite(value))
      fail(std::string("expected a finite number in ") + context + ", found '" +
           std::string(token) + "'");
    return value;
  }

  std::size_t count(const char* context) {
    const std::string_view token = next(context);
    std::size_t value = 0;
    const auto [end, error] = std::from_chars(token.data(), token.data() + token.size(), value);
    if (error != std::errc() || end != token.data() + token.size())
      fail(std::string("expected a non-negative integer in ") + context + ", found '" +
           std::string(token) + "'");
    return value;
  }

 private:
  static bool is_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }
  void skip_space() {
    while (pos_ < text_.size() && is_space(text_[pos_])) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }

  std::string text_;
  const fs::path& path_;
  std::size_t pos_ = 0;
  int line_ = 1;
};

bool is_section(std::string_view token) {
  return token == "POINT_DATA" || token == "CELL_DATA" || token == "POINTS" ||
         token == "VERTICES" || token == "LINES" || token == "POLYGONS" ||
         token == "TRIANGLE_STRIPS";
}

// Attributes of one POINT_DATA or CELL_DATA section of `tuples` tuples, up to the next
// section or the end of the file.
void read_attributes(Tokens& in, std::size_t tuples, const char* section, DataArrays& arrays) {
  while (!in.peek().empty() && !is_section(in.peek())) {
    const std::string keyword(in.next(section));
    if (keyword == "SCALARS" || keyword == "VECTORS" || keyword == "NORMALS") {
      const std::string name(in.next(section));
      in.next(section);  // data type: every value is read as a double
      int components = keyword == "SCALARS" ? 1 : 3;
      if (keyword == "SCALARS" && !in.peek().empty() && in.peek() != "LOOKUP_TABLE")
        components = static_cast<int>(in.count(section));  // optional numComp
      if (keyword == "SCALARS" && in.peek() == "LOOKUP_TABLE") {
        in.next(section);
        in.next(section);
      }
      if (components < 1 || components > 4) in.fail("bad component count of " + name);
      DataArray& array = arrays[name];
      array.components = components;
      array.values.resize(tuples * static_cast<std::size_t>(components));
      const std::string context = std::string(section) + " " + name;
      for (double& v : array.values) v = in.number(context.c_str());
    } else if (keyword == "FIELD") {
      in.next(section);  // field name
      const std::size_t n = in.count(section);
      for (std::size_t a = 0; a < n; ++a) {
        const std::string name(in.next(section));
        DataArray& array = arrays[name];
        array.components = static_cast<int>(in.count(section));
        const std::size_t rows = in.count(section);
        in.next(section);  // data type
        array.values.resize(rows * static_cast<std::size_t>(array.components));
        const std::string context = std::string(section) + " " + name;
        for (double& v : array.values) v = in.number(context.c_str());
      }
    } else {
      in.fail(std::string("unsupported keyword '") + keyword + "' in " + section);
    }
  }
}

// "shearcell snapshot t=... strain=... H=... L=...": the values after "key=".
bool title_value(const std::string& title, const std::string& key, double& value) {
  std::size_t at = 0;
  while ((at = title.find(key + "=", at)) != std::string::npos) {
    if (at == 0 || title[at - 1] == ' ') {
      const char* begin = title.data() + at + key.size() + 1;
      const char* end = title.data() + title.size();
      const char* stop = begin;
      while (stop < end && *stop != ' ') ++stop;
      const auto [parsed_end, error] = std::from_chars(begin, stop, value);
      return error == std::errc() && parsed_end == stop && std::isfinite(value);
    }
    at += key.size();
  }
  return false;
}

// The array `name` with `tuples` tuples of `components`; null if absent and optional.
const DataArray* find_array(const DataArrays& arrays, const std::string& name, std::size_t tuples,
                            int components, bool required, const char* section,
                            const fs::path& path) {
  const auto found = arrays.find(name);
  if (found == arrays.end()) {
    if (!required) return nullptr;
    throw SnapshotError(path.string() + ": no " + section + " array '" + name +
                        "' (truncated, or not written by shearcell?)");
  }
  if (found->second.components != components ||
      found->second.values.size() != tuples * static_cast<std::size_t>(components))
    throw SnapshotError(path.string() + ": " + section + " array '" + name + "' has " +
                        std::to_string(found->second.values.size()) + " values, expected " +
                        std::to_string(tuples) + " x " + std::to_string(components));
  return &found->second;
}

}  // namespace

Snapshot read_vtk_snapshot(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw SnapshotError("snapshot " + path.string() + ": no such file");
  if (fs::is_directory(path, ec))
    throw SnapshotError("snapshot " + path.string() + ": is a directory, not a file");
  std::ifstream file(path, std::ios::binary);
  if (!file) throw SnapshotError("snapshot " + path.string() + ": cannot be opened for reading");
  Tokens in(std::string(std::istreambuf_iterator<char>(file), std::istreambuf_iterator<char>()),
            path);

  int at = 0;
  if (in.line(at).rfind("# vtk DataFile Version", 0) != 0)
    in.fail("not a legacy VTK file (first line is not '# vtk DataFile Version ...')", at);
  const std::string title = in.line(at);
  Snapshot s;
  if (!title_value(title, "L", s.length) || !(s.length > 0))
    in.fail("the title line has no periodic length 'L=...' (not a shearcell snapshot?)", at);
  if (!title_value(title, "H", s.height)) in.fail("the title line has no height 'H=...'", at);
  title_value(title, "t", s.time);
  title_value(title, "strain", s.strain);
  if (in.line(at) != "ASCII") in.fail("only ASCII legacy VTK is supported", at);
  in.expect("DATASET", "the header");
  in.expect("POLYDATA", "the header");

  std::size_t points = 0, vertices = 0;
  bool have_points = false;
  std::vector<std::uint32_t> line_ends;  // 2 per line
  DataArrays point_data, cell_data;
  std::size_t cell_tuples = 0;
  while (!in.peek().empty()) {
    const std::string section(in.next("the data set"));
    if (section == "POINTS") {
      points = in.count("POINTS");
      in.next("POINTS");  // data type
      s.x.resize(points);
      s.y.resize(points);
      for (std::size_t i = 0; i < points; ++i) {
        s.x[i] = in.number("POINTS");
        s.y[i] = in.number("POINTS");
        in.number("POINTS");  // z = 0
      }
      have_points = true;
    } else if (section == "VERTICES" || section == "LINES") {
      if (!have_points) in.fail(section + " before POINTS");
      const char* context = section.c_str();
      const std::size_t cells = in.count(context), size = in.count(context);
      const std::size_t per_cell = section == "VERTICES" ? 1 : 2;
      if (size != cells * (per_cell + 1))
        in.fail(section + " size " + std::to_string(size) + " is not " +
                std::to_string(per_cell + 1) + " x " + std::to_string(cells) + " cells");
      for (std::size_t c = 0; c < cells; ++c) {
        if (in.count(context) != per_cell)
          in.fail(section + " cell " + std::to_string(c) + " does not have " +
                  std::to_string(per_cell) + " point(s)");
        for (std::size_t k = 0; k < per_cell; ++k) {
          const std::size_t index = in.count(context);
          if (index >= points)
            in.fail(section + " cell " + std::to_string(c) + " names point " +
                    std::to_string(index) + " of " + std::to_string(points));
          if (per_cell == 2) line_ends.push_back(static_cast<std::uint32_t>(index));
        }
      }
      if (per_cell == 1) vertices += cells;
    } else if (section == "POINT_DATA") {
      if (in.count("POINT_DATA") != points) in.fail("POINT_DATA count is not the point count");
      read_attributes(in, points, "POINT_DATA", point_data);
    } else if (section == "CELL_DATA") {
      cell_tuples = in.count("CELL_DATA");
      if (cell_tuples != vertices + line_ends.size() / 2)
        in.fail("CELL_DATA count " + std::to_string(cell_tuples) +
                " is not vertices + lines = " + std::to_string(vertices + line_ends.size() / 2));
      read_attributes(in, cell_tuples, "CELL_DATA", cell_data);
    } else {
      in.fail("unsupported section '" + section + "'");
    }
  }
  if (!have_points) throw SnapshotError(path.string() + ": no POINTS (truncated?)");

  auto point_array = [&](const char* name, int components, bool required) {
    return find_array(point_data, name, points, components, required, "POINT_DATA", path);
  };
  const DataArray& velocity = *point_array("velocity", 3, true);
  const DataArray& kind = *point_array("kind", 1, true);
  s.radius = point_array("radius", 1, true)->values;
  const DataArray* omega = point_array("omega", 1, false);
  s.omega = omega ? omega->values : std::vector<double>(points, 0.0);
  s.vx.resize(points);
  s.vy.resize(points);
  s.kind.resize(points);
  for (std::size_t i = 0; i < points; ++i) {
    if (!(s.radius[i] > 0))
      throw SnapshotError(path.string() + ": grain " + std::to_string(i) + " has radius " +
                          std::to_string(s.radius[i]));
    s.vx[i] = velocity.values[3 * i];
    s.vy[i] = velocity.values[3 * i + 1];
    const double k = kind.values[i];
    if (k != 0 && k != 1 && k != 2)
      throw SnapshotError(path.string() + ": grain " + std::to_string(i) + " has kind " +
                          std::to_string(k) + " (expected 0, 1 or 2)");
    s.kind[i] = static_cast<int>(k);
  }

  const std::size_t lines = line_ends.size() / 2;
  if (lines > 0) {
    auto cell_array = [&](const char* name, bool required) {
      return find_array(cell_data, name, cell_tuples, 1, required, "CELL_DATA", path);
    };
    const DataArray& normal = *cell_array("normal_force", true);
    const DataArray* tangential = cell_array("tangential_force", false);
    const DataArray* sliding = cell_array("sliding", false);
    s.contacts.resize(lines);
    for (std::size_t c = 0; c < lines; ++c) {
      SnapshotContact& contact = s.contacts[c];
      contact.i = line_ends[2 * c];
      contact.j = line_ends[2 * c + 1];
      const std::size_t cell = vertices + c;  // vertex cells come first
      contact.normal = normal.values[cell];
      if (tangential) contact.tangential = tangential->values[cell];
      if (sliding) contact.sliding = sliding->values[cell] != 0;
    }
  }
  return s;
}

}  // namespace shearcell::client
