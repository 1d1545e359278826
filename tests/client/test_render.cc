// Snapshots carry the contact network and `shearcell render` draws them as the paper's
// Fig. 1. In process: a hand-built system with one contact across x = 0 round-trips through
// vtk_snapshot and read_vtk_snapshot, and its picture shows that contact as two
// half-segments at the edges, not a line across the box. End to end: a small run's snapshot
// becomes a PNG of the announced size with black wall grains and an SVG; a missing or
// truncated snapshot, an unknown extension or a bad option exit 2 naming the file, an
// unwritable picture exits 4. Annotated (the default), the picture has a label strip above
// the cell and a legend strip below, the cell's own pixels unchanged: the label says the
// strain and time, the scale bar is as long as it says, the colour bar runs through the
// grains' map, the force legend's segments are as wide as the network's for the force they
// name; --no-annotations gives the bare cell.
#include <cairo.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <string>
#include <vector>

#include "cli_process.h"
#include "output_writers.h"
#include "shearcell/proto/snapshot_vtk.h"
#include "render.h"
#include "shearcell/core/contact_measurement.h"
#include "snapshot_reader.h"

namespace {

namespace fs = std::filesystem;
using shearcell::client::Snapshot;

using Result = shearcell::testing::CliResult;
Result run(const std::string& arguments) { return shearcell::testing::run_cli(arguments); }
fs::path scratch(const std::string& name) {
  return shearcell::testing::scratch_directory("render_" + name);
}

std::string read_bytes(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// L = 10, H = 6, unit walls. A row of ten grains rests on the bottom wall (ten contacts,
// overlap 0.04); two grains at x = 0.45 and 9.55, y = 3 touch across x = 0 (overlap 0.1, the
// largest force); one free grain at x = 0.1, y = 4.5 crosses x = 0.
shearcell::SystemSetup periodic_setup() {
  shearcell::SystemSetup setup;
  setup.length = 10;
  setup.top_wall_height = 6;
  setup.pressure_control = false;
  for (int k = 0; k < 10; ++k) {
    setup.bottom_wall.push_back({0.5 + k, 1.0});
    setup.top_wall.push_back({0.5 + k, 1.0});
    shearcell::GrainSpec g;
    g.x = 0.5 + k;
    g.y = 0.95;
    g.diameter = 0.98;
    setup.grains.push_back(g);
  }
  for (double x : {0.45, 9.55, 0.1}) {
    shearcell::GrainSpec g;
    g.x = x;
    g.y = x == 0.1 ? 4.5 : 3.0;
    setup.grains.push_back(g);
  }
  return setup;
}

struct Image {
  std::unique_ptr<cairo_surface_t, decltype(&cairo_surface_destroy)> surface{nullptr,
                                                                             cairo_surface_destroy};
  int width() const { return cairo_image_surface_get_width(surface.get()); }
  int height() const { return cairo_image_surface_get_height(surface.get()); }
  // Mean of R, G, B at a pixel, 0 black to 255 white.
  int grey(double px, double py) const {
    const int x = static_cast<int>(px), y = static_cast<int>(py);
    const unsigned char* row = cairo_image_surface_get_data(surface.get()) +
                               y * cairo_image_surface_get_stride(surface.get());
    const auto pixel = reinterpret_cast<const std::uint32_t*>(row)[x];
    return static_cast<int>(((pixel >> 16 & 0xff) + (pixel >> 8 & 0xff) + (pixel & 0xff)) / 3);
  }
  std::array<int, 3> rgb(double px, double py) const {
    const auto pixel = reinterpret_cast<const std::uint32_t*>(
        cairo_image_surface_get_data(surface.get()) +
        static_cast<int>(py) * cairo_image_surface_get_stride(surface.get()))[static_cast<int>(px)];
    return {static_cast<int>(pixel >> 16 & 0xff), static_cast<int>(pixel >> 8 & 0xff),
            static_cast<int>(pixel & 0xff)};
  }
  int red_minus_blue(double px, double py) const {
    const auto pixel = reinterpret_cast<const std::uint32_t*>(
        cairo_image_surface_get_data(surface.get()) +
        static_cast<int>(py) * cairo_image_surface_get_stride(surface.get()))[static_cast<int>(px)];
    return static_cast<int>(pixel >> 16 & 0xff) - static_cast<int>(pixel & 0xff);
  }
};

Image load_png(const fs::path& path) {
  Image image;
  image.surface.reset(cairo_image_surface_create_from_png(path.c_str()));
  EXPECT_EQ(cairo_surface_status(image.surface.get()), CAIRO_STATUS_SUCCESS) << path;
  cairo_surface_flush(image.surface.get());
  return image;
}

TEST(Snapshot, CarriesContactsAndReadsBackTheSameSystem) {
  const shearcell::Simulation sim(periodic_setup());
  std::vector<shearcell::MeasuredContact> measured;
  shearcell::measure_contacts(sim, measured);
  ASSERT_EQ(measured.size(), 11u);  // ten on the bottom wall, one across x = 0

  const fs::path dir = scratch("roundtrip");
  const std::string text = shearcell::proto::vtk_snapshot(sim);
  std::ofstream(dir / "snapshot.vtk") << text;
  // Legacy VTK: lines after the vertices, cell data over vertices then lines.
  EXPECT_NE(text.find("\nLINES 11 33\n"), std::string::npos);
  EXPECT_LT(text.find("\nVERTICES "), text.find("\nLINES "));
  EXPECT_LT(text.find("\nPOINT_DATA "), text.find("\nCELL_DATA "));
  EXPECT_NE(text.find("\nCELL_DATA " + std::to_string(sim.grains().size() + 11) + "\n"),
            std::string::npos);

  const Snapshot s = shearcell::client::read_vtk_snapshot(dir / "snapshot.vtk");
  EXPECT_DOUBLE_EQ(s.length, 10);
  EXPECT_DOUBLE_EQ(s.height, 6);
  ASSERT_EQ(s.size(), sim.grains().size());
  ASSERT_EQ(s.contacts.size(), measured.size());
  for (std::size_t i = 0; i < s.size(); ++i) {
    EXPECT_EQ(s.x[i], sim.grains().x[i]);
    EXPECT_EQ(s.radius[i], sim.grains().radius[i]);
    EXPECT_EQ(s.kind[i], i < 13 ? 0 : i < 23 ? 1 : 2) << i;
  }
  for (std::size_t c = 0; c < measured.size(); ++c) {
    EXPECT_EQ(s.contacts[c].i, measured[c].first);
    EXPECT_EQ(s.contacts[c].j, measured[c].second);
    EXPECT_EQ(s.contacts[c].normal, measured[c].normal);
    EXPECT_GT(s.contacts[c].normal, 0);
  }
  fs::remove_all(dir);
}

TEST(Snapshot, WithoutContactsHasNoLinesAndReadsBack) {
  shearcell::SystemSetup setup;
  setup.length = 5;
  shearcell::GrainSpec alone;
  alone.x = 2;
  alone.y = 2;
  setup.grains.push_back(alone);
  const std::string text = shearcell::proto::vtk_snapshot(shearcell::Simulation(setup));
  EXPECT_EQ(text.find("LINES"), std::string::npos);
  EXPECT_NE(text.find("\nCELL_DATA 1\n"), std::string::npos);
  const fs::path dir = scratch("alone");
  std::ofstream(dir / "snapshot.vtk") << text;
  const Snapshot s = shearcell::client::read_vtk_snapshot(dir / "snapshot.vtk");
  EXPECT_EQ(s.size(), 1u);
  EXPECT_TRUE(s.contacts.empty());
  EXPECT_DOUBLE_EQ(s.length, 5);
  fs::remove_all(dir);
}

TEST(Snapshot, EveryTruncationIsAnErrorNamingTheFile) {
  const std::string text = shearcell::proto::vtk_snapshot(shearcell::Simulation(periodic_setup()));
  const fs::path dir = scratch("truncated");
  const fs::path path = dir / "cut.vtk";
  for (double fraction = 0.05; fraction < 1; fraction += 0.1) {
    std::ofstream(path, std::ios::trunc)
        << text.substr(0, static_cast<std::size_t>(fraction * text.size()));
    try {
      shearcell::client::read_vtk_snapshot(path);
      ADD_FAILURE() << "a snapshot cut at " << fraction << " was accepted";
    } catch (const shearcell::client::SnapshotError& e) {
      EXPECT_NE(std::string(e.what()).find(path.string()), std::string::npos) << e.what();
    }
  }
  fs::remove_all(dir);
}

TEST(Render, ContactAcrossThePeriodicBoundaryIsTwoHalfSegments) {
  const fs::path dir = scratch("periodic");
  std::ofstream(dir / "snapshot.vtk")
      << shearcell::proto::vtk_snapshot(shearcell::Simulation(periodic_setup()));
  const Snapshot s = shearcell::client::read_vtk_snapshot(dir / "snapshot.vtk");
  shearcell::client::RenderOptions options;
  options.width_pixels = 800;
  options.annotations = false;  // the same frame with and without the network's legend
  shearcell::client::render_snapshot(s, options, dir / "forces.png");
  const auto f = shearcell::client::picture_frame(s, options);
  options.forces = false;
  shearcell::client::render_snapshot(s, options, dir / "grains.png");

  const Image forces = load_png(dir / "forces.png"), grains = load_png(dir / "grains.png");
  ASSERT_EQ(forces.width(), 800);
  ASSERT_EQ(forces.height(), f.height);
  // Both halves of the contact at y = 3: black inside each grain near its edge ...
  EXPECT_LT(forces.grey(f.pixel_x(0.2), f.pixel_y(3)), 60);
  EXPECT_LT(forces.grey(f.pixel_x(9.8), f.pixel_y(3)), 60);
  // ... where, without the network, the grains are light.
  EXPECT_GT(grains.grey(f.pixel_x(0.2), f.pixel_y(3)), 150);
  // Nothing across the box in between.
  for (double x = 1.5; x < 8.5; x += 0.25)
    EXPECT_EQ(forces.grey(f.pixel_x(x), f.pixel_y(3)), 255) << "x = " << x;
  // The grain at x = 0.1 (radius 0.5) shows again at the right edge, not past the box.
  EXPECT_LT(grains.grey(f.pixel_x(9.8), f.pixel_y(4.5)), 240);
  EXPECT_GT(grains.grey(f.pixel_x(9.8), f.pixel_y(4.5)), 150);
  EXPECT_EQ(grains.grey(f.pixel_x(10.2), f.pixel_y(4.5)), 255);
  // Wall grains are black.
  EXPECT_LT(grains.grey(f.pixel_x(3.5), f.pixel_y(0)), 20);
  EXPECT_LT(grains.grey(f.pixel_x(3.5), f.pixel_y(6)), 20);
  fs::remove_all(dir);
}

TEST(Render, VelocityColoursRunFromBlueAtTheFixedWallToRedAtTheMovingOne) {
  Snapshot s;
  s.length = 4;
  s.height = 4;
  // x, y, vx, kind: two wall grains (0 and V = 2), a slow and a fast flowing grain.
  const double rows[][4] = {{1, 0, 0, 1}, {1, 4, 2, 2}, {3, 1, 0.1, 0}, {3, 3, 1.9, 0}};
  for (const auto& row : rows) {
    s.x.push_back(row[0]);
    s.y.push_back(row[1]);
    s.vx.push_back(row[2]);
    s.kind.push_back(static_cast<int>(row[3]));
    s.vy.push_back(0);
    s.omega.push_back(0);
    s.radius.push_back(0.5);
  }
  const fs::path dir = scratch("velocity");
  shearcell::client::RenderOptions options;
  options.coloring = shearcell::client::GrainColoring::velocity;
  options.width_pixels = 200;
  shearcell::client::render_snapshot(s, options, dir / "velocity.png");
  const Image image = load_png(dir / "velocity.png");
  const auto f = shearcell::client::picture_frame(s, options);
  EXPECT_LT(image.red_minus_blue(f.pixel_x(3), f.pixel_y(1)), -80);  // slow: blue
  EXPECT_GT(image.red_minus_blue(f.pixel_x(3), f.pixel_y(3)), 80);   // fast: red
  EXPECT_LT(image.grey(f.pixel_x(1), f.pixel_y(4)), 20);             // walls stay black
  fs::remove_all(dir);
}

// The periodic system, velocity coloured, with a made-up clock: both pictures of one snapshot.
struct AnnotatedPair {
  Snapshot snapshot;
  shearcell::client::RenderOptions options;
  shearcell::client::PictureFrame annotated_frame, bare_frame;
  Image annotated, bare;
};

AnnotatedPair annotated_pair(const fs::path& dir, double max_line_width = 0.3) {
  AnnotatedPair p;
  std::ofstream(dir / "snapshot.vtk")
      << shearcell::proto::vtk_snapshot(shearcell::Simulation(periodic_setup()));
  p.snapshot = shearcell::client::read_vtk_snapshot(dir / "snapshot.vtk");
  p.snapshot.strain = 12.3456;
  p.snapshot.time = 2351.64;
  p.snapshot.vx.assign(p.snapshot.size(), 0);
  for (std::size_t i = 0; i < p.snapshot.size(); ++i)  // the moving wall at V = 2, a linear profile
    p.snapshot.vx[i] = p.snapshot.kind[i] == 2 ? 2 : 2 * p.snapshot.y[i] / p.snapshot.height;
  p.options.coloring = shearcell::client::GrainColoring::velocity;
  p.options.width_pixels = 800;
  p.options.max_line_width = max_line_width;
  p.annotated_frame = shearcell::client::picture_frame(p.snapshot, p.options);
  shearcell::client::render_snapshot(p.snapshot, p.options, dir / "annotated.png");
  p.options.annotations = false;
  p.bare_frame = shearcell::client::picture_frame(p.snapshot, p.options);
  shearcell::client::render_snapshot(p.snapshot, p.options, dir / "bare.png");
  p.options.annotations = true;
  p.annotated = load_png(dir / "annotated.png");
  p.bare = load_png(dir / "bare.png");
  return p;
}

TEST(RenderLegend, NiceNumbersAndTicks) {
  using shearcell::client::nice_floor;
  using shearcell::client::nice_ticks;
  EXPECT_DOUBLE_EQ(nice_floor(37), 20);
  EXPECT_DOUBLE_EQ(nice_floor(10), 10);
  EXPECT_DOUBLE_EQ(nice_floor(9.99), 5);
  EXPECT_DOUBLE_EQ(nice_floor(0.3), 0.2);
  EXPECT_DOUBLE_EQ(nice_floor(0.0049), 0.002);
  for (double power = 1e-6; power < 1e7; power *= 10) {  // exact powers, whatever log10 rounds to
    EXPECT_DOUBLE_EQ(nice_floor(power), power);
    EXPECT_DOUBLE_EQ(nice_floor(2 * power), 2 * power);
    EXPECT_DOUBLE_EQ(nice_floor(5 * power), 5 * power);
    EXPECT_DOUBLE_EQ(nice_floor(0.999 * power), 0.5 * power);
  }
  const std::vector<double> a = nice_ticks(0, 2.6);
  ASSERT_EQ(a.size(), 6u);
  for (std::size_t k = 0; k < a.size(); ++k) EXPECT_NEAR(a[k], 0.5 * k, 1e-12);
  const std::vector<double> b = nice_ticks(0, 1);
  ASSERT_EQ(b.size(), 6u);
  EXPECT_NEAR(b.back(), 1, 1e-12);
  const std::vector<double> c = nice_ticks(-0.31, 0.29);
  ASSERT_EQ(c.size(), 6u);
  EXPECT_NEAR(c[0], -0.3, 1e-12);
  EXPECT_EQ(c[3], 0.0);
  EXPECT_FALSE(std::signbit(c[3]));  // never "-0.0"
  for (double low : {-7.3, 0.0, 1e-4, 123.0})
    for (double span : {1e-3, 0.37, 1.0, 42.0}) {
      const std::vector<double> t = nice_ticks(low, low + span);
      EXPECT_GE(t.size(), 2u) << low << " " << span;
      EXPECT_LE(t.size(), 6u) << low << " " << span;
      for (double v : t) {
        EXPECT_GE(v, low - 1e-9 * span);
        EXPECT_LE(v, low + span + 1e-9 * span);
      }
    }
  EXPECT_EQ(nice_ticks(1, 1).size(), 1u);  // walls at rest, all grains at one velocity
}

TEST(RenderLegend, SaysStrainTimeScaleColoursAndForces) {
  const fs::path dir = scratch("legend");
  const AnnotatedPair p = annotated_pair(dir);
  const auto legend = shearcell::client::picture_legend(p.snapshot, p.options);
  EXPECT_EQ(legend.label, "shear strain \u03b3 = 12.35    t = 2351.6 T");
  EXPECT_DOUBLE_EQ(legend.scale_bar, 2);  // L = 10: the largest nice length <= L / 4
  EXPECT_EQ(legend.color_quantity, "velocity v\u2093 [d/T]");
  EXPECT_DOUBLE_EQ(legend.color_low, 0);
  EXPECT_DOUBLE_EQ(legend.color_high, 2);
  ASSERT_FALSE(legend.color_ticks.empty());
  EXPECT_EQ(legend.color_ticks.front(), 0);
  EXPECT_DOUBLE_EQ(legend.color_ticks.back(), 2);
  EXPECT_NE(legend.force_quantity.find("[m d/T\u00b2]"), std::string::npos);
  // Widths as the network draws them: max_line_width at the snapshot's largest N.
  double largest = 0;
  for (const auto& c : p.snapshot.contacts) largest = std::max(largest, c.normal);
  ASSERT_EQ(legend.force_references.size(), 3u);
  ASSERT_EQ(legend.force_widths.size(), 3u);
  EXPECT_LE(legend.force_references[0], largest);
  EXPECT_GT(legend.force_references[0], largest / 2.5);
  for (std::size_t k = 0; k < 3; ++k) {
    EXPECT_DOUBLE_EQ(legend.force_widths[k], 0.3 * legend.force_references[k] / largest);
    if (k > 0) {
      EXPECT_LT(legend.force_references[k], legend.force_references[k - 1]);
    }
  }
  // A fixed --force-scale names its own widths: N = 10 at 0.3 d, 5 at 0.15 d.
  auto fixed = p.options;
  fixed.force_scale = 10;
  const auto scaled = shearcell::client::picture_legend(p.snapshot, fixed);
  EXPECT_DOUBLE_EQ(scaled.force_references[0], 10);
  EXPECT_DOUBLE_EQ(scaled.force_widths[0], 0.3);
  EXPECT_DOUBLE_EQ(scaled.force_references[1], 5);
  EXPECT_DOUBLE_EQ(scaled.force_widths[1], 0.15);
  // Nothing to explain, no legend: grey grains, no network.
  auto plain = p.options;
  plain.coloring = shearcell::client::GrainColoring::none;
  plain.forces = false;
  const auto none = shearcell::client::picture_legend(p.snapshot, plain);
  EXPECT_TRUE(none.color_quantity.empty());
  EXPECT_TRUE(none.force_quantity.empty());
  EXPECT_TRUE(none.force_widths.empty());
  fs::remove_all(dir);
}

TEST(RenderAnnotations, StripsAddToTheHeightAndLeaveTheCellAsItWas) {
  const fs::path dir = scratch("strips");
  const AnnotatedPair p = annotated_pair(dir);
  const auto& a = p.annotated_frame;
  EXPECT_EQ(p.bare_frame.top, 0);
  EXPECT_EQ(p.bare_frame.bottom, 0);
  EXPECT_GT(a.top, 0);
  EXPECT_GT(a.bottom, a.top);
  ASSERT_EQ(p.annotated.width(), 800);
  ASSERT_EQ(p.bare.width(), 800);
  ASSERT_EQ(p.bare.height(), p.bare_frame.height);
  ASSERT_EQ(p.annotated.height(), p.bare.height() + a.top + a.bottom);
  EXPECT_DOUBLE_EQ(a.scale, p.bare_frame.scale);
  EXPECT_DOUBLE_EQ(a.pixel_y(3) - a.top, p.bare_frame.pixel_y(3));
  // The cell, pixel for pixel: no annotation covers a grain.
  const auto* bare = cairo_image_surface_get_data(p.bare.surface.get());
  const auto* annotated = cairo_image_surface_get_data(p.annotated.surface.get());
  const int stride = cairo_image_surface_get_stride(p.bare.surface.get());
  ASSERT_EQ(stride, cairo_image_surface_get_stride(p.annotated.surface.get()));
  int differing_rows = 0;
  for (int row = 0; row < p.bare.height(); ++row)
    differing_rows += std::memcmp(bare + row * stride, annotated + (row + a.top) * stride,
                                  static_cast<std::size_t>(4 * 800)) != 0;
  EXPECT_EQ(differing_rows, 0);
  // The label strip has text on its left (strain, time) and on its right (the cell's size).
  int dark_left = 0, dark_right = 0;
  for (int y = 0; y < a.top; ++y)
    for (int x = 0; x < 800; ++x)
      if (p.annotated.grey(x, y) < 128) ++(x < 400 ? dark_left : dark_right);
  EXPECT_GT(dark_left, 100);
  EXPECT_GT(dark_right, 50);
  fs::remove_all(dir);
}

TEST(RenderAnnotations, ColourBarRunsThroughTheGrainsMap) {
  const fs::path dir = scratch("colourbar");
  const AnnotatedPair p = annotated_pair(dir);
  const auto& f = p.annotated_frame;
  const Image& image = p.annotated;
  // The bar lies in the strip's middle column, from 0.365 L to 0.635 L; find its rows.
  const double x0 = f.pixel_x(0.365 * 10), x1 = f.pixel_x(0.635 * 10);
  std::vector<int> rows;
  for (int y = f.height - f.bottom; y < f.height; ++y)
    if (image.red_minus_blue(x0 + 3, y) < -80 && image.red_minus_blue(x1 - 3, y) > 80 &&
        image.grey((x0 + x1) / 2, y) > 200)  // blue to red through the light middle
      rows.push_back(y);
  ASSERT_GT(rows.size(), 0.6 * f.font_size);  // about 0.9 font sizes high
  const int y = rows[rows.size() / 2];
  // A grain coloured v_x has the colour the bar shows at v_x (0 to V = 2 along it): the
  // bottom row's grains (v_x = 2 y / H = 0.317), the two at y = 3 (1), the one at 4.5 (1.5),
  // each sampled away from the force segments through its centre.
  const double grains[][3] = {{5.75, 1.1, 2 * 0.95 / 6}, {9.3, 3.25, 1.0}, {0.3, 4.5, 1.5}};
  for (const auto& g : grains) {
    const auto grain = image.rgb(f.pixel_x(g[0]), f.pixel_y(g[1]));
    const auto bar = image.rgb(x0 + g[2] / 2 * (x1 - x0), y);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(grain[c], bar[c], 6) << "v_x = " << g[2] << " channel " << c;
  }
  // The bare picture ends with its cell: its bottom row is the white margin below the wall.
  for (int x = 0; x < 800; x += 7) EXPECT_EQ(p.bare.grey(x, p.bare.height() - 1), 255);
  fs::remove_all(dir);
}

// Longest run of dark pixels along a row or a column of the legend strip.
int longest_dark_run(const Image& image, int fixed, bool along_row, int from, int to) {
  int best = 0, run = 0;
  for (int k = from; k < to; ++k) {
    const bool dark = along_row ? image.grey(k, fixed) < 100 : image.grey(fixed, k) < 100;
    run = dark ? run + 1 : 0;
    best = std::max(best, run);
  }
  return best;
}

TEST(RenderAnnotations, ScaleBarAndForceSegmentsAreAsLongAndWideAsTheySay) {
  const fs::path dir = scratch("bars");
  // Wide segments, so that the force legend's widths read well above the text's strokes.
  const AnnotatedPair p = annotated_pair(dir, /*max_line_width=*/1.0);
  const auto& f = p.annotated_frame;
  const auto legend = shearcell::client::picture_legend(p.snapshot, p.options);
  const int strip = f.height - f.bottom;
  // The scale bar: 2 d long at the cell's scale, from the box's left edge.
  int bar = 0;
  for (int y = strip; y < f.height; ++y)
    bar = std::max(bar, longest_dark_run(p.annotated, y, true, 0,
                                         static_cast<int>(f.pixel_x(3.0))));
  EXPECT_NEAR(bar, legend.scale_bar * f.scale, 2.0);
  // Each force segment, at its column's centre, is as thick as the network draws that force.
  const double pitch = 0.27 * 10 / 3;
  for (std::size_t k = 0; k < 3; ++k) {
    const int x = static_cast<int>(f.pixel_x(0.73 * 10 + (k + 0.5) * pitch));
    const double expected = std::max(legend.force_widths[k] * f.scale, 0.7);
    EXPECT_NEAR(longest_dark_run(p.annotated, x, false, strip, f.height), expected, 2.0)
        << "N = " << legend.force_references[k];
  }
  EXPECT_GT(legend.force_widths[0] * f.scale, 30);  // the test measures something
  fs::remove_all(dir);
}

TEST(RenderAnnotations, SvgSaysWhatItShowsAndBareSvgDoesNot) {
  const fs::path dir = scratch("svg");
  const AnnotatedPair p = annotated_pair(dir);
  shearcell::client::render_snapshot(p.snapshot, p.options, dir / "annotated.svg");
  auto bare_options = p.options;
  bare_options.annotations = false;
  shearcell::client::render_snapshot(p.snapshot, bare_options, dir / "bare.svg");
  const std::string annotated = read_bytes(dir / "annotated.svg");
  const std::string bare = read_bytes(dir / "bare.svg");
  EXPECT_NE(annotated.find("<title>shear strain \u03b3 = 12.35    t = 2351.6 T</title>"),
            std::string::npos);
  EXPECT_NE(annotated.find("<desc>scale bar 2 d; colour: velocity v\u2093 [d/T] from 0 to 2; "
                           "line width: normal force N [m d/T\u00b2]"),
            std::string::npos)
      << annotated.substr(0, 600);
  EXPECT_NE(annotated.find("height=\"" + std::to_string(p.annotated_frame.height)),
            std::string::npos);
  EXPECT_NE(annotated.find("<linearGradient"), std::string::npos);  // the colour bar
  EXPECT_LT(annotated.find("<title>"), annotated.find("<g"));
  EXPECT_EQ(bare.find("<title>"), std::string::npos);
  EXPECT_EQ(bare.find("<linearGradient"), std::string::npos);
  EXPECT_NE(bare.find("height=\"" + std::to_string(p.bare_frame.height)), std::string::npos);
  EXPECT_EQ(annotated.find("</svg>"), annotated.size() - 7);  // still one well-formed document
  fs::remove_all(dir);
}

// Cairo numbers its surfaces process-wide; the SVG's top group is renamed, so that the second
// picture of a process is the first's bytes, as in two `shearcell render` runs.
TEST(RenderAnnotations, SamePictureTwiceIsTheSameBytes) {
  const fs::path dir = scratch("deterministic");
  const AnnotatedPair p = annotated_pair(dir);
  for (const char* extension : {".png", ".svg"}) {
    shearcell::client::render_snapshot(p.snapshot, p.options, dir / (std::string("a") + extension));
    shearcell::client::render_snapshot(p.snapshot, p.options, dir / (std::string("b") + extension));
    EXPECT_EQ(read_bytes(dir / (std::string("a") + extension)),
              read_bytes(dir / (std::string("b") + extension)))
        << extension;
  }
  fs::remove_all(dir);
}

// A small run through the command line, as a user does it.
class RenderCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(scratch("cli"));
    std::ofstream(*dir_ / "scene.json")
        << R"({"grains":{"count":100},"cell":{"length":10},"run":{"shear_strain":0.2}})";
    const Result r = run("simulate " + (*dir_ / "scene.json").string() + " -q --out " +
                         (*dir_ / "out").string());
    ASSERT_EQ(r.exit_code, 0) << r.output;
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
  }
  static fs::path snapshot() { return *dir_ / "out" / "snapshot.vtk"; }
  static fs::path* dir_;
};
fs::path* RenderCli::dir_ = nullptr;

TEST_F(RenderCli, PngHasTheAnnouncedSizeAndBlackBottomWall) {
  const fs::path png = *dir_ / "picture.png";
  const Result r = run("render " + snapshot().string() + " --out " + png.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string bytes = read_bytes(png);
  ASSERT_GT(bytes.size(), 24u);
  EXPECT_EQ(bytes.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  EXPECT_EQ(bytes.substr(12, 4), "IHDR");
  auto big_endian = [&](std::size_t at) {
    std::uint32_t v = 0;
    for (std::size_t k = 0; k < 4; ++k) v = v << 8 | static_cast<unsigned char>(bytes[at + k]);
    return v;
  };
  const Snapshot s = shearcell::client::read_vtk_snapshot(snapshot());
  const auto f = shearcell::client::picture_frame(s, shearcell::client::RenderOptions{});
  EXPECT_EQ(big_endian(16), 1600u);  // the default width
  EXPECT_EQ(big_endian(20), static_cast<std::uint32_t>(f.height));
  EXPECT_GT(f.height, 1600 * (s.height + 1) / (s.length + 1) - 2);  // follows L x H

  const Image image = load_png(png);
  int black = 0, walls = 0;
  for (std::size_t i = 0; i < s.size(); ++i)
    if (s.kind[i] == 1 && s.x[i] > 0.5 && s.x[i] < s.length - 0.5) {
      ++walls;
      black += image.grey(f.pixel_x(s.x[i]), f.pixel_y(s.y[i])) < 20;
    }
  EXPECT_GT(walls, 5);
  EXPECT_EQ(black, walls);
}

TEST_F(RenderCli, SvgWithVelocityColours) {
  const fs::path svg = *dir_ / "picture.svg";
  const Result r = run("render " + snapshot().string() + " --out " + svg.string() +
                       " --color velocity --width 640");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string text = read_bytes(svg);
  EXPECT_EQ(text.rfind("<?xml", 0), 0u);
  EXPECT_NE(text.find("<svg"), std::string::npos);
  EXPECT_NE(text.find("width=\"640"), std::string::npos);
  EXPECT_NE(text.find("</svg>"), std::string::npos);
}

TEST_F(RenderCli, NoAnnotationsGivesTheBareCellAndJsonSaysTheSize) {
  const fs::path annotated = *dir_ / "annotated.png", bare = *dir_ / "bare.png";
  const Result a = run("render " + snapshot().string() + " --out " + annotated.string() +
                       " --color velocity --width 640 --output json");
  ASSERT_EQ(a.exit_code, 0) << a.output;
  const Result b = run("render " + snapshot().string() + " --out " + bare.string() +
                       " --color velocity --width 640 --no-annotations --output json");
  ASSERT_EQ(b.exit_code, 0) << b.output;
  const Snapshot s = shearcell::client::read_vtk_snapshot(snapshot());
  shearcell::client::RenderOptions options;
  options.coloring = shearcell::client::GrainColoring::velocity;
  options.width_pixels = 640;
  const auto with = shearcell::client::picture_frame(s, options);
  options.annotations = false;
  const auto without = shearcell::client::picture_frame(s, options);
  EXPECT_EQ(load_png(annotated).height(), with.height);
  EXPECT_EQ(load_png(bare).height(), without.height);
  EXPECT_EQ(with.height, without.height + with.top + with.bottom);
  EXPECT_NE(a.output.find("\"annotations\": true"), std::string::npos) << a.output;
  EXPECT_NE(a.output.find("\"height_pixels\": " + std::to_string(with.height)), std::string::npos)
      << a.output;
  EXPECT_NE(b.output.find("\"annotations\": false"), std::string::npos) << b.output;
}

TEST_F(RenderCli, MissingSnapshotExitsTwoNamingIt) {
  const fs::path missing = *dir_ / "no_such_snapshot.vtk";
  const Result r = run("render " + missing.string() + " --out " + (*dir_ / "x.png").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(missing.string()), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("no such file"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(*dir_ / "x.png"));
}

TEST_F(RenderCli, TruncatedSnapshotExitsTwo) {
  const std::string bytes = read_bytes(snapshot());
  const fs::path cut = *dir_ / "cut.vtk";
  std::ofstream(cut, std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  const Result r = run("render " + cut.string() + " --out " + (*dir_ / "cut.png").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(cut.string()), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("end of file"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(*dir_ / "cut.png"));
}

TEST_F(RenderCli, NotASnapshotExitsTwo) {
  const Result r =
      run("render " + (*dir_ / "scene.json").string() + " --out " + (*dir_ / "scene.png").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("scene.json"), std::string::npos) << r.output;
}

TEST_F(RenderCli, UnknownExtensionExitsTwo) {
  const Result r = run("render " + snapshot().string() + " --out " + (*dir_ / "x.jpg").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(".jpg"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(*dir_ / "x.jpg"));
}

TEST_F(RenderCli, BadOptionsExitTwo) {
  const std::string common =
      "render " + snapshot().string() + " --out " + (*dir_ / "bad.png").string();
  EXPECT_EQ(run(common + " --color rainbow").exit_code, 2);
  EXPECT_EQ(run(common + " --width 3").exit_code, 2);
  EXPECT_EQ(run(common + " --force-scale -1").exit_code, 2);
  EXPECT_FALSE(fs::exists(*dir_ / "bad.png"));
}

TEST_F(RenderCli, UnwritablePictureExitsFour) {
  const Result r =
      run("render " + snapshot().string() + " --out " + (*dir_ / "no_such_dir" / "x.png").string());
  EXPECT_EQ(r.exit_code, 4);
  EXPECT_NE(r.output.find("no_such_dir"), std::string::npos) << r.output;
}

}  // namespace
