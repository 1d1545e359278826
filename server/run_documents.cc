#include "run_documents.h"

#include <bit>
#include <cstring>
#include <ctime>
#include <string_view>

#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/scene.h"

namespace shearcell::server {

using nlohmann::json;
using proto::ErrorCode;
using proto::ProtoError;

json formats_json() {
  json formats = {{"run", proto::kRunFormat},
                  {"scene", proto::kSceneFormat},
                  {"summary", proto::kSummaryFormat},
                  {"observables", proto::kObservablesFormat}};
  // Message types by name. "run" and "observables" name the documents: run/v1 (get/v1's
  // reply) is the run document itself, and the observables/v1 request is not listed.
  for (const char* type : {"state",       "control",    "obs",          "profile",
                           "log",         "heartbeat",  "snapshot",     "hello",
                           "hello_reply", "error",      "submit",       "submit_reply",
                           "list",        "list_reply", "delete_reply", "observables_reply",
                           "files_reply", "get_file",   "file",         "get_logs",
                           "logs_reply"}) {
    formats[type] = std::string(type) + "/v1";
  }
  return formats;
}

std::pair<proto::Run, bool> submit_create_request(RunEngine& engine, const json& body,
                                                  const std::string& idempotency_key) {
  // Validates the whole request, naming the key (scene.grains.count, labels.x, request_id).
  const proto::CreateRequest parsed = proto::parse_create_request(body);
  const bool wrapped = body.is_object() && body.contains("scene");
  std::string request_id = parsed.request_id;
  if (!idempotency_key.empty()) {
    if (!request_id.empty() && request_id != idempotency_key) {
      throw ProtoError(ErrorCode::invalid_argument, "request_id: \"" + request_id +
                                                        "\" differs from the Idempotency-Key \"" +
                                                        idempotency_key + "\"");
    }
    if (request_id.empty()) {
      // The same rules as a request_id in the body.
      proto::parse_create_request(json{{"scene", json::object()}, {"request_id", idempotency_key}});
      request_id = idempotency_key;
    }
  }
  return engine.submit(wrapped ? body["scene"] : body, parsed.labels, request_id);
}

ListQuery make_list_query(const std::optional<std::string>& state,
                          const std::vector<std::string>& label_selectors,
                          std::optional<std::uint64_t> limit, std::string page_token) {
  ListQuery query;
  if (state) {
    query.state = proto::parse_state(*state);
    if (!query.state) {
      throw ProtoError(ErrorCode::invalid_argument,
                       "state: expected PENDING, RUNNING, PAUSED, SUCCEEDED, FAILED or "
                       "CANCELLED, got \"" +
                           *state + "\"");
    }
  }
  for (const std::string& selector : label_selectors) {
    for (const auto& [k, v] : proto::parse_label_selector(selector)) query.labels[k] = v;
  }
  if (limit) {
    if (*limit < 1 || *limit > kMaxListLimit) {
      throw ProtoError(ErrorCode::invalid_argument, "limit: must be in [1, " +
                                                        std::to_string(kMaxListLimit) + "], got " +
                                                        std::to_string(*limit));
    }
    query.limit = static_cast<std::size_t>(*limit);
  }
  query.page_token = std::move(page_token);
  return query;
}

json list_page_json(const ListPage& page) {
  json runs = json::array();
  for (const proto::Run& run : page.runs) runs.push_back(proto::run_to_json(run));
  return {{"runs", runs}, {"next_page_token", page.next_page_token}};
}

const std::vector<std::string>& ObservableSamples::column_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> out;
    for (const auto& c : proto::observable_columns()) out.emplace_back(c.name);
    return out;
  }();
  return names;
}

json ObservableSamples::to_json() const {
  return {{"run", run},
          {"since_step", since_step},
          {"next_since_step", next_since_step},
          {"columns", proto::columns_json(proto::observable_columns(), rows)}};
}

std::string ObservableSamples::to_csv() const {
  // The page's names, without units: the header is the JSON document's keys.
  std::string out;
  for (const std::string& name : column_names()) {
    if (!out.empty()) out += ',';
    out += name;
  }
  out += '\n';
  for (const proto::SeriesRow& row : rows) out += proto::csv_line(proto::observable_columns(), row);
  return out;
}

ObservableSamples observable_samples(RunEngine& engine, const std::string& id,
                                     std::uint64_t since_step, std::size_t limit) {
  if (!is_valid_run_id(id) || !engine.get(id)) {
    throw ProtoError(ErrorCode::not_found, "no run " + id);
  }
  ObservableSamples out;
  out.run = id;
  out.since_step = since_step;
  out.next_since_step = since_step;
  for (const proto::SeriesRow& row : engine.series_rows(id, since_step)) {
    if (out.rows.size() >= limit) break;
    if (!row.shearing) continue;
    out.rows.push_back(row);
    out.next_since_step = row.step + 1;
  }
  return out;
}

json latest_profile_json(RunEngine& engine, const proto::Run& run) {
  const std::string& id = run.metadata.id;
  const std::optional<json> profile = engine.latest_profile(id);
  if (!profile) {
    throw ProtoError(ErrorCode::not_found,
                     run.spec.scene.observables.profiles
                         ? "run " + id + " has no profile yet"
                         : "run " + id + " measures no profiles (observables.profiles false)");
  }
  return *profile;
}

namespace {

std::string media_type_of(const std::string& name) {
  if (name.size() > 5 && name.compare(name.size() - 5, 5, ".json") == 0) return "application/json";
  if (name.size() > 4 && name.compare(name.size() - 4, 4, ".csv") == 0)
    return "text/csv; charset=utf-8";
  if (name.size() > 4 && name.compare(name.size() - 4, 4, ".vtu") == 0)
    return "application/xml";                // VTK XML, ASCII
  return "text/plain; charset=utf-8";  // snapshot.vtk: legacy VTK is ASCII
}

}  // namespace

RunFile run_file(RunEngine& engine, const proto::Run& run, const std::string& name) {
  const std::string& id = run.metadata.id;
  std::optional<std::string> content = engine.file(id, name);  // checks the name first
  if (!content) {
    std::string why = "run " + id + " has no " + name + " yet";
    if (name == "summary.json") why += " (written when the run ends)";
    if (name == "profiles.csv" || name == "angular.csv")
      why += " (written when the run ends; profiles/latest serves the profile while it runs)";
    if (name == "snapshot.vtk" || name == "snapshot.vtu") why += " (it has not started)";
    throw ProtoError(ErrorCode::not_found, why);
  }
  return {name, media_type_of(name), std::move(*content)};
}

json run_files_json(const RunEngine& engine, const proto::Run& run) {
  const std::vector<std::string> present = engine.available_files(run.metadata.id);
  json files = json::array();
  for (const std::string& name : RunEngine::served_files()) {
    files.push_back(
        {{"name", name},
         {"media_type", media_type_of(name)},
         {"available", std::find(present.begin(), present.end(), name) != present.end()}});
  }
  return {{"run", run.metadata.id}, {"files", std::move(files)}};
}

json run_logs_json(const RunEngine& engine, const proto::Run& run,
                   std::optional<std::uint64_t> tail) {
  std::vector<json> records = engine.logs(run.metadata.id);
  const std::size_t total = records.size();
  std::size_t first = 0;
  if (tail && *tail < total) first = total - static_cast<std::size_t>(*tail);
  json items = json::array();
  for (std::size_t i = first; i < total; ++i) items.push_back(std::move(records[i]));
  return {{"run", run.metadata.id}, {"items", std::move(items)}, {"total", total}};
}

Snapshot run_snapshot(RunEngine& engine, const proto::Run& run) {
  try {
    return engine.snapshot(run.metadata.id);
  } catch (const ProtoError& e) {
    if (e.code() != ErrorCode::not_found) throw;
    throw ProtoError(ErrorCode::conflict, "run " + run.metadata.id + " has no grains yet (" +
                                              std::string(proto::state_name(run.status.state)) +
                                              ")");
  }
}

// ---------------------------------------------------------------------------------------------
// Wire format

// ---------------------------------------------------------------------------------------------
// Wire format

double unix_seconds_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

std::string utc_timestamp(double unix_seconds) {
  const double whole = std::floor(unix_seconds);
  const std::time_t t = static_cast<std::time_t>(whole);
  int millis = static_cast<int>(std::lround((unix_seconds - whole) * 1000));
  std::time_t shown = t;
  if (millis >= 1000) {
    millis -= 1000;
    ++shown;
  }
  std::tm tm{};
  gmtime_r(&shown, &tm);
  char buf[64];
  std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, millis);
  return buf;
}

std::string message_type(EventKind kind) { return std::string(kind_name(kind)) + "/v1"; }

json event_header(const PublishedEvent& e) {
  return {{"protocol", proto::kProtocol},
          {"type", message_type(e.event.kind)},
          {"run", e.event.run},
          {"seq", e.seq},
          {"generation", e.event.generation},
          {"step", e.event.step},
          {"sim_time", e.event.sim_time},
          {"wall_time", utc_timestamp(e.wall_time)}};
}

json run_header(const std::string& type, std::uint64_t seq, const proto::Run& run) {
  return {{"protocol", proto::kProtocol},
          {"type", type},
          {"run", run.metadata.id},
          {"seq", seq},
          {"generation", run.metadata.generation},
          {"step", run.status.step},
          {"sim_time", run.status.time},
          {"wall_time", utc_timestamp(unix_seconds_now())}};
}

json daemon_header(const std::string& type, std::uint64_t seq) {
  return {{"protocol", proto::kProtocol},
          {"type", type},
          {"run", nullptr},
          {"seq", seq},
          {"generation", nullptr},
          {"step", nullptr},
          {"sim_time", nullptr},
          {"wall_time", utc_timestamp(unix_seconds_now())}};
}

json state_body(const proto::Run& run) {
  return {{"status", proto::status_to_json(run.status)},
          {"control", proto::control_to_json(run.spec.control)}};
}

FlowingColumns flowing_columns(const Snapshot& snapshot) {
  static const std::vector<std::string> kNames = {"x", "y", "vx", "vy", "omega", "r"};
  FlowingColumns out;
  out.names = kNames;
  std::vector<std::size_t> flowing;
  const std::size_t total = snapshot.columns.empty() ? 0 : snapshot.columns.front().size();
  for (std::size_t i = 0; i < total; ++i) {
    if (snapshot.kind.empty() || (i < snapshot.kind.size() && snapshot.kind[i] == 0)) {
      flowing.push_back(i);
    }
  }
  out.count = flowing.size();
  for (const std::string& name : kNames) {
    std::size_t k = 0;
    while (k < snapshot.names.size() && snapshot.names[k] != name) ++k;
    if (k == snapshot.names.size() || k >= snapshot.columns.size() ||
        snapshot.columns[k].size() != total) {
      throw ProtoError(ErrorCode::internal,
                       "snapshot: no column " + name + " of " + std::to_string(total) + " values");
    }
    std::vector<double> column;
    column.reserve(flowing.size());
    for (const std::size_t i : flowing) column.push_back(snapshot.columns[k][i]);
    out.columns.push_back(std::move(column));
  }
  return out;
}

json snapshot_body(const Snapshot& snapshot, const FlowingColumns& columns) {
  return {{"count", columns.count},
          {"dtype", "<f8"},
          {"columns", columns.names},
          {"cell_length", snapshot.length},
          {"height", snapshot.height}};
}

std::string little_endian_frame(const std::vector<double>& column) {
  std::string out(column.size() * sizeof(double), '\0');
  if constexpr (std::endian::native == std::endian::little) {
    if (!column.empty()) std::memcpy(out.data(), column.data(), out.size());
  } else {
    for (std::size_t i = 0; i < column.size(); ++i) {
      const auto bits = std::bit_cast<std::uint64_t>(column[i]);
      for (int b = 0; b < 8; ++b) out[i * 8 + b] = static_cast<char>((bits >> (8 * b)) & 0xff);
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------

}  // namespace shearcell::server
