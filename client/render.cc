// Drawing is done in the simulation's own units: one Cairo user unit is one mean grain
// diameter, y up, so force widths and outlines are written as lengths in d. The picture is
// the periodic box [0, L] clipped, and everything near its edges is drawn three times
// (shifted by -L, 0, +L): a grain that crosses x = 0 shows on both sides, and a contact
// across the boundary becomes two half-segments, each leaving the box on its own side,
// rather than a line across the whole picture.
//
// The annotations are drawn afterwards in pixels, outside the cell: the label strip above it,
// the legend strip below (scale bar, colour bar, force legend) in three columns under the box.
// Their sizes follow the picture's width (the font is 1/50 of it), so a picture scaled up or
// down keeps its proportions, and text that would not fit its column is set smaller.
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
#include <tuple>
#include <utility>
#include <vector>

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
constexpr std::array<std::array<double, 3>, 9> kStops = {{{59, 76, 192},
                                                        {98, 130, 234},
                                                        {141, 176, 254},
                                                        {184, 208, 249},
                                                        {221, 221, 221},
                                                        {245, 196, 173},
                                                        {244, 154, 123},
                                                        {222, 96, 77},
                                                        {180, 4, 38}}};

Color coolwarm(double t) {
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
constexpr double kFontFraction = 1.0 / 50;  // of the width: 32 px at the default 1600
constexpr double kMinimumFont = 7;          // pixels
constexpr double kColorBarHeight = 0.9;     // in font sizes
constexpr double kStripPad = 0.5;           // above and below the legend strip, font sizes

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

// The normal force drawn at max_line_width: the option, or the snapshot's largest N; 0 when
// no contact pushes.
double force_scale_of(const Snapshot& s, const RenderOptions& options) {
  if (options.force_scale > 0) return options.force_scale;
  double scale = 0;
  for (const SnapshotContact& c : s.contacts) scale = std::max(scale, c.normal);
  return scale;
}

// Three significant figures (whole numbers from 1000 up), no exponent for the sizes a legend
// shows.
std::string number_label(double v) {
  char text[64];
  std::snprintf(text, sizeof text, std::abs(v) >= 1000 && std::abs(v) < 1e15 ? "%.0f" : "%.3g", v);
  return text;
}

// Ticks of one axis with as many decimals as their step needs ("0.0", "0.5", "1.0").
std::string tick_label(double v, double step) {
  const int decimals = std::clamp(static_cast<int>(-std::floor(std::log10(step) + 1e-9)), 0, 9);
  char text[64];
  std::snprintf(text, sizeof text, "%.*f", decimals, v);
  return text;
}

std::string time_label(double t) {
  char text[64];
  std::snprintf(text, sizeof text, std::abs(t) >= 1 ? "%.1f" : "%.3g", t);
  return text;
}

// The step below in the 1, 2, 5 sequence: 5 -> 2 -> 1 -> 0.5.
double nice_step_down(double v) {
  const double mantissa = v / std::pow(10.0, std::floor(std::log10(v) + 1e-9));
  return mantissa > 4.5 ? v * 0.4 : v * 0.5;
}

enum class Align { left, center, right };

// Text at a baseline, set smaller when wider than max_width.
void show_text(cairo_t* cr, const std::string& text, double x, double baseline, Align align,
               double max_width, double size) {
  cairo_set_font_size(cr, size);
  cairo_text_extents_t e;
  cairo_text_extents(cr, text.c_str(), &e);
  if (e.x_advance > max_width && max_width > 0) {
    cairo_set_font_size(cr, size * max_width / e.x_advance);
    cairo_text_extents(cr, text.c_str(), &e);
  }
  const double left = align == Align::left     ? x
                      : align == Align::center ? x - e.x_advance / 2
                                               : x - e.x_advance;
  cairo_move_to(cr, left, baseline);
  cairo_show_text(cr, text.c_str());
  cairo_new_path(cr);
}

// Widths in pixels of the force legend's segments, as drawn on the cell.
double legend_line_pixels(double width_d, const PictureFrame& f) {
  return std::max(width_d * f.scale, kMinimumLinePixels);
}

void draw_annotations(cairo_t* cr, const Snapshot& s, const RenderOptions& options,
                      const PictureFrame& f) {
  const PictureLegend legend = picture_legend(s, options);
  const double fs = f.font_size;
  const double left = f.pixel_x(0), right = f.pixel_x(s.length), box = right - left;
  const double thin = std::max(1.0, fs / 16);
  cairo_select_font_face(cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  set_color(cr, {0, 0, 0});

  // Above the cell: strain and time on the left, the cell's size on the right.
  const double top_baseline = 0.7 * f.top;
  show_text(cr, legend.label, left, top_baseline, Align::left, 0.62 * box, fs);
  std::size_t flowing = 0;
  for (int kind : s.kind) flowing += kind == 0;
  show_text(cr,
            "L = " + number_label(s.length) + " d, H = " + number_label(s.height) + " d, " +
                std::to_string(flowing) + " grains",
            right, top_baseline, Align::right, 0.36 * box, 0.85 * fs);

  // Below the cell: three columns, the scale bar, the colour bar and the force legend.
  const double strip = f.height - f.bottom;
  const double title_baseline = strip + (kStripPad + 1.0) * fs;
  const double row_top = strip + (kStripPad + 1.4) * fs;
  double row = kColorBarHeight * fs;
  for (double w : legend.force_widths) row = std::max(row, legend_line_pixels(w, f) + 0.2 * fs);
  const double row_middle = row_top + row / 2;
  const double tick_baseline = row_top + row + 0.35 * fs + 1.0 * fs;
  const double column = 0.27 * box;
  const double columns[] = {left, left + 0.365 * box, left + 0.73 * box};

  // Scale bar.
  const double bar = legend.scale_bar * f.scale;
  cairo_rectangle(cr, columns[0], row_middle - 0.15 * fs, bar, 0.3 * fs);
  cairo_fill(cr);
  show_text(cr, number_label(legend.scale_bar) + " d", columns[0] + bar / 2, tick_baseline,
            Align::center, column, fs);

  // Colour bar: the grains' own map as a gradient, its ticks below.
  if (!legend.color_quantity.empty()) {
    const double x0 = columns[1], x1 = columns[1] + column;
    const double y0 = row_middle - kColorBarHeight * fs / 2, y1 = y0 + kColorBarHeight * fs;
    std::unique_ptr<cairo_pattern_t, decltype(&cairo_pattern_destroy)> gradient(
        cairo_pattern_create_linear(x0, 0, x1, 0), cairo_pattern_destroy);
    for (std::size_t k = 0; k < kStops.size(); ++k)
      cairo_pattern_add_color_stop_rgb(gradient.get(),
                                       static_cast<double>(k) / (kStops.size() - 1),
                                       kStops[k][0] / 255.0, kStops[k][1] / 255.0,
                                       kStops[k][2] / 255.0);
    cairo_rectangle(cr, x0, y0, x1 - x0, y1 - y0);
    cairo_set_source(cr, gradient.get());
    cairo_fill_preserve(cr);
    set_color(cr, {0, 0, 0});
    cairo_set_line_width(cr, thin);
    cairo_stroke(cr);
    show_text(cr, legend.color_quantity, (x0 + x1) / 2, title_baseline, Align::center, column, fs);
    const double span = legend.color_high - legend.color_low;
    const bool several = legend.color_ticks.size() > 1;  // else one velocity for every grain
    for (double t : legend.color_ticks) {
      const double x = span > 0 ? x0 + (t - legend.color_low) / span * (x1 - x0) : (x0 + x1) / 2;
      cairo_move_to(cr, x, y1);
      cairo_line_to(cr, x, y1 + 0.3 * fs);
      cairo_stroke(cr);
      show_text(cr,
                several ? tick_label(t, legend.color_ticks[1] - legend.color_ticks[0])
                        : number_label(t),
                x, tick_baseline, Align::center,
                column / std::max<std::size_t>(legend.color_ticks.size(), 1), 0.85 * fs);
    }
  }

  // Force legend: segments as wide as those of the network for a few round forces.
  if (!legend.force_quantity.empty()) {
    const double x0 = columns[2];
    show_text(cr, legend.force_quantity, x0 + column / 2, title_baseline, Align::center, column,
              fs);
    const double pitch = column / legend.force_references.size();
    cairo_set_line_cap(cr, CAIRO_LINE_CAP_BUTT);
    for (std::size_t k = 0; k < legend.force_references.size(); ++k) {
      const double centre = x0 + (k + 0.5) * pitch;
      cairo_set_line_width(cr, legend_line_pixels(legend.force_widths[k], f));
      cairo_move_to(cr, centre - 0.35 * pitch, row_middle);
      cairo_line_to(cr, centre + 0.35 * pitch, row_middle);
      cairo_stroke(cr);
      show_text(cr, number_label(legend.force_references[k]), centre, tick_baseline,
                Align::center, pitch, 0.85 * fs);
    }
  }
}

void draw(cairo_t* cr, const Snapshot& s, const RenderOptions& options, const PictureFrame& f) {
  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  cairo_save(cr);
  // Pixels to d, y up: the bottom of the grains' extent sits one margin above the cell's
  // bottom (the legend strip's top).
  cairo_translate(cr, f.pixel_x(0), f.pixel_y(0));
  cairo_scale(cr, f.scale, -f.scale);
  cairo_rectangle(cr, 0, f.y_low - kMargin, s.length, f.y_high - f.y_low + 2 * kMargin);
  cairo_clip(cr);
  const double thinnest = kMinimumLinePixels / f.scale;
  draw_grains(cr, s, options, std::max(kOutlineWidth, thinnest));
  if (options.forces) draw_forces(cr, s, options, thinnest);
  cairo_restore(cr);
  if (options.annotations) draw_annotations(cr, s, options, f);
}

std::string xml_escaped(const std::string& text) {
  std::string out;
  for (char c : text) {
    if (c == '&') out += "&amp;";
    else if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '"') out += "&quot;";
    else out += c;
  }
  return out;
}

// Cairo names the SVG's top group after the surface's process-wide serial number
// (<g id="surface105">), so a second picture drawn in one process would differ from the
// first; it is always "surface1" here.
void number_svg_surface(std::string& svg) {
  const std::string tag = "<g id=\"surface";
  const std::size_t at = svg.find(tag);
  if (at == std::string::npos) return;
  std::size_t end = at + tag.size();
  while (end < svg.size() && std::isdigit(static_cast<unsigned char>(svg[end]))) ++end;
  const std::string id = svg.substr(at + tag.size() - 7, end - (at + tag.size() - 7));
  for (const char* before : {"\"", "#"}) {
    const std::string from = before + id + "\"", to = before + std::string("surface1\"");
    for (std::size_t k = svg.find(from); k != std::string::npos; k = svg.find(from, k + to.size()))
      svg.replace(k, from.size(), to);
  }
}

// Cairo writes text as glyph outlines; a <title> and <desc> after the opening <svg> say in
// words what the annotations show, for search, screen readers and scripts.
void describe_svg(std::string& svg, const Snapshot& s, const RenderOptions& options) {
  const std::size_t open = svg.find("<svg");
  const std::size_t end = open == std::string::npos ? open : svg.find('>', open);
  if (end == std::string::npos) return;
  const PictureLegend legend = picture_legend(s, options);
  std::string desc = "scale bar " + number_label(legend.scale_bar) + " d";
  if (!legend.color_quantity.empty())
    desc += "; colour: " + legend.color_quantity + " from " + number_label(legend.color_low) +
            " to " + number_label(legend.color_high);
  if (!legend.force_quantity.empty()) {
    desc += "; line width: " + legend.force_quantity;
    for (std::size_t k = 0; k < legend.force_references.size(); ++k)
      desc += (k == 0 ? " " : ", ") + number_label(legend.force_references[k]) + " at " +
              number_label(legend.force_widths[k]) + " d";
  }
  svg.insert(end + 1, "\n<title>" + xml_escaped(legend.label) + "</title>\n<desc>" +
                          xml_escaped(desc) + "</desc>");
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
  const PictureFrame f = picture_frame(s, options);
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
  if (format == ImageFormat::svg) {
    number_svg_surface(bytes);
    if (options.annotations) describe_svg(bytes, s, options);
  }
  return bytes;
}

}  // namespace

double PictureFrame::pixel_x(double x) const { return scale * (kMargin + x); }
double PictureFrame::pixel_y(double y) const {
  return height - bottom - scale * (kMargin + y - y_low);
}

PictureFrame picture_frame(const Snapshot& s, const RenderOptions& options) {
  const int width_pixels = options.width_pixels;
  PictureFrame f;
  f.y_low = 0;
  f.y_high = s.height;
  for (std::size_t i = 0; i < s.size(); ++i) {
    f.y_low = std::min(f.y_low, s.y[i] - s.radius[i]);
    f.y_high = std::max(f.y_high, s.y[i] + s.radius[i]);
  }
  f.width = width_pixels;
  f.scale = width_pixels / (s.length + 2 * kMargin);
  double height = std::ceil(f.scale * (f.y_high - f.y_low + 2 * kMargin));
  if (options.annotations) {
    f.font_size = std::max(kMinimumFont, kFontFraction * width_pixels);
    f.top = static_cast<int>(std::ceil(1.9 * f.font_size));
    double row = kColorBarHeight * f.font_size;
    for (double w : picture_legend(s, options).force_widths)
      row = std::max(row, std::max(w * f.scale, kMinimumLinePixels) + 0.2 * f.font_size);
    // Pad, title, the row of bars and segments, ticks, tick labels, pad.
    f.bottom = static_cast<int>(std::ceil((kStripPad + 1.4 + 0.35 + 1.0 + kStripPad) * f.font_size +
                                          row + 0.3 * f.font_size));
    height += f.top + f.bottom;
  }
  if (!(height <= kMaximumPixels))
    throw std::invalid_argument("the picture would be " + std::to_string(height) +
                                " pixels high; choose a smaller --width");
  f.height = std::max(1, static_cast<int>(height));
  return f;
}

double nice_floor(double value) {
  double power = std::pow(10.0, std::floor(std::log10(value)));
  // log10(1000) may read 2.9999...: the mantissa is kept in [1, 10).
  if (value / power >= 10 - 1e-9) power *= 10;
  if (value / power < 1 - 1e-9) power /= 10;
  const double mantissa = value / power;
  // A hair of slack so that 0.3 / 0.1 = 2.9999... still reads 2 and 5 reads 5.
  return (mantissa >= 5 - 1e-9 ? 5 : mantissa >= 2 - 1e-9 ? 2 : 1) * power;
}

std::vector<double> nice_ticks(double low, double high) {
  std::vector<double> ticks;
  if (!(high > low) || !std::isfinite(low) || !std::isfinite(high)) {
    if (std::isfinite(low)) ticks.push_back(low);
    return ticks;
  }
  // The smallest 1-2-5 step giving at most 6 ticks.
  auto count = [&](double step) {
    return std::floor(high / step + 1e-9) - std::ceil(low / step - 1e-9) + 1;
  };
  double step = nice_floor((high - low) / 6);
  while (count(step) > 6) {
    const double mantissa = step / std::pow(10.0, std::floor(std::log10(step) + 1e-9));
    step *= mantissa > 1.5 && mantissa < 3 ? 2.5 : 2;  // 1 -> 2 -> 5 -> 10
  }
  for (double k = std::ceil(low / step - 1e-9); k * step <= high + 1e-9 * step; ++k)
    ticks.push_back(std::abs(k * step) < 1e-9 * step ? 0.0 : k * step);
  return ticks;
}

PictureLegend picture_legend(const Snapshot& s, const RenderOptions& options) {
  PictureLegend legend;
  legend.label = "shear strain \u03b3 = " + tick_label(s.strain, 0.01) + "    t = " +
                 time_label(s.time) + " T";
  legend.scale_bar = s.length > 0 ? nice_floor(s.length / 4) : 1;
  if (options.coloring == GrainColoring::velocity) {
    legend.color_quantity = "velocity v\u2093 [d/T]";
    std::tie(legend.color_low, legend.color_high) = velocity_range(s);
    legend.color_ticks = nice_ticks(legend.color_low, legend.color_high);
  }
  const double scale = force_scale_of(s, options);
  bool pushes = false;
  for (const SnapshotContact& c : s.contacts) pushes = pushes || c.normal > 0;
  if (options.forces && scale > 0 && pushes) {
    legend.force_quantity = "normal force N [m d/T\u00b2]";
    double reference = nice_floor(scale);
    for (int k = 0; k < 3; ++k, reference = nice_step_down(reference)) {
      legend.force_references.push_back(reference);
      legend.force_widths.push_back(options.max_line_width * reference / scale);
    }
  }
  return legend;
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
  options.annotations = !command.no_annotations;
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
      const PictureFrame frame = picture_frame(snapshot, options);
      std::printf("%s\n", nlohmann::json{{"picture", out.string()},
                                         {"bytes", std::filesystem::file_size(out, ec)},
                                         {"width_pixels", options.width_pixels},
                                         {"height_pixels", frame.height},
                                         {"annotations", options.annotations},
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
