// `shearcell render SNAPSHOT --out FILE.png|FILE.svg`: a picture of a snapshot drawn as the
// paper's Fig. 1 (da Cruz et al. 2005): flowing grains as light disks with a thin outline,
// wall grains in black, and the contact network as segments between the centres of grains
// in contact, their width proportional to the normal force. Annotated (the default), the
// picture also says what it shows, for a paper's figure: a line above the cell with the shear
// strain and the time, and a strip below it with a scale bar in d, the colour bar of the
// grains' colouring and the force network's legend (the normal force a few widths stand for),
// in the outputs' units (proto/OUTPUTS.md).
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "snapshot_reader.h"

namespace shearcell::client {

enum class GrainColoring {
  none,      ///< one light grey
  velocity,  ///< v_x on a blue-white-red map from the fixed wall's 0 to the moving wall's V
};

struct RenderOptions {
  GrainColoring coloring = GrainColoring::none;
  bool forces = true;       ///< draw the contact network
  int width_pixels = 1600;  ///< the height follows L x H plus a margin
  /// Normal force drawn at max_line_width; 0: the snapshot's largest N. A larger N is drawn
  /// wider still, so that pictures with one scale compare.
  double force_scale = 0;
  double max_line_width = 0.3;  ///< in mean grain diameters
  /// The strain and time label above the cell, the scale bar, colour bar and force legend
  /// below it; false: the bare cell, as before annotations existed.
  bool annotations = true;
};

/// Where the cell lands in the picture: the box [0, L] plus a margin of half a diameter,
/// y up, the grains' whole extent along y (wall grains included) shown. Annotated, a label
/// strip of `top` pixels lies above it and the legend strip of `bottom` pixels below; the
/// width is the same either way, so the cell keeps its scale.
struct PictureFrame {
  double y_low = 0, y_high = 0;  ///< extent of the grains along y, in d
  double scale = 1;              ///< pixels per d
  int width = 0, height = 0;     ///< pixels, the strips included
  int top = 0, bottom = 0;       ///< heights of the label and legend strips, 0 when bare
  double font_size = 0;          ///< of the annotations, pixels
  double pixel_x(double x) const;
  double pixel_y(double y) const;
};

/// Throws std::invalid_argument when the height would pass the largest supported size.
/// Uses the options' width_pixels, annotations and (for the legend's height) line widths.
PictureFrame picture_frame(const Snapshot& snapshot, const RenderOptions& options);

/// "Nice" numbers for axes: the largest of 1, 2, 5 times a power of ten not above `value`
/// (value > 0).
double nice_floor(double value);
/// Ticks at multiples of a nice step inside [low, high], between 3 and about 6 of them
/// when the range allows (low < high); the ends are included when they fall on a multiple.
std::vector<double> nice_ticks(double low, double high);

/// What the annotations say, as drawn (empty strings and lists when not drawn).
struct PictureLegend {
  std::string label;            ///< "shear strain γ = 40.00    t = 2351.6 T"
  double scale_bar = 0;         ///< its length, d
  std::string color_quantity;   ///< "velocity vₓ [d/T]", empty without colouring
  double color_low = 0, color_high = 0;
  std::vector<double> color_ticks;
  std::string force_quantity;   ///< "normal force N [m d/T²]", empty without the network
  std::vector<double> force_references;  ///< forces of the legend's segments, largest first
  std::vector<double> force_widths;      ///< their widths, d
};
PictureLegend picture_legend(const Snapshot& snapshot, const RenderOptions& options);

enum class ImageFormat { png, svg };

/// From the extension (.png, .svg, any case); nullopt for anything else.
std::optional<ImageFormat> image_format_for(const std::filesystem::path& out);

/// Writes the picture atomically (temporary file, rename). Throws std::invalid_argument for
/// an unknown extension or bad options, std::runtime_error when the file cannot be written.
void render_snapshot(const Snapshot& snapshot, const RenderOptions& options,
                     const std::filesystem::path& out);

/// The command line's options, checked by run_render.
struct RenderCommand {
  std::string snapshot_path;
  std::string out_path;
  std::string color = "none";  ///< none | velocity
  bool no_forces = false;
  int width_pixels = 1600;
  double force_scale = 0;
  double max_line_width = 0.3;
  bool no_annotations = false;
  std::string output = "table";  ///< table: nothing on success; json: {picture, grains, contacts, ...}
};

/// Exit codes: 0 written, 2 bad arguments or a missing/malformed snapshot, 4 the picture
/// cannot be written.
int run_render(const RenderCommand& command);

}  // namespace shearcell::client
