// Who may do what on a daemon that serves beyond one user (issue 14): scoped tokens on REST
// and ZeroMQ, a tokens file reread when it changes, replies that tell an unauthenticated
// caller nothing of a run, a bounded run queue, and run files served without following links.
// The real shearcelld on free loopback ports (daemon_process.h).
#include <sys/stat.h>

#include "daemon_process.h"

namespace shearcell::daemon_test {
namespace {

json tiny_scene(double strain) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

const std::string kRead = "read-token-0123456789abcdef";
const std::string kControl = "control-token-0123456789abcdef";
const std::string kAdmin = "admin-token-0123456789abcdef";

void write_tokens(const fs::path& path, const std::vector<std::string>& lines) {
  {
    std::ofstream out(path);
    out << "# scope token name\n";
    for (const std::string& line : lines) out << line << "\n";
  }
  ::chmod(path.c_str(), 0600);
}

httplib::Headers bearer(const std::string& token) {
  return {{"Authorization", "Bearer " + token}};
}

/// The reply to one request on a DEALER (empty on timeout).
std::vector<zmq::message_t> request(zmq::socket_t& dealer, const json& header, const json& body) {
  return ask(dealer, header, body);
}

json header_of(const std::vector<zmq::message_t>& reply) {
  return reply.empty() ? json() : json::parse(reply[0].to_string_view(), nullptr, false);
}
json body_of_reply(const std::vector<zmq::message_t>& reply) {
  return reply.size() < 2 ? json() : json::parse(reply[1].to_string_view(), nullptr, false);
}

TEST(DaemonAccess, EachScopeMayDoWhatItNamesAndNoMore) {
  const ScratchDir scratch_dir("scopes");
  const fs::path& dir = scratch_dir.path();
  write_tokens(dir / "tokens", {"read " + kRead + " dashboard", "control " + kControl + " alice",
                                "admin " + kAdmin + " ops"});
  Daemon d(dir, dir / "data", {"--tokens-file", (dir / "tokens").string()});
  d.start();
  httplib::Client c = d.client();
  httplib::Client watcher = d.client();  // for the helpers' polling
  watcher.set_bearer_token_auth(kRead);

  // REST. No token, a wrong one: 401. Read: list, metrics; not submit.
  expect_problem(c.Get("/v1/runs"), 401, "UNAUTHENTICATED");
  expect_problem(c.Get("/v1/runs", bearer("not-a-token-at-all-000")), 401, "UNAUTHENTICATED");
  EXPECT_EQ(c.Get("/v1/runs", bearer(kRead))->status, 200);
  EXPECT_EQ(c.Get("/metrics", bearer(kRead))->status, 200);
  const std::string body = json{{"scene", tiny_scene(5000)}}.dump();
  const auto refused = c.Post("/v1/runs", bearer(kRead), body, "application/json");
  expect_problem(refused, 403, "PERMISSION_DENIED", "scope control");
  EXPECT_NE(refused->get_header_value("WWW-Authenticate").find("insufficient_scope"),
            std::string::npos);
  // Control: submit, change, cancel; not delete.
  const auto created = c.Post("/v1/runs", bearer(kControl), body, "application/json");
  ASSERT_EQ(created->status, 201) << created->body;
  const std::string id = json::parse(created->body)["metadata"]["id"];
  const std::string path = "/v1/runs/" + id;
  expect_problem(c.Patch(path.c_str(), bearer(kRead), R"({"pressure": 1.5})",
                         "application/merge-patch+json"),
                 403, "PERMISSION_DENIED", "scope control");
  EXPECT_EQ(c.Patch(path.c_str(), bearer(kControl), R"({"pressure": 1.5})",
                    "application/merge-patch+json")
                ->status,
            200);
  EXPECT_EQ(c.Get(path.c_str(), bearer(kRead))->status, 200);
  EXPECT_EQ(c.Post((path + ":cancel").c_str(), bearer(kControl), "", "application/json")->status,
            200);
  expect_problem(c.Delete(path.c_str(), bearer(kControl)), 403, "PERMISSION_DENIED",
                 "scope admin");

  // ZeroMQ: the scope of the token given in hello/v1 covers the connection.
  zmq::context_t context;
  zmq::socket_t reader(context, zmq::socket_type::dealer);
  reader.set(zmq::sockopt::linger, 0);
  reader.connect(d.zmq_endpoint("control"));
  ASSERT_EQ(header_of(request(reader, request_header("hello/v1", 1), hello_body(kRead)))["type"],
            "hello_reply/v1");
  EXPECT_EQ(header_of(request(reader, request_header("get_state/v1", 2, id), json::object()))["type"],
            "state/v1");
  const auto denied = request(reader, request_header("pause/v1", 3, id), json::object());
  EXPECT_EQ(body_of_reply(denied)["code"], "PERMISSION_DENIED") << body_of_reply(denied);
  EXPECT_NE(body_of_reply(denied)["detail"].get<std::string>().find("scope control"),
            std::string::npos);
  zmq::socket_t admin(context, zmq::socket_type::dealer);
  admin.set(zmq::sockopt::linger, 0);
  admin.connect(d.zmq_endpoint("control"));
  ASSERT_EQ(header_of(request(admin, request_header("hello/v1", 1), hello_body(kAdmin)))["type"],
            "hello_reply/v1");
  wait_state(watcher, id, "CANCELLED");
  const auto deleted = request(admin, request_header("delete/v1", 2, id), json::object());
  EXPECT_NE(header_of(deleted)["type"], "error/v1") << body_of_reply(deleted);
  expect_problem(c.Get(path.c_str(), bearer(kRead)), 404, "NOT_FOUND");
}

TEST(DaemonAccess, ATokenRemovedFromTheFileIsRefusedWithoutARestart) {
  const ScratchDir scratch_dir("rotation");
  const fs::path& dir = scratch_dir.path();
  write_tokens(dir / "tokens", {"read " + kRead, "control " + kControl});
  Daemon d(dir, dir / "data", {"--tokens-file", (dir / "tokens").string()});
  d.start();
  httplib::Client c = d.client();
  EXPECT_EQ(c.Get("/v1/runs", bearer(kControl))->status, 200);
  const std::string fresh = "control-token-rotated-fedcba9876543210";
  write_tokens(dir / "tokens", {"read " + kRead, "control " + fresh});
  // A new mtime even on a coarse clock, then the once-a-second check.
  fs::last_write_time(dir / "tokens", fs::file_time_type::clock::now() + 2s);
  const auto deadline = Clock::now() + 10s;
  while (Clock::now() < deadline && c.Get("/v1/runs", bearer(kControl))->status != 401)
    std::this_thread::sleep_for(200ms);
  expect_problem(c.Get("/v1/runs", bearer(kControl)), 401, "UNAUTHENTICATED");
  EXPECT_EQ(c.Get("/v1/runs", bearer(fresh))->status, 200);
  // A file that no longer reads keeps the tokens it had, and the log says why.
  write_tokens(dir / "tokens", {"superuser " + kAdmin});
  fs::last_write_time(dir / "tokens", fs::file_time_type::clock::now() + 4s);
  std::this_thread::sleep_for(1500ms);
  EXPECT_EQ(c.Get("/v1/runs", bearer(fresh))->status, 200);
  EXPECT_EQ(c.Get("/v1/runs", bearer(kAdmin))->status, 401);
  EXPECT_NE(read_text(d.log()).find("unknown scope"), std::string::npos);
}

TEST(DaemonAccess, AMalformedTokensFileStopsTheStartNamingTheLine) {
  const ScratchDir scratch_dir("bad_tokens");
  const fs::path& dir = scratch_dir.path();
  const fs::path tokens = dir / "tokens";
  const auto start_error = [&](const std::vector<std::string>& lines, mode_t mode) {
    write_tokens(tokens, lines);
    ::chmod(tokens.c_str(), mode);
    const fs::path log = dir / "daemon.log";
    const pid_t pid = spawn(daemon_command(SHEARCELLD, dir / "data", dir / "ports.json",
                                           {"--tokens-file", tokens.string()}),
                            log);
    const int code = wait_exit(pid, 20s);
    return std::make_pair(code, read_text(log));
  };
  auto [code, log] = start_error({"read short"}, 0600);
  EXPECT_EQ(code, 2);
  EXPECT_NE(log.find("tokens:2: the token is 5 characters long"), std::string::npos) << log;
  std::tie(code, log) = start_error({"root " + kAdmin}, 0600);
  EXPECT_EQ(code, 2);
  EXPECT_NE(log.find("unknown scope"), std::string::npos) << log;
  EXPECT_NE(log.find("root"), std::string::npos) << log;
  std::tie(code, log) = start_error({"read " + kRead, "admin " + kRead}, 0600);
  EXPECT_EQ(code, 2);
  EXPECT_NE(log.find("listed twice"), std::string::npos) << log;
  std::tie(code, log) = start_error({"read " + kRead}, 0644);
  EXPECT_EQ(code, 2);
  EXPECT_NE(log.find("readable by every user"), std::string::npos) << log;
}

TEST(DaemonAccess, AnUnauthenticatedCallerLearnsNothingOfARun) {
  const ScratchDir scratch_dir("no_leak");
  const fs::path& dir = scratch_dir.path();
  write_tokens(dir / "tokens", {"control " + kControl});
  Daemon d(dir, dir / "data", {"--tokens-file", (dir / "tokens").string()});
  d.start();
  httplib::Client c = d.client();
  const auto created =
      c.Post("/v1/runs", bearer(kControl), json{{"scene", tiny_scene(0.5)}}.dump(), "application/json");
  ASSERT_EQ(created->status, 201);
  const std::string id = json::parse(created->body)["metadata"]["id"];

  zmq::context_t context;
  zmq::socket_t stranger(context, zmq::socket_type::dealer);
  stranger.set(zmq::sockopt::linger, 0);
  stranger.connect(d.zmq_endpoint("control"));
  // The same request about the run and about no run: the replies differ in nothing but time.
  json known = header_of(request(stranger, request_header("get_state/v1", 1, id), json::object()));
  json unknown = header_of(
      request(stranger, request_header("get_state/v1", 1, "r-000000000000"), json::object()));
  ASSERT_EQ(known["type"], "error/v1");
  for (json* h : {&known, &unknown}) h->erase("wall_time");
  EXPECT_EQ(known, unknown);
  EXPECT_TRUE(known["run"].is_null() && known["generation"].is_null() && known["step"].is_null());
  // A wrong token in hello: the same.
  request(stranger, request_header("hello/v1", 2), hello_body("wrong-token-0123456789abcdef"));
  known = header_of(request(stranger, request_header("get_state/v1", 3, id), json::object()));
  EXPECT_TRUE(known["run"].is_null() && known["step"].is_null()) << known;
}

TEST(DaemonAccess, AFullQueueRefusesWith503AndRetryAfter) {
  const ScratchDir scratch_dir("queue");
  const fs::path& dir = scratch_dir.path();
  Daemon d(dir, dir / "data", {"--max-queued", "2"});
  d.set_workers(1);
  d.start();
  httplib::Client c = d.client();
  std::vector<std::string> ids;
  ids.push_back(submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"]);
  wait_state(c, ids[0], "RUNNING");
  for (int i = 0; i < 2; ++i) ids.push_back(submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"]);
  const auto full = c.Post("/v1/runs", json{{"scene", tiny_scene(1)}}.dump(), "application/json");
  expect_problem(full, 503, "UNAVAILABLE", "queue is full");
  EXPECT_FALSE(full->get_header_value("Retry-After").empty());
  // Room again once one of the waiting runs is cancelled.
  EXPECT_EQ(c.Post(("/v1/runs/" + ids[2] + ":cancel").c_str(), "", "application/json")->status, 200);
  const std::string last = submit(c, {{"scene", tiny_scene(1)}})["metadata"]["id"];
  for (const std::string& id : {ids[0], ids[1]})
    c.Post(("/v1/runs/" + id + ":cancel").c_str(), "", "application/json");
  wait_state(c, last, "SUCCEEDED");
}

TEST(DaemonAccess, RunFilesAreServedWithoutFollowingSymbolicLinks) {
  const ScratchDir scratch_dir("symlink");
  const fs::path& dir = scratch_dir.path();
  Daemon d(dir, dir / "data");
  d.start();
  httplib::Client c = d.client();
  const std::string id = submit(c, {{"scene", tiny_scene(0.5)}})["metadata"]["id"];
  wait_state(c, id, "SUCCEEDED");
  const fs::path run_dir = d.data_root() / "runs" / id;
  ASSERT_TRUE(fs::exists(run_dir / "summary.json"));
  std::ofstream(dir / "secret.txt") << "the lab's secret\n";
  fs::remove(run_dir / "summary.json");
  fs::create_symlink(dir / "secret.txt", run_dir / "summary.json");
  const auto r = c.Get(("/v1/runs/" + id + "/files/summary.json").c_str());
  ASSERT_TRUE(r);
  EXPECT_GE(r->status, 400) << r->body;
  EXPECT_EQ(r->body.find("the lab's secret"), std::string::npos);
  EXPECT_NE(r->body.find("symbolic link"), std::string::npos) << r->body;
}

}  // namespace
}  // namespace shearcell::daemon_test
