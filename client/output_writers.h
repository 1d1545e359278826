// Writing the files of `shearcell fetch`, `render` and `sweep` (their contents come from
// proto/: summary JSON, the CSVs, snapshot VTK): every file is written to a temporary name,
// flushed, then renamed, so a reader never sees a half-written file. The one implementation
// is the run session's (session/run_sink.h).
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "shearcell/session/run_sink.h"

namespace shearcell::client {

using session::write_file_atomically;

void write_json(const std::filesystem::path& path, const nlohmann::json& document);

}  // namespace shearcell::client
