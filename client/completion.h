// `shearcell completion bash|zsh`: a shell completion script made from the command line's own
// definition (every subcommand and its options, the choices of --output), so it cannot fall
// behind it. zsh loads the bash script through bashcompinit.
#pragma once

#include <string>

namespace CLI {
class App;
}

namespace shearcell::client {

/// The script for `shell` ("bash" or "zsh"); std::invalid_argument for another shell.
std::string completion_script(const CLI::App& app, const std::string& shell);

}  // namespace shearcell::client
