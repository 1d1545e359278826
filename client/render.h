// `shearcell render SNAPSHOT --out FILE.png|FILE.svg`: a picture of a snapshot drawn as the
// paper's Fig. 1 (da Cruz et al. 2005): flowing grains as light disks with a thin outline,
// wall grains in black, and the contact network as segments between the centres of grains
// in contact, their width proportional to the normal force.
#pragma once

#include <filesystem>
#include <optional>
#include <string>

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
};

/// Where the cell lands in the picture: the box [0, L] plus a margin of half a diameter,
/// y up, the grains' whole extent along y (wall grains included) shown.
struct PictureFrame {
  double y_low = 0, y_high = 0;  ///< extent of the grains along y, in d
  double scale = 1;              ///< pixels per d
  int width = 0, height = 0;     ///< pixels
  double pixel_x(double x) const;
  double pixel_y(double y) const;
};

/// Throws std::invalid_argument when the height would pass the largest supported size.
PictureFrame picture_frame(const Snapshot& snapshot, int width_pixels);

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
  std::string output = "table";  ///< table: nothing on success; json: {picture, grains, contacts, ...}
};

/// Exit codes: 0 written, 2 bad arguments or a missing/malformed snapshot, 4 the picture
/// cannot be written.
int run_render(const RenderCommand& command);

}  // namespace shearcell::client
