// shearcell: the command-line client. Offline: simulate, scene, render; against shearcelld
// (daemon_commands.h): submit, list, get, set, watch, pause, resume, cancel, delete, logs,
// fetch, sweep; keygen (CURVE keys) and completion. Bad arguments exit 2, as bad scenes do. Every command takes
// --output json (-o json), and then reports its errors as JSON too (cli_output.h).
#include <CLI/CLI.hpp>

#include <cstdio>

#include "cli_output.h"
#include "completion.h"
#include "daemon_commands.h"
#include "keygen.h"
#include "render.h"
#include "shearcell/proto/scene.h"
#include "simulate.h"

int main(int argc, char** argv) {
  CLI::App app{"shearcell: discrete simulation of dense granular plane shear flows"};
  app.set_version_flag("--version", std::string("shearcell 0.1.0"));
  app.require_subcommand(1);

  shearcell::client::SimulateOptions simulate;
  CLI::App* simulate_cmd =
      app.add_subcommand("simulate", "Run a scene in this process, without a server");
  simulate_cmd
      ->add_option("scene", simulate.scene_path,
                   "Scene file (JSON, shearcell/scene/v1); with --index, a sweep file")
      ->required()
      ->check(CLI::ExistingFile);
  simulate_cmd->add_option(
      "--index", simulate.index,
      "Run point INDEX (0 to points-1) of the sweep file given instead of a scene, into --out "
      "(what task INDEX of `sweep --emit-slurm-array` runs)");
  simulate_cmd->add_option("--out", simulate.out_dir, "Output directory")->required();
  simulate_cmd->add_flag("--quiet,-q", simulate.quiet, "No progress on stderr");
  simulate_cmd->add_flag("--resume", simulate.resume,
                         "Continue from OUT/checkpoint.bin (e.g. after raising run.shear_strain "
                         "or after Ctrl-C)");
  simulate_cmd->add_option("--set", simulate.overrides,
                           "Override a scene key, KEY.PATH=VALUE (repeatable), as on submit");
  const auto add_output = [](CLI::App* cmd, std::string& output, const char* json_help) {
    cmd->add_option("--output,-o", output, std::string("table (for people, default) or json (") +
                                               json_help + ")")
        ->check(CLI::IsMember({"table", "json"}))
        ->capture_default_str();
  };
  add_output(simulate_cmd, simulate.output, "summary.json on stdout");

  std::string scene_path;
  CLI::App* scene_cmd =
      app.add_subcommand("scene", "Validate a scene and print it with every default filled in");
  scene_cmd->add_option("scene", scene_path, "Scene file")->required()->check(CLI::ExistingFile);
  std::string scene_output = "json";
  scene_cmd->add_option("--output,-o", scene_output,
                        "json (the scene with every default, default) or table (a summary)")
      ->check(CLI::IsMember({"table", "json"}))
      ->capture_default_str();

  // The snapshot's existence and the option values are checked by run_render, so that
  // every bad input gets exit code 2 and a message naming the file.
  shearcell::client::RenderCommand render;
  CLI::App* render_cmd = app.add_subcommand(
      "render", "Draw a snapshot as the paper's Fig. 1: grains, black walls, force network");
  render_cmd->add_option("snapshot", render.snapshot_path, "Snapshot (snapshot.vtk of a run)")
      ->required();
  render_cmd->add_option("--out", render.out_path, "Picture, FILE.png or FILE.svg")->required();
  add_output(render_cmd, render.output, "what was drawn");
  render_cmd->add_option("--color", render.color,
                         "Flowing grains: none (grey) or velocity (v_x from 0 to the wall's V)")
      ->capture_default_str();
  render_cmd->add_flag("--no-forces", render.no_forces, "Leave out the contact force network");
  render_cmd->add_option("--width", render.width_pixels, "Picture width in pixels")
      ->capture_default_str();
  render_cmd->add_option("--force-scale", render.force_scale,
                         "Normal force drawn at --max-line-width (0: the snapshot's largest)")
      ->capture_default_str();
  render_cmd->add_option("--max-line-width", render.max_line_width,
                         "Width of the largest force segment, in mean grain diameters")
      ->capture_default_str();
  render_cmd->add_flag("--no-annotations", render.no_annotations,
                       "The bare cell: no strain and time label, scale bar, colour bar or "
                       "force legend");

  std::string shell;
  CLI::App* completion_cmd = app.add_subcommand(
      "completion", "Print a shell completion script: eval \"$(shearcell completion bash)\"");
  completion_cmd->add_option("shell", shell, "bash or zsh")
      ->required()
      ->check(CLI::IsMember({"bash", "zsh"}));

  shearcell::client::KeygenOptions keygen;
  CLI::App* keygen_cmd = app.add_subcommand(
      "keygen", "Make a CURVE keypair for shearcelld's ZeroMQ sockets: FILE and FILE.pub");
  keygen_cmd->add_option("--out", keygen.out, "Keypair file (FILE.pub gets the public key)")
      ->required();
  keygen_cmd->add_flag("--force", keygen.force, "Replace FILE and FILE.pub if they exist");
  add_output(keygen_cmd, keygen.output, "the public key and the files");

  shearcell::client::DaemonCommands daemon_commands(app);

  shearcell::client::set_json_errors(shearcell::client::wants_json_output(argc, argv));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0 || !shearcell::client::json_errors()) {
      const int code = app.exit(e);  // prints the help, the version or the error
      return code == 0 ? 0 : shearcell::client::kExitBadArguments;
    }
    shearcell::client::print_error(e.what(), shearcell::client::kExitBadArguments);
    return shearcell::client::kExitBadArguments;
  }
  if (*completion_cmd) {
    std::fputs(shearcell::client::completion_script(app, shell).c_str(), stdout);
    return 0;
  }

  if (*keygen_cmd) return shearcell::client::run_keygen(keygen);
  if (const auto code = daemon_commands.run()) return *code;
  if (*simulate_cmd) {
    if (!simulate.index) return shearcell::client::run_simulate(simulate);
    if (!simulate.overrides.empty()) {  // collect would tabulate values the sweep does not say
      shearcell::client::print_error(
          "simulate --index: --set is not allowed (change the sweep file's \"set\" instead)",
          shearcell::client::kExitBadArguments);
      return shearcell::client::kExitBadArguments;
    }
    return shearcell::client::run_sweep_point(simulate);
  }
  if (*render_cmd) return shearcell::client::run_render(render);
  if (*scene_cmd) {
    try {
      const shearcell::proto::Scene scene = shearcell::proto::load_scene_file(scene_path);
      if (scene_output == "json") {
        std::printf("%s\n", shearcell::proto::scene_to_json(scene).dump(2).c_str());
      } else {
        const nlohmann::json j = shearcell::proto::scene_to_json(scene);
        for (const char* part : {"name", "seed", "grains", "cell", "material", "control",
                                 "preparation", "numerics", "run", "steady_state"})
          if (j.contains(part)) std::printf("%-13s %s\n", part, j[part].dump().c_str());
      }
      return 0;
    } catch (const shearcell::proto::SceneError& e) {
      shearcell::client::print_error(e.what(), 2);
      return 2;
    }
  }
  return 0;
}
