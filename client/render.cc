// Drawing is done in the simulation's own units: one Cairo user unit is one mean grain
// diameter, y up, so force widths and outlines are written as lengths in d. The picture is
// the periodic box [0, L] clipped, and everything near its edges is drawn three times
// (shifted by -L, 0, +L): a grain that crosses x = 0 shows on both sides, and a contact
// across the boundary becomes two half-segments, each leaving the box on its own side,
// rather than a line across the whole picture.
#include "cli_output.h"
#include "render.h"

#include <nlohmann/json.hpp>

#include <cairo-svg.h>
#include <cairo.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <memory>
#include <numbers>
#include <stdexcept>
#include <string>
#include <utility>

#include "output_writers.h"

namespace shearcell::client {

namespace {

namespace fs = std::filesystem;

struct Color {
  double r, g, b;
};

// Moreland's "cool to warm" diverging map (matplotlib's coolwarm), sampled at 9 points:
// white in the middle of the layer, blue at the fixed wall, red at the moving one. Its ends
// stay light enough for the black force segments on top to read.
Color coolwarm(double t) {
  static constexpr std::array<std::array<double, 3>, 9> kStops = {{{59, 76, 192},
                                                                   {98, 130, 234},
                                                                   {141, 176, 254},
                                                                   {184, 208, 249},
                                                                   {221, 221, 221},
                                                                   {245, 196, 173},
                                                                   {244, 154, 123},
                                                                   {222, 96, 77},
                                                                   {180, 4, 38}}};
  t = std::clamp(t, 0.0, 1.0) * (kStops.size() - 1);
  const std::size_t k = std::min<std::size_t>(static_cast<std::size_t>(t), kStops.size() - 2);
  const double f = t - static_cast<double>(k);
  auto mix = [&](int c) { return ((1 - f) * kStops[k][c] + f * kStops[k + 1][c]) / 255.0; };
  return {mix(0), mix(1), mix(2)};
}

constexpr Color kGrainFill{0.86, 0.86, 0.86};
constexpr Color kOutline{0.2, 0.2, 0.2};
constexpr Color kWall{0, 0, 0};
constexpr Color kForce{0, 0, 0};
constexpr double kMargin = 0.5;         // around the box, in d
constexpr double kOutlineWidth = 0.03;  // in d, but never under kMinimumLinePixels
constexpr double kMinimumLinePixels = 0.7;
constexpr int kMaximumPixels = 16384;  // either side; a 16k x 16k ARGB image is 1 GiB

void set_color(cairo_t* cr, Color c) { cairo_set_source_rgb(cr, c.r, c.g, c.b); }

double wrap(double x, double length) { return x - length * std::floor(x / length); }

// The velocity range of the map: the walls' own velocities (0 and V), or the flowing grains'
// range when both walls are at rest (a snapshot taken at the start of the compression).
std::pair<double, double> velocity_range(const Snapshot& s) {
  double fixed = 0, moving = 0;
  std::size_t moving_count = 0;
  for (std::size_t i = 0; i < s.size(); ++i)
    if (s.kind[i] == 2) {
      moving += s.vx[i];
      ++moving_count;
    }
  if (moving_count > 0) moving /= static_cast<double>(moving_count);
  if (std::abs(moving - fixed) > 1e-12) return {fixed, moving};
  double low = 0, high = 0;
  bool first = true;
  for (std::size_t i = 0; i < s.size(); ++i)
    if (s.kind[i] == 0) {
      low = first ? s.vx[i] : std::min(low, s.vx[i]);
      high = first ? s.vx[i] : std::max(high, s.vx[i]);
      first = false;
    }
  return {low, high};
}

void draw_grains(cairo_t* cr, const Snapshot& s, const RenderOptions& options, double outline) {
  const auto [v_low, v_high] = velocity_range(s);
  const double v_span = v_high - v_low;
  const double shifts[] = {-s.length, 0.0, s.length};
  cairo_set_line_width(cr, outline);
  for (std::size_t i = 0; i < s.size(); ++i) {
    const double x = wrap(s.x[i], s.length), r = s.radius[i];
    const bool wall = s.kind[i] != 0;
    Color fill = wall ? kWall : kGrainFill;
    if (!wall && options.coloring == GrainColoring::velocity)
      fill = coolwarm(v_span != 0 ? (s.vx[i] - v_low) / v_span : 0.5);
    for (double shift : shifts) {
      const double cx = x + shift;
      if (cx + r <= 0 || cx - r >= s.length) continue;
      cairo_new_path(cr);
      cairo_arc(cr, cx, s.y[i], r, 0, 2 * std::numbers::pi);
      set_color(cr, fill);
      if (wall) {
        cairo_fill(cr);
        continue;
      }
      cairo_fill_preserve(cr);
      set_color(cr, kOutline);
      cairo_stroke(cr);
    }
  }
}

void draw_forces(cairo_t* cr, const Snapshot& s, const RenderOptions& options, double thinnest) {
  double scale = options.force_scale;
  if (scale <= 0)
    for (const SnapshotContact& c : s.contacts) scale = std::max(scale, c.normal);
  if (scale <= 0) return;  // no compressive contact
  const double shifts[] = {-s.length, 0.0, s.length};
  set_color(cr, kForce);
  cairo_set_line_cap(cr, CAIRO_LINE_CAP_BUTT);
  for (const SnapshotContact& c : s.contacts) {
    if (c.normal <= 0) continue;  // an attractive viscous force has no width to show
    const double width = options.max_line_width * c.normal / scale;
    if (width < 0.05 * thinnest) continue;  // invisible at this resolution
    const double xi = wrap(s.x[c.i], s.length);
    // Minimum image of r_j - r_i along x, as MeasuredContact::branch_x.
    double dx = wrap(s.x[c.j], s.length) - xi;
    if (dx > s.length / 2) dx -= s.length;
    if (dx < -s.length / 2) dx += s.length;
    const double dy = s.y[c.j] - s.y[c.i];
    for (double shift : shifts) {
      const double x0 = xi + shift, x1 = x0 + dx;
      if (std::max(x0, x1) + width <= 0 || std::min(x0, x1) - width >= s.length) continue;
      cairo_new_path(cr);
      cairo_move_to(cr, x0, s.y[c.i]);
      cairo_line_to(cr, x1, s.y[c.i] + dy);
      cairo_set_line_width(cr, width);
      cairo_stroke(cr);
    }
  }
}

void draw(cairo_t* cr, const Snapshot& s, const RenderOptions& options, const PictureFrame& f) {
  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  // Pixels to d, y up: the bottom of the grains' extent sits one margin above the bottom.
  cairo_translate(cr, f.pixel_x(0), f.pixel_y(0));
  cairo_scale(cr, f.scale, -f.scale);
  cairo_rectangle(cr, 0, f.y_low - kMargin, s.length, f.y_high - f.y_low + 2 * kMargin);
  cairo_clip(cr);
  const double thinnest = kMinimumLinePixels / f.scale;
  draw_grains(cr, s, options, std::max(kOutlineWidth, thinnest));
  if (options.forces) draw_forces(cr, s, options, thinnest);
}

cairo_status_t append_to_string(void* closure, const unsigned char* data, unsigned int length) {
  static_cast<std::string*>(closure)->append(reinterpret_cast<const char*>(data), length);
  return CAIRO_STATUS_SUCCESS;
}

using SurfacePtr = std::unique_ptr<cairo_surface_t, decltype(&cairo_surface_destroy)>;
using ContextPtr = std::unique_ptr<cairo_t, decltype(&cairo_destroy)>;

void check(cairo_status_t status, const char* what) {
  if (status != CAIRO_STATUS_SUCCESS)
    throw std::runtime_error(std::string(what) + ": " + cairo_status_to_string(status));
}

// The encoded picture in memory, so that the file is written atomically like every other
// output (a viewer never opens half a PNG).
std::string encode(const Snapshot& s, const RenderOptions& options, ImageFormat format) {
  const PictureFrame f = picture_frame(s, options.width_pixels);
  std::string bytes;
  SurfacePtr surface(
      format == ImageFormat::png
          ? cairo_image_surface_create(CAIRO_FORMAT_RGB24, f.width, f.height)
          : cairo_svg_surface_create_for_stream(append_to_string, &bytes, f.width, f.height),
      cairo_surface_destroy);
  check(cairo_surface_status(surface.get()), "cannot create the picture");
#if CAIRO_VERSION >= CAIRO_VERSION_ENCODE(1, 16, 0)
  if (format == ImageFormat::svg)
    cairo_svg_surface_set_document_unit(surface.get(), CAIRO_SVG_UNIT_PX);
#endif
  {
    ContextPtr cr(cairo_create(surface.get()), cairo_destroy);
    draw(cr.get(), s, options, f);
    check(cairo_status(cr.get()), "drawing failed");
  }
  if (format == ImageFormat::png)
    check(cairo_surface_write_to_png_stream(surface.get(), append_to_string, &bytes),
          "PNG encoding failed");
  cairo_surface_finish(surface.get());  // the SVG stream is complete only now
  check(cairo_surface_status(surface.get()), "encoding failed");
  return bytes;
}

}  // namespace

double PictureFrame::pixel_x(double x) const { return scale * (kMargin + x); }
double PictureFrame::pixel_y(double y) const { return height - scale * (kMargin + y - y_low); }

PictureFrame picture_frame(const Snapshot& s, int width_pixels) {
  PictureFrame f;
  f.y_low = 0;
  f.y_high = s.height;
  for (std::size_t i = 0; i < s.size(); ++i) {
    f.y_low = std::min(f.y_low, s.y[i] - s.radius[i]);
    f.y_high = std::max(f.y_high, s.y[i] + s.radius[i]);
  }
  f.width = width_pixels;
  f.scale = width_pixels / (s.length + 2 * kMargin);
  const double height = std::ceil(f.scale * (f.y_high - f.y_low + 2 * kMargin));
  if (!(height <= kMaximumPixels))
    throw std::invalid_argument("the picture would be " + std::to_string(height) +
                                " pixels high; choose a smaller --width");
  f.height = std::max(1, static_cast<int>(height));
  return f;
}

std::optional<ImageFormat> image_format_for(const fs::path& out) {
  std::string extension = out.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (extension == ".png") return ImageFormat::png;
  if (extension == ".svg") return ImageFormat::svg;
  return std::nullopt;
}

void render_snapshot(const Snapshot& snapshot, const RenderOptions& options, const fs::path& out) {
  const std::optional<ImageFormat> format = image_format_for(out);
  if (!format)
    throw std::invalid_argument(out.string() + ": unknown picture format '" +
                                out.extension().string() + "' (use .png or .svg)");
  if (options.width_pixels < 16 || options.width_pixels > kMaximumPixels)
    throw std::invalid_argument("--width must be between 16 and " + std::to_string(kMaximumPixels) +
                                " pixels");
  if (!(options.force_scale >= 0) || !(options.max_line_width > 0))
    throw std::invalid_argument("--force-scale must be >= 0 and --max-line-width > 0");
  write_file_atomically(out, encode(snapshot, options, *format));
}

int run_render(const RenderCommand& command) {
  RenderOptions options;
  if (command.color == "velocity") {
    options.coloring = GrainColoring::velocity;
  } else if (command.color != "none") {
    print_error(text_of("--color %s: expected none or velocity", command.color.c_str()), 2);
    return 2;
  }
  options.forces = !command.no_forces;
  options.width_pixels = command.width_pixels;
  options.force_scale = command.force_scale;
  options.max_line_width = command.max_line_width;
  const fs::path out(command.out_path);
  if (!image_format_for(out)) {  // before reading: a typo should not cost a parse
    print_error(text_of("--out %s: unknown picture format '%s' (use .png or .svg)",
                 out.c_str(), out.extension().c_str()), 2);
    return 2;
  }
  Snapshot snapshot;
  try {
    snapshot = read_vtk_snapshot(command.snapshot_path);
  } catch (const SnapshotError& e) {
    print_error(e.what(), 2);
    return 2;
  }
  try {
    render_snapshot(snapshot, options, out);
    if (command.output == "json") {
      std::error_code ec;
      std::printf("%s\n", nlohmann::json{{"picture", out.string()},
                                         {"bytes", std::filesystem::file_size(out, ec)},
                                         {"width_pixels", options.width_pixels},
                                         {"grains", snapshot.size()},
                                         {"contacts", snapshot.contacts.size()},
                                         {"time", snapshot.time},
                                         {"strain", snapshot.strain}}
                              .dump(2)
                              .c_str());
    }
  } catch (const std::invalid_argument& e) {
    print_error(e.what(), 2);
    return 2;
  } catch (const std::exception& e) {
    std::error_code ec;
    const fs::path folder = out.parent_path().empty() ? fs::path(".") : out.parent_path();
    if (!fs::is_directory(folder, ec))
      print_error(text_of("cannot write %s: no directory %s", out.c_str(), folder.c_str()), 4);
    else
      print_error(text_of("picture %s: %s", out.c_str(), e.what()), 4);
    return 4;
  }
  return 0;
}

}  // namespace shearcell::client
