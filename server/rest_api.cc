// Routes of proto/openapi.json on cpp-httplib. Each handler parses its parameters, makes one
// RunEngine call and writes the result; every failure is a proto::ProtoError by the time it
// reaches guard(), which writes the problem document. httplib's own refusals (unknown route,
// body over the limit) pass through its error handler, which writes problems too.
//
// Event streams (/events) are httplib chunked responses: the content provider is called
// again and again on one of the server's threads; each call waits up to a poll interval for
// the stream's bounded queue, writes what came (or a heartbeat comment), and returns. The bus
// never waits for it. A stream whose queue overflowed is closed, as DAEMON.md says: the
// client reconnects with Last-Event-ID and is replayed the gap, or told to resync.
#include "rest_api.h"

#include <httplib.h>

#include <algorithm>
#include <atomic>
#include <charconv>
#include <cmath>
#include <fstream>
#include <mutex>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include "metric_families.h"
#include "run_store.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/scene.h"
#include "tls_context.h"

namespace shearcell::server {

namespace {

using nlohmann::json;
using proto::ErrorCode;
using proto::ProtoError;
using Clock = std::chrono::steady_clock;

// When the request this HTTP thread serves arrived (set before routing, read by the logger
// after the response: both run on the thread that serves the request).
thread_local Clock::time_point request_start;

constexpr const char* kJson = "application/json";
constexpr const char* kProblem = "application/problem+json";
constexpr const char* kCsv = "text/csv";
constexpr const char* kRunId = "([^/:]+)";  // checked by is_valid_run_id, so any junk is a 404
constexpr auto kPollInterval = std::chrono::milliseconds(250);
constexpr double kTerminalGraceSeconds = 2;  // for the final state event after the store's

/// JSON text; bytes that are not UTF-8 (a detail may echo what the client sent) become U+FFFD
/// instead of throwing.
std::string dump_text(const json& doc) {
  return doc.dump(-1, ' ', false, json::error_handler_t::replace);
}

void write_problem(httplib::Response& res, ErrorCode code, const std::string& detail,
                   const std::string& instance) {
  res.status = proto::http_status(code);
  res.set_content(dump_text(proto::problem_json(code, detail, instance)), kProblem);
  if (code == ErrorCode::unavailable) res.set_header("Retry-After", "1");
}

void write_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(dump_text(body), kJson);
}

std::string etag(std::uint64_t generation) { return "\"" + std::to_string(generation) + "\""; }

void write_run(httplib::Response& res, int status, const proto::Run& run) {
  res.set_header("ETag", etag(run.metadata.generation));
  write_json(res, status, proto::run_to_json(run));
}

json parse_body(const std::string& body) {
  try {
    return proto::parse_json_text(body);
  } catch (const proto::JsonTextError& e) {
    throw ProtoError(ErrorCode::invalid_argument,
                     (e.key_path().empty() ? "body: " : "body.") + std::string(e.what()));
  }
}

std::uint64_t parse_unsigned(const std::string& text, const std::string& name) {
  std::uint64_t value = 0;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, value);
  if (text.empty() || ec != std::errc() || ptr != end) {
    throw ProtoError(ErrorCode::invalid_argument,
                     name + ": expected a non-negative integer, got \"" + text + "\"");
  }
  return value;
}

/// If-Match: "3", 3, W/"3" or * (any generation).
std::optional<std::uint64_t> parse_if_match(const httplib::Request& req) {
  if (!req.has_header("If-Match")) return std::nullopt;
  std::string value = req.get_header_value("If-Match");
  value.erase(0, value.find_first_not_of(" \t"));
  value.erase(value.find_last_not_of(" \t") + 1);
  if (value == "*") return std::nullopt;
  if (value.rfind("W/", 0) == 0) value = value.substr(2);
  if (value.size() >= 2 && value.front() == '"' && value.back() == '"') {
    value = value.substr(1, value.size() - 2);
  }
  try {
    return parse_unsigned(value, "If-Match");
  } catch (const ProtoError&) {
    throw ProtoError(
        ErrorCode::invalid_argument,
        "If-Match: expected a generation such as \"3\", got " + req.get_header_value("If-Match"));
  }
}


/// The values of query parameter `name`, read from the raw target: httplib's own parser keeps
/// only the text after the last '=' of a pair, and a label selector "k=v" has one inside.
std::vector<std::string> raw_query_values(const httplib::Request& req, const std::string& name) {
  std::vector<std::string> out;
  const std::size_t question = req.target.find('?');
  if (question == std::string::npos) return out;
  std::size_t start = question + 1;
  while (start <= req.target.size()) {
    std::size_t end = req.target.find('&', start);
    if (end == std::string::npos) end = req.target.size();
    const std::string pair = req.target.substr(start, end - start);
    const std::size_t eq = pair.find('=');
    const std::string key = httplib::detail::decode_url(pair.substr(0, eq), true);
    if (key == name) {
      out.push_back(eq == std::string::npos
                        ? std::string()
                        : httplib::detail::decode_url(pair.substr(eq + 1), true));
    }
    start = end + 1;
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Routes for the request counter: a fixed set, so that the label's cardinality is bounded.

std::string route_label(const httplib::Request& req) {
  static const std::vector<std::pair<std::regex, std::string>> routes = {
      {std::regex("/v1/runs/[^/]+:[a-z]+"), "/v1/runs/{id}:action"},
      {std::regex("/v1/runs/[^/:]+/observables"), "/v1/runs/{id}/observables"},
      {std::regex("/v1/runs/[^/:]+/profiles/latest"), "/v1/runs/{id}/profiles/latest"},
      {std::regex("/v1/runs/[^/:]+/snapshot"), "/v1/runs/{id}/snapshot"},
      {std::regex("/v1/runs/[^/:]+/files"), "/v1/runs/{id}/files"},
      {std::regex("/v1/runs/[^/:]+/files/[^/]+"), "/v1/runs/{id}/files/{name}"},
      {std::regex("/v1/runs/[^/:]+/logs"), "/v1/runs/{id}/logs"},
      {std::regex("/v1/runs/[^/:]+/events"), "/v1/runs/{id}/events"},
      {std::regex("/v1/runs/[^/:]+"), "/v1/runs/{id}"},
      {std::regex("/ui/.+"), "/ui/{file}"},
  };
  static const std::set<std::string> fixed = {"/", "/v1", "/v1/runs", "/v1/openapi.json",
                                              "/livez", "/readyz",  "/metrics"};
  if (fixed.count(req.path)) return req.method + " " + req.path;
  for (const auto& [pattern, name] : routes) {
    if (std::regex_match(req.path, pattern)) return req.method + " " + name;
  }
  return "other";
}

}  // namespace


// ---------------------------------------------------------------------------------------------

struct RestApi::Impl {
  RunEngine& engine;
  EventBus& bus;
  const RestConfig config;
  std::unique_ptr<httplib::Server> owned_server;  // an SSLServer with TLS
  httplib::Server& server;
  std::thread thread;
  std::atomic<bool> shutting_down{false};
  std::atomic<bool> stopped{false};
  int bound_port = 0;
  std::string openapi;  // read once at start
  std::atomic<std::size_t> open_streams{0};

  mutable std::mutex metrics_mutex;
  std::uint64_t closed_stream_drops = 0;
  std::set<std::shared_ptr<EventQueue>> stream_queues;
  DaemonMetrics metrics;

  Impl(RunEngine& e, EventBus& b, RestConfig c)
      : engine(e),
        bus(b),
        config(std::move(c)),
        owned_server(make_server(config)),
        server(*owned_server),
        metrics(e, config.metrics) {}

  static std::unique_ptr<httplib::Server> make_server(const RestConfig& config);

  void install();
  std::optional<Principal> authenticate(const httplib::Request& req) const;

  /// Runs `handler`, turning every exception into a problem response.
  template <class Handler>
  httplib::Server::Handler guard(Handler handler) {
    return [this, handler](const httplib::Request& req, httplib::Response& res) {
      try {
        handler(req, res);
      } catch (const ProtoError& e) {
        write_problem(res, e.code(), e.what(), req.path);
      } catch (const StoreArgumentError& e) {
        write_problem(res, ErrorCode::invalid_argument, e.what(), req.path);
      } catch (const proto::SceneError& e) {
        write_problem(res, ErrorCode::invalid_argument, e.what(), req.path);
      } catch (const std::exception& e) {
        write_problem(res, ErrorCode::internal, e.what(), req.path);
      }
    };
  }

  proto::Run require_run(const std::string& id) const {
    if (!is_valid_run_id(id)) throw ProtoError(ErrorCode::not_found, "no run " + id);
    std::optional<proto::Run> run = engine.get(id);
    if (!run) throw ProtoError(ErrorCode::not_found, "no run " + id);
    return *run;
  }

  // Handlers
  void service_info(const httplib::Request& req, httplib::Response& res) const;
  void dashboard_file(const httplib::Request& req, httplib::Response& res) const;
  void create_run(const httplib::Request& req, httplib::Response& res);
  void list_runs(const httplib::Request& req, httplib::Response& res) const;
  void patch_run(const httplib::Request& req, httplib::Response& res);
  void delete_run(const httplib::Request& req, httplib::Response& res);
  void run_action(const httplib::Request& req, httplib::Response& res);
  void observables(const httplib::Request& req, httplib::Response& res) const;
  void latest_profile(const httplib::Request& req, httplib::Response& res) const;
  void snapshot(const httplib::Request& req, httplib::Response& res);
  void events(const httplib::Request& req, httplib::Response& res);
  std::string metrics_text();
};

std::optional<Principal> RestApi::Impl::authenticate(const httplib::Request& req) const {
  if (!config.access || config.access->open()) return Principal{Scope::admin, ""};
  const std::string value = req.get_header_value("Authorization");
  const std::string prefix = "Bearer ";
  if (value.size() <= prefix.size() || value.compare(0, prefix.size(), prefix) != 0) {
    return std::nullopt;
  }
  return config.access->find(std::string_view(value).substr(prefix.size()));
}

// The scope a request needs: reading is read, changing is control, deleting is admin.
static Scope needed_scope(const std::string& method) {
  if (method == "DELETE") return Scope::admin;
  if (method == "POST" || method == "PATCH" || method == "PUT") return Scope::control;
  return Scope::read;
}

void RestApi::Impl::install() {
  server.new_task_queue = [n = config.threads] { return new httplib::ThreadPool(n); };
  server.set_payload_max_length(config.max_body_bytes);
  server.set_keep_alive_max_count(100);
  server.set_read_timeout(10);
  server.set_write_timeout(10);

  // Authentication and shutdown come before routing (and before a body is read).
  server.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    request_start = Clock::now();  // this thread's request, until the logger reads it
    // The probes, and the dashboard's own files (no run data in them: the page asks for a
    // token and sends it with every API call), need none.
    const bool open_path = req.path == "/livez" || req.path == "/readyz" ||
                           (req.method == "GET" && (req.path == "/" || req.path.rfind("/ui/", 0) == 0));
    if (!open_path) {
      const auto principal = authenticate(req);
      if (!principal) {
        res.set_header("WWW-Authenticate", "Bearer");
        write_problem(res, ErrorCode::unauthenticated,
                      req.has_header("Authorization") ? "wrong bearer token"
                                                      : "Authorization: Bearer <token> required",
                      req.path);
        return httplib::Server::HandlerResponse::Handled;
      }
      const Scope needed = needed_scope(req.method);
      if (!principal->may(needed)) {
        res.set_header("WWW-Authenticate",
                       "Bearer error=\"insufficient_scope\", scope=\"" +
                           std::string(scope_name(needed)) + "\"");
        write_problem(res, ErrorCode::permission_denied,
                      req.method + " " + req.path + " needs a token of scope " +
                          std::string(scope_name(needed)) + "; this one has scope " +
                          std::string(scope_name(principal->scope)),
                      req.path);
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    if (shutting_down && req.path != "/livez") {
      write_problem(res, ErrorCode::unavailable, "shearcelld is shutting down", req.path);
      return httplib::Server::HandlerResponse::Handled;
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });
  // httplib's own refusals: no route (404), body over the limit (413), bad request (400).
  server.set_error_handler(httplib::Server::HandlerWithResponse([this](const httplib::Request& req,
                                                                       httplib::Response& res) {
    if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;
    if (res.status == 404) {
      write_problem(res, ErrorCode::not_found, "no route " + req.method + " " + req.path, req.path);
    } else if (res.status == 413) {
      write_problem(
          res, ErrorCode::payload_too_large,
          "body: larger than the limit of " + std::to_string(config.max_body_bytes) + " bytes",
          req.path);
    } else if (res.status >= 500) {
      write_problem(res, ErrorCode::internal, "HTTP " + std::to_string(res.status), req.path);
    } else {
      const int status = res.status;
      write_problem(res, ErrorCode::invalid_argument, "malformed request", req.path);
      res.status = status;  // 400, 414, 416, ...: keep httplib's status
    }
    return httplib::Server::HandlerResponse::Handled;
  }));
  server.set_exception_handler(
      [](const httplib::Request& req, httplib::Response& res, std::exception_ptr ep) {
        std::string what = "unknown exception";
        try {
          std::rethrow_exception(ep);
        } catch (const std::exception& e) {
          what = e.what();
        } catch (...) {
        }
        write_problem(res, ErrorCode::internal, what, req.path);
      });
  server.set_logger([this](const httplib::Request& req, const httplib::Response& res) {
    metrics.observe_request(route_label(req), res.status,
                            std::chrono::duration<double>(Clock::now() - request_start).count());
  });

  server.Get("/livez", [](const httplib::Request&, httplib::Response& res) {
    res.set_content("ok\n", "text/plain");
  });
  server.Get("/readyz", [this](const httplib::Request& req, httplib::Response& res) {
    const std::optional<std::string> storage = engine.storage_problem();  // a full disk
    if (engine.ready() && !shutting_down && !storage) {
      res.set_content("ok\n", "text/plain");
    } else {
      write_problem(res, ErrorCode::unavailable,
                    shutting_down ? "shutting down" : !engine.ready() ? "starting" : *storage,
                    req.path);
    }
  });
  server.Get("/metrics", guard([this](const httplib::Request&, httplib::Response& res) {
               res.set_content(metrics_text(), "text/plain; version=0.0.4");
             }));
  server.Get("/", guard([this](const httplib::Request& req, httplib::Response& res) {
               dashboard_file(req, res);
             }));
  server.Get(R"(/ui/.+)", guard([this](const httplib::Request& req, httplib::Response& res) {
               dashboard_file(req, res);
             }));
  server.Get("/v1", guard([this](const httplib::Request& req, httplib::Response& res) {
               service_info(req, res);
             }));
  server.Get("/v1/openapi.json", guard([this](const httplib::Request& req, httplib::Response& res) {
               if (openapi.empty()) {
                 throw ProtoError(ErrorCode::not_found,
                                  "openapi.json not found under " + config.proto_dir.string());
               }
               (void)req;
               res.set_content(openapi, kJson);
             }));
  server.Post("/v1/runs", guard([this](const httplib::Request& req, httplib::Response& res) {
                create_run(req, res);
              }));
  server.Get("/v1/runs", guard([this](const httplib::Request& req, httplib::Response& res) {
               list_runs(req, res);
             }));
  const std::string run_path = std::string("/v1/runs/") + kRunId;
  server.Get(run_path, guard([this](const httplib::Request& req, httplib::Response& res) {
               write_run(res, 200, require_run(req.matches[1]));
             }));
  server.Patch(run_path, guard([this](const httplib::Request& req, httplib::Response& res) {
                 patch_run(req, res);
               }));
  server.Delete(run_path, guard([this](const httplib::Request& req, httplib::Response& res) {
                  delete_run(req, res);
                }));
  server.Post(
      run_path + ":(pause|resume|cancel)",
      guard([this](const httplib::Request& req, httplib::Response& res) { run_action(req, res); }));
  server.Get(run_path + "/observables",
             guard([this](const httplib::Request& req, httplib::Response& res) {
               observables(req, res);
             }));
  server.Get(run_path + "/profiles/latest",
             guard([this](const httplib::Request& req, httplib::Response& res) {
               latest_profile(req, res);
             }));
  server.Get(run_path + "/snapshot", guard([this](const httplib::Request& req,
                                                  httplib::Response& res) { snapshot(req, res); }));
  server.Get(run_path + "/files",
             guard([this](const httplib::Request& req, httplib::Response& res) {
               write_json(res, 200, run_files_json(engine, require_run(req.matches[1])));
             }));
  server.Get(run_path + "/files/([^/]+)",
             guard([this](const httplib::Request& req, httplib::Response& res) {
               RunFile file = run_file(engine, require_run(req.matches[1]), req.matches[2]);
               res.set_content(std::move(file.content), file.media_type);
             }));
  server.Get(run_path + "/logs", guard([this](const httplib::Request& req, httplib::Response& res) {
               std::optional<std::uint64_t> tail;
               if (req.has_param("tail"))
                 tail = parse_unsigned(req.get_param_value("tail"), "tail");
               write_json(res, 200, run_logs_json(engine, require_run(req.matches[1]), tail));
             }));
  server.Get(run_path + "/events", guard([this](const httplib::Request& req,
                                                httplib::Response& res) { events(req, res); }));
}

void RestApi::Impl::service_info(const httplib::Request& req, httplib::Response& res) const {
  const auto principal = authenticate(req);
  write_json(res, 200,
             {{"service", "shearcelld"},
              {"version", config.version},
              {"api", "v1"},
              {"protocols", {proto::kProtocol}},
              {"formats", formats_json()},
              {"zmq", config.zmq_endpoints},
              // What the caller's token may do: the dashboard shows no controls to a read one.
              {"access",
               {{"scope", principal ? scope_name(principal->scope) : "none"},
                {"name", principal ? principal->name : ""},
                {"tokens", config.access && !config.access->open()}}}});
}

void RestApi::Impl::dashboard_file(const httplib::Request& req, httplib::Response& res) const {
  // "/" is index.html; /ui/<name> a file of web/ (one level, no dot files); /ui/vendor/<name>
  // the chart library, from Debian's libjs-dygraphs.
  std::filesystem::path file;
  std::string name = req.path == "/" ? "index.html" : req.path.substr(4);
  const bool vendor = name.rfind("vendor/", 0) == 0;
  if (vendor) name = name.substr(7);
  const bool plain = !name.empty() && name[0] != '.' &&
                     name.find_first_not_of("abcdefghijklmnopqrstuvwxyz0123456789._-") ==
                         std::string::npos;
  if (plain) file = vendor ? config.js_dir / "dygraphs" / name : config.web_dir / name;
  std::ifstream in(file, std::ios::binary);
  if (!plain || file.empty() || !in) {
    write_problem(res, ErrorCode::not_found, "no dashboard file " + req.path, req.path);
    return;
  }
  std::stringstream text;
  text << in.rdbuf();
  const auto ends = [&](const char* suffix) {
    const std::string s = suffix;
    return name.size() >= s.size() && name.compare(name.size() - s.size(), s.size(), s) == 0;
  };
  const char* type = ends(".html") ? "text/html; charset=utf-8"
                     : ends(".js") ? "text/javascript; charset=utf-8"
                     : ends(".css") ? "text/css; charset=utf-8"
                     : ends(".svg") ? "image/svg+xml"
                                    : "application/octet-stream";
  res.set_header("Cache-Control", "no-cache");
  res.set_header("Content-Security-Policy",
                 "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'");
  res.set_content(text.str(), type);
}

void RestApi::Impl::create_run(const httplib::Request& req, httplib::Response& res) {
  const json body = parse_body(req.body);
  const std::string key =
      req.has_header("Idempotency-Key") ? req.get_header_value("Idempotency-Key") : "";
  auto [run, created] = submit_create_request(engine, body, key);
  res.set_header("Location", "/v1/runs/" + run.metadata.id);
  write_run(res, created ? 201 : 200, run);
}

void RestApi::Impl::list_runs(const httplib::Request& req, httplib::Response& res) const {
  std::optional<std::string> state;
  if (req.has_param("state")) state = req.get_param_value("state");
  // label_selector is the contract's name; label is accepted too.
  std::vector<std::string> selectors;
  for (const char* name : {"label_selector", "label"}) {
    for (std::string& selector : raw_query_values(req, name))
      selectors.push_back(std::move(selector));
  }
  std::optional<std::uint64_t> limit;
  if (req.has_param("limit")) limit = parse_unsigned(req.get_param_value("limit"), "limit");
  const std::string page_token =
      req.has_param("page_token") ? req.get_param_value("page_token") : "";
  const ListPage page = engine.list(make_list_query(state, selectors, limit, page_token));
  write_json(res, 200, list_page_json(page));
}

void RestApi::Impl::patch_run(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  require_run(id);
  const std::optional<std::uint64_t> if_match = parse_if_match(req);
  const json patch = parse_body(req.body);
  if (!patch.is_object()) {
    throw ProtoError(ErrorCode::invalid_argument,
                     "control: the body must be a JSON object (a merge patch of spec.control)");
  }
  const json source = {{"via", "rest"},
                       {"request", "PATCH /v1/runs/" + id},
                       {"peer", req.remote_addr + ":" + std::to_string(req.remote_port)}};
  write_run(res, 200, engine.patch_control(id, patch, if_match, source));
}

void RestApi::Impl::delete_run(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  require_run(id);
  engine.remove(id);  // a live run is cancelled first (DAEMON.md, States)
  res.status = 204;
}

void RestApi::Impl::run_action(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  const std::string action = req.matches[2];
  require_run(id);
  if (action == "pause") {
    write_run(res, 200, engine.pause(id));
  } else if (action == "resume") {
    write_run(res, 200, engine.resume(id));
  } else {
    write_run(res, 200, engine.cancel(id));
  }
}

void RestApi::Impl::observables(const httplib::Request& req, httplib::Response& res) const {
  const std::string id = req.matches[1];
  require_run(id);
  std::uint64_t since_step = 0;
  if (req.has_param("since_step")) {
    since_step = parse_unsigned(req.get_param_value("since_step"), "since_step");
  }
  std::string format = req.has_param("format") ? req.get_param_value("format") : "";
  if (format.empty()) {
    format = req.get_header_value("Accept").find(kCsv) != std::string::npos ? "csv" : "json";
  }
  if (format != "json" && format != "csv") {
    throw ProtoError(ErrorCode::invalid_argument,
                     "format: expected json or csv, got \"" + format + "\"");
  }
  const ObservableSamples samples =
      observable_samples(engine, id, since_step, config.max_observable_rows);
  if (format == "csv") {
    res.set_header("Shearcell-Next-Since-Step", std::to_string(samples.next_since_step));
    res.set_content(samples.to_csv(), "text/csv; charset=utf-8");
    return;
  }
  write_json(res, 200, samples.to_json());
}

void RestApi::Impl::latest_profile(const httplib::Request& req, httplib::Response& res) const {
  const std::string id = req.matches[1];
  const proto::Run run = require_run(id);
  const bool csv = (req.has_param("format") && req.get_param_value("format") == "csv") ||
                   req.get_header_value("Accept").find(kCsv) != std::string::npos;
  if (req.has_param("format") && req.get_param_value("format") != "csv" &&
      req.get_param_value("format") != "json") {
    throw ProtoError(ErrorCode::invalid_argument,
                     "format: expected json or csv, got \"" + req.get_param_value("format") + "\"");
  }
  if (csv) {
    const std::optional<std::string> file = engine.file(id, "profiles.csv");
    if (!file) throw ProtoError(ErrorCode::not_found, "run " + id + " has no profiles.csv yet");
    res.set_content(*file, "text/csv; charset=utf-8");
    return;
  }
  write_json(res, 200, latest_profile_json(engine, run));
}

void RestApi::Impl::snapshot(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  const Snapshot snap = run_snapshot(engine, require_run(id));
  const FlowingColumns flowing = flowing_columns(snap);
  const bool binary =
      req.get_header_value("Accept").find("application/octet-stream") != std::string::npos ||
      (req.has_param("format") && req.get_param_value("format") == "binary");
  if (binary) {
    std::string out;
    out.reserve(flowing.count * flowing.columns.size() * sizeof(double));
    for (const auto& column : flowing.columns) out += little_endian_frame(column);
    std::string names;
    for (const std::string& n : flowing.names) names += (names.empty() ? "" : ",") + n;
    res.set_header("Shearcell-Count", std::to_string(flowing.count));
    res.set_header("Shearcell-Columns", names);
    res.set_header("Shearcell-Step", std::to_string(snap.step));
    res.set_content(out, "application/octet-stream");
    return;
  }
  json columns = json::object();
  for (std::size_t k = 0; k < flowing.names.size(); ++k) {
    columns[flowing.names[k]] = flowing.columns[k];
  }
  write_json(res, 200,
             {{"step", snap.step},
              {"time", snap.time},
              {"body", snapshot_body(snap, flowing)},
              {"columns", columns}});
}

// ---------------------------------------------------------------------------------------------
// Server-Sent Events

namespace {

std::string sse_frame(const PublishedEvent& e) {
  const json data = {{"header", event_header(e)}, {"body", e.event.body}};
  return "id: " + std::to_string(e.event_id) + "\nevent: " + kind_name(e.event.kind) +
         "\ndata: " + data.dump() + "\n\n";
}

/// The current state as a state event, seq = the state topic's last seq. `id` is the run's
/// last event id read BEFORE the run: the state includes at least every change up to it, and
/// events published after that read follow with larger ids (read after, a later id would put
/// the frame ahead of events the queue still holds, and ids would go backwards).
std::string sse_state_frame(const proto::Run& run, const EventBus& bus, std::uint64_t id) {
  const auto seqs = bus.last_sequences();
  const auto it = seqs.find(topic_of(run.metadata.id, EventKind::state));
  const std::uint64_t seq = it == seqs.end() ? 0 : it->second;
  const json data = {{"header", run_header("state/v1", seq, run)}, {"body", state_body(run)}};
  std::string frame;
  if (id > 0) frame += "id: " + std::to_string(id) + "\n";
  return frame + "event: state\ndata: " + data.dump() + "\n\n";
}

}  // namespace

void RestApi::Impl::events(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  require_run(id);
  std::optional<std::uint64_t> last_event_id;
  if (req.has_header("Last-Event-ID")) {
    last_event_id = parse_unsigned(req.get_header_value("Last-Event-ID"), "Last-Event-ID");
  } else if (req.has_param("last_event_id")) {
    last_event_id = parse_unsigned(req.get_param_value("last_event_id"), "last_event_id");
  }
  if (open_streams.fetch_add(1) >= config.max_event_streams) {
    --open_streams;
    throw ProtoError(ErrorCode::unavailable, "too many event streams open (" +
                                                 std::to_string(config.max_event_streams) + ")");
  }

  struct Stream {
    std::shared_ptr<EventQueue> queue;
    std::deque<std::string> pending;
    std::uint64_t last_sent = 0;
    bool terminal_seen = false;
    Clock::time_point last_write = Clock::now();
    Clock::time_point last_check = Clock::now();
    std::optional<Clock::time_point> terminal_since;
  };
  auto stream = std::make_shared<Stream>();
  // Subscribe before looking at the replay buffer and the state, so nothing falls between.
  stream->queue = bus.subscribe(
      config.event_queue_capacity,
      {EventKind::state, EventKind::obs, EventKind::profile, EventKind::log, EventKind::control},
      id);
  {
    std::lock_guard lock(metrics_mutex);
    stream_queues.insert(stream->queue);
  }
  try {
    const std::uint64_t newest = bus.last_event_id(id);
    if (!last_event_id) {
      const proto::Run run = require_run(id);
      stream->pending.push_back(sse_state_frame(run, bus, newest));
      stream->last_sent = newest;
      stream->terminal_seen = proto::is_terminal(run.status.state);
    } else {
      const auto kept = bus.replay(id, 0);
      // Lost: the counter restarted (daemon restart), or the ring dropped events after it.
      const bool restarted = *last_event_id > newest;
      const bool evicted = !kept.empty() && kept.size() >= config.replay_capacity &&
                           kept.front()->event_id > *last_event_id + 1;
      if (restarted || evicted) {
        stream->pending.push_back(
            "event: resync\ndata: " +
            json{{"run", id},
                 {"last_event_id", *last_event_id},
                 {"reason", restarted ? "the daemon restarted" : "events no longer buffered"}}
                .dump() +
            "\n\n");
        const proto::Run run = require_run(id);
        stream->pending.push_back(sse_state_frame(run, bus, newest));
        stream->last_sent = newest;
        stream->terminal_seen = proto::is_terminal(run.status.state);
      } else {
        stream->last_sent = *last_event_id;
        for (const auto& e : kept) {
          if (e->event_id <= stream->last_sent) continue;
          stream->pending.push_back(sse_frame(*e));
          stream->last_sent = e->event_id;
          if (e->event.kind == EventKind::state) {
            const json& s = e->event.body.value("status", json::object());
            const auto state = proto::parse_state(s.value("state", ""));
            if (state && proto::is_terminal(*state)) stream->terminal_seen = true;
          }
        }
      }
    }
  } catch (...) {
    bus.unsubscribe(stream->queue);
    {
      std::lock_guard lock(metrics_mutex);
      stream_queues.erase(stream->queue);
    }
    --open_streams;
    throw;
  }

  res.set_header("Cache-Control", "no-cache");
  res.set_header("X-Accel-Buffering", "no");
  const auto heartbeat = std::chrono::duration<double>(config.sse_heartbeat_seconds);
  res.set_chunked_content_provider(
      "text/event-stream",
      [this, stream, id, heartbeat](std::size_t, httplib::DataSink& sink) {
        if (shutting_down || stopped) {
          sink.done();
          return true;
        }
        auto write = [&](const std::string& text) {
          stream->last_write = Clock::now();
          return sink.write(text.data(), text.size());
        };
        if (!stream->pending.empty()) {
          std::string text;
          while (!stream->pending.empty()) {
            text += stream->pending.front();
            stream->pending.pop_front();
          }
          return write(text);
        }
        // A client that fell behind the queue is let go (DAEMON.md): it reconnects with
        // Last-Event-ID and is replayed what it missed.
        if (stream->queue->dropped() > 0) {
          sink.done();
          return true;
        }
        if (auto event = stream->queue->pop(kPollInterval)) {
          const PublishedEvent& e = **event;
          if (e.event_id <= stream->last_sent) return true;
          stream->last_sent = e.event_id;
          if (e.event.kind == EventKind::state) {
            const json& s = e.event.body.value("status", json::object());
            const auto state = proto::parse_state(s.value("state", ""));
            if (state && proto::is_terminal(*state)) stream->terminal_seen = true;
          }
          return write(sse_frame(e));
        }
        // Idle. The stream ends once the run is terminal and its last events are out.
        if (stream->terminal_seen && stream->queue->size() == 0) {
          sink.done();
          return true;
        }
        const auto now = Clock::now();
        if (now - stream->last_check >= std::chrono::seconds(1)) {
          stream->last_check = now;
          const std::optional<proto::Run> run = engine.get(id);
          if (!run) {
            sink.done();  // deleted
            return true;
          }
          if (proto::is_terminal(run->status.state)) {
            if (!stream->terminal_since) stream->terminal_since = now;
            if (now - *stream->terminal_since >=
                std::chrono::duration<double>(kTerminalGraceSeconds)) {
              sink.done();
              return true;
            }
          }
        }
        if (now - stream->last_write >= heartbeat) return write(": heartbeat\n\n");
        return true;
      },
      [this, stream](bool) {
        bus.unsubscribe(stream->queue);
        std::lock_guard lock(metrics_mutex);
        closed_stream_drops += stream->queue->dropped();
        stream_queues.erase(stream->queue);
        --open_streams;
      });
}

// ---------------------------------------------------------------------------------------------
// Metrics

std::string RestApi::Impl::metrics_text() {
  using metrics::add;
  std::uint64_t dropped = 0;
  std::size_t streams = 0;
  {
    std::lock_guard lock(metrics_mutex);
    dropped = closed_stream_drops;
    for (const auto& q : stream_queues) dropped += q->dropped();
    streams = stream_queues.size();
  }
  std::vector<prometheus::MetricFamily> more;
  auto drops = metrics::counter("shearcell_events_dropped_total",
                                "Events dropped for slow consumers, by consumer.");
  add(drops, static_cast<double>(dropped), {{"consumer", "sse"}});
  if (config.zmq_dropped)
    add(drops, static_cast<double>(config.zmq_dropped()), {{"consumer", "zmq"}});
  more.push_back(std::move(drops));
  auto open = metrics::gauge("shearcell_event_streams", "Open /events connections.");
  add(open, static_cast<double>(streams));
  more.push_back(std::move(open));
  if (config.extra_metrics)
    for (auto& f : config.extra_metrics()) more.push_back(std::move(f));
  return metrics.text(more);
}

std::unique_ptr<httplib::Server> RestApi::Impl::make_server(const RestConfig& config) {
  if (config.tls_cert.empty()) return std::make_unique<httplib::Server>();
  std::string error;
  auto server = std::make_unique<httplib::SSLServer>([&](SSL_CTX& ctx) {
    try {
      load_tls_credentials(ctx, config.tls_cert, config.tls_key);
      return true;
    } catch (const std::exception& e) {
      error = e.what();
      return false;
    }
  });
  if (!server->is_valid()) {
    throw std::runtime_error("cannot serve HTTPS: " + (error.empty() ? "OpenSSL failed" : error));
  }
  return server;
}

// ---------------------------------------------------------------------------------------------

RestApi::RestApi(RunEngine& engine, EventBus& bus, RestConfig config)
    : impl_(std::make_unique<Impl>(engine, bus, std::move(config))) {}

RestApi::~RestApi() { stop(); }

int RestApi::start() {
  Impl& s = *impl_;
  if (!s.config.proto_dir.empty()) {
    std::ifstream in(s.config.proto_dir / "openapi.json");
    std::stringstream text;
    text << in.rdbuf();
    s.openapi = text.str();
  }
  s.install();
  const std::string host = s.config.bind == "localhost" ? "127.0.0.1" : s.config.bind;
  if (s.config.port == 0) {
    s.bound_port = s.server.bind_to_any_port(host);
  } else {
    s.bound_port = s.server.bind_to_port(host, s.config.port) ? s.config.port : -1;
  }
  if (s.bound_port <= 0) {
    throw std::runtime_error("cannot bind HTTP to " + host + ":" + std::to_string(s.config.port));
  }
  s.thread = std::thread([&s] { s.server.listen_after_bind(); });
  // stop() is a no-op until the server runs: wait for it, so that a quick stop() works.
  for (int i = 0; i < 500 && !s.server.is_running(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return s.bound_port;
}

void RestApi::begin_shutdown() { impl_->shutting_down = true; }

void RestApi::stop() {
  Impl& s = *impl_;
  if (s.stopped.exchange(true)) return;
  s.shutting_down = true;
  s.server.stop();
  if (s.thread.joinable()) s.thread.join();
}

int RestApi::port() const { return impl_->bound_port; }

std::string RestApi::metrics_text() const { return impl_->metrics_text(); }

}  // namespace shearcell::server
