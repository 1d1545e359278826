// Writing the files of the offline runner and of `shearcell fetch` (their contents come from
// proto/: summary JSON, the CSVs, snapshot VTK). Every file is written to a temporary name,
// flushed, then renamed, so a reader never sees a half-written file.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

namespace shearcell::client {

/// Writes `content` to `path` atomically (temporary file, fsync, rename).
void write_file_atomically(const std::filesystem::path& path, const std::string& content);

void write_json(const std::filesystem::path& path, const nlohmann::json& document);

}  // namespace shearcell::client
