#include "output_writers.h"

namespace shearcell::client {

void write_json(const std::filesystem::path& path, const nlohmann::json& document) {
  write_file_atomically(path, document.dump(2) + "\n");
}

}  // namespace shearcell::client
