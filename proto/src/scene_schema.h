// proto/scene.schema.json as built in (scene_schema.cc.in), so that every reader of scenes
// validates against the contract file itself, wherever the binary runs.
#pragma once

namespace shearcell::proto::detail {

const char* scene_schema_text();

}  // namespace shearcell::proto::detail
