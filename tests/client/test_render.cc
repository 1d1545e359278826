// Snapshots carry the contact network and `shearcell render` draws them as the paper's
// Fig. 1. In process: a hand-built system with one contact across x = 0 round-trips through
// vtk_snapshot and read_vtk_snapshot, and its picture shows that contact as two
// half-segments at the edges, not a line across the box. End to end: a small run's snapshot
// becomes a PNG of the announced size with black wall grains and an SVG; a missing or
// truncated snapshot, an unknown extension or a bad option exit 2 naming the file, an
// unwritable picture exits 4.
#include <cairo.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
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
  shearcell::client::render_snapshot(s, options, dir / "forces.png");
  options.forces = false;
  shearcell::client::render_snapshot(s, options, dir / "grains.png");

  const auto f = shearcell::client::picture_frame(s, 800);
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
  const auto f = shearcell::client::picture_frame(s, 200);
  EXPECT_LT(image.red_minus_blue(f.pixel_x(3), f.pixel_y(1)), -80);  // slow: blue
  EXPECT_GT(image.red_minus_blue(f.pixel_x(3), f.pixel_y(3)), 80);   // fast: red
  EXPECT_LT(image.grey(f.pixel_x(1), f.pixel_y(4)), 20);             // walls stay black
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
  const auto f = shearcell::client::picture_frame(s, 1600);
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
