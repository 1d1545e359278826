// shearcelld exposed safely (issue #14): REST over HTTPS (--tls-cert, --tls-key) and every
// ZeroMQ socket under CURVE (--curve-secret-key, --curve-authorized-keys), end to end on
// loopback. The keys are made at test time: a throwaway CA and a server certificate for
// 127.0.0.1 with the openssl command, CURVE keypairs with `shearcell keygen`.
//
//   DrivesTheWholeApi...  REST over HTTPS with CA verification (submit, PATCH, the event
//                         stream, a file) and the CLI over CURVE (submit, set, watch, fetch),
//                         the snapshot socket with a CURVE DEALER
//   RefusesClients...     a client without the key gets nothing from any socket: plain HTTP
//                         and HTTPS without the CA fail, DEALERs and SUBs without a key or
//                         with an unlisted one get no reply and no message, the CLI says why
//   Rotation...           a key added to the authorised keys is admitted and a removed one
//                         refused, new connections and established ones, without a restart
//   BadKeyOptions...      every bad flag combination or key file is exit 2 naming it
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <thread>
#include <vector>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "cli_process.h"
#include "daemon_process.h"
#include "shearcell/proto/curve_keys.h"

namespace {

namespace fs = std::filesystem;
namespace dt = shearcell::daemon_test;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;
using shearcell::testing::CliResult;
using shearcell::testing::run_cli;
using shearcell::testing::run_shell;

json tiny_scene(double strain) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

std::string first_run_id(const std::string& output) {
  static const std::regex id(R"(r-[0-9a-f]{12})");
  std::smatch m;
  return std::regex_search(output, m, id) ? std::string(m[0]) : std::string();
}

/// The keys of every test, made once: a CA and a server certificate (openssl), a second CA
/// that did not sign it, CURVE keypairs for the server, a client and a stranger (keygen).
struct Keys {
  fs::path dir;
  fs::path ca, other_ca, cert, key;
  fs::path server_curve, client_curve, stranger_curve;  // keypair files; FILE.pub beside

  static const Keys& get() {
    static const Keys keys = make();
    static const struct Cleanup {
      fs::path dir;
      ~Cleanup() {
        std::error_code ec;
        fs::remove_all(dir, ec);
      }
    } cleanup{keys.dir};
    return keys;
  }

 private:
  static void sh(const std::string& command) {
    const CliResult r = run_shell(command + " 2>&1");
    ASSERT_EQ(r.exit_code, 0) << command << "\n" << r.output;
  }
  static Keys make() {
    Keys k;
    k.dir = dt::scratch("keys");
    const std::string d = k.dir.string();
    k.ca = k.dir / "ca.pem";
    k.other_ca = k.dir / "other-ca.pem";
    k.cert = k.dir / "server.pem";
    k.key = k.dir / "server-key.pem";
    const std::string ec = "-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
    for (const std::string name : {"ca", "other-ca"}) {
      sh("openssl req -x509 " + ec + " -days 2 -subj '/CN=shearcell test " + name + "' -keyout " +
         d + "/" + name + "-key.pem -out " + d + "/" + name +
         ".pem -addext basicConstraints=critical,CA:TRUE "
         "-addext keyUsage=critical,keyCertSign,cRLSign");
    }
    std::ofstream(k.dir / "server.ext") << "subjectAltName=IP:127.0.0.1,DNS:localhost\n"
                                           "basicConstraints=CA:FALSE\n"
                                           "extendedKeyUsage=serverAuth\n";
    sh("openssl req " + ec + " -subj /CN=127.0.0.1 -keyout " + k.key.string() + " -out " + d +
       "/server.csr");
    sh("openssl x509 -req -days 2 -in " + d + "/server.csr -CA " + k.ca.string() + " -CAkey " + d +
       "/ca-key.pem -CAcreateserial -extfile " + d + "/server.ext -out " + k.cert.string());
    k.server_curve = k.dir / "server.curve";
    k.client_curve = k.dir / "client.curve";
    k.stranger_curve = k.dir / "stranger.curve";
    for (const fs::path& f : {k.server_curve, k.client_curve, k.stranger_curve}) {
      const CliResult r = run_cli("keygen --out " + f.string());
      EXPECT_EQ(r.exit_code, 0) << r.output;
    }
    return k;
  }
};

shearcell::proto::CurveKeypair keypair(const fs::path& file) {
  return shearcell::proto::read_keypair_file(file);
}

/// An authorised-keys file listing the public keys of `files` (keypair files).
void write_authorized(const fs::path& path, const std::vector<fs::path>& files) {
  std::ofstream out(path);
  out << "# test clients\n";
  for (const fs::path& f : files) out << dt::read_text(f.string() + ".pub");
}

/// zmq socket of `type`; with `client` (a keypair file) a CURVE client of the test server key.
zmq::socket_t zmq_socket(zmq::context_t& context, zmq::socket_type type,
                         const fs::path& client = {}) {
  zmq::socket_t s(context, type);
  s.set(zmq::sockopt::linger, 0);
  if (!client.empty()) {
    const auto mine = keypair(client);
    s.set(zmq::sockopt::curve_serverkey, keypair(Keys::get().server_curve).public_key);
    s.set(zmq::sockopt::curve_publickey, mine.public_key);
    s.set(zmq::sockopt::curve_secretkey, mine.secret_key);
  }
  return s;
}

/// Sends [header][body] on a DEALER and returns the reply (empty when none within `wait`).
std::vector<zmq::message_t> ask(zmq::socket_t& dealer, const std::string& type, std::uint64_t seq,
                                const json& run, const json& body, std::chrono::milliseconds wait) {
  std::array<zmq::message_t, 2> out{zmq::message_t(dt::request_header(type, seq, run).dump()),
                                    zmq::message_t(body.dump())};
  zmq::send_multipart(dealer, out, zmq::send_flags::dontwait);
  std::vector<zmq::message_t> reply;
  zmq::pollitem_t item{dealer.handle(), 0, ZMQ_POLLIN, 0};
  if (zmq::poll(&item, 1, wait) > 0) (void)zmq::recv_multipart(dealer, std::back_inserter(reply));
  return reply;
}

/// Messages a SUB receives within `wait`.
std::vector<std::string> topics_within(zmq::socket_t& sub, std::chrono::milliseconds wait) {
  std::vector<std::string> topics;
  const auto deadline = Clock::now() + wait;
  while (Clock::now() < deadline) {
    zmq::pollitem_t item{sub.handle(), 0, ZMQ_POLLIN, 0};
    if (zmq::poll(&item, 1, 50ms) <= 0) continue;
    std::vector<zmq::message_t> frames;
    (void)zmq::recv_multipart(sub, std::back_inserter(frames));
    if (!frames.empty()) topics.push_back(frames[0].to_string());
  }
  return topics;
}

bool has_prefix(const std::vector<std::string>& topics, const std::string& prefix) {
  for (const std::string& t : topics) {
    if (t.rfind(prefix, 0) == 0) return true;
  }
  return false;
}

/// shearcelld with HTTPS and CURVE on free loopback ports, its authorised keys in a file of
/// its own (`authorized()`, editable by the test).
class SecureDaemon {
 public:
  explicit SecureDaemon(const std::vector<fs::path>& clients = {Keys::get().client_curve},
                        const std::vector<std::string>& extra = {})
      : dir_(dt::scratch("secure")),
        authorized_(dir_ / "authorized_keys"),
        process_(dir_, dir_ / "data", flags(authorized_, extra)) {
    write_authorized(authorized_, clients);
    process_.set_tls_ca(Keys::get().ca);
    process_.start();
  }
  ~SecureDaemon() {
    process_.terminate();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  static std::vector<std::string> flags(const fs::path& authorized,
                                        const std::vector<std::string>& extra) {
    std::vector<std::string> f = {"--tls-cert", Keys::get().cert.string(), "--tls-key",
                                  Keys::get().key.string(), "--curve-secret-key",
                                  Keys::get().server_curve.string(), "--curve-authorized-keys",
                                  authorized.string()};
    f.insert(f.end(), extra.begin(), extra.end());
    return f;
  }
  dt::Daemon& process() { return process_; }
  httplib::Client https() const { return process_.client(); }
  std::string endpoint(const std::string& socket) const { return process_.zmq_endpoint(socket); }
  const fs::path& authorized() const { return authorized_; }
  const fs::path& dir() const { return dir_; }

  /// `shearcell ARGS --server CONTROL`, with the CURVE keys of `client` (none: no keys).
  CliResult cli(const std::string& arguments, const fs::path& client) const {
    std::string keys;
    if (!client.empty()) {
      keys = " --server-key " + Keys::get().server_curve.string() + ".pub --client-key " +
             client.string();
    }
    return run_cli(arguments + " --server " + endpoint("control") + keys);
  }
  CliResult cli(const std::string& arguments) const {
    return cli(arguments, Keys::get().client_curve);
  }
  fs::path scene_file(double strain) const {
    const fs::path path = dir_ / ("scene-" + std::to_string(++scenes_) + ".json");
    std::ofstream(path) << tiny_scene(strain).dump();
    return path;
  }

 private:
  fs::path dir_, authorized_;
  dt::Daemon process_;
  mutable int scenes_ = 0;
};

}  // namespace

// ---------------------------------------------------------------------------------------------

TEST(SecureDaemon, DrivesTheWholeApiOverHttpsAndCurve) {
  SecureDaemon d;
  ASSERT_FALSE(::testing::Test::HasFatalFailure());
  EXPECT_NE(dt::read_text(d.process().log()).find("scheme=https"), std::string::npos);
  EXPECT_NE(dt::read_text(d.process().log()).find("security=curve"), std::string::npos);

  // REST over HTTPS, the certificate verified against the test CA.
  httplib::Client c = d.https();
  const auto info = c.Get("/v1");
  ASSERT_TRUE(info && info->status == 200) << dt::describe(info);
  const std::string id = dt::submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  dt::wait_shearing(c, id);
  const auto patched =
      c.Patch(("/v1/runs/" + id).c_str(), R"({"pressure": 1.5})", "application/merge-patch+json");
  ASSERT_TRUE(patched && patched->status == 200) << dt::describe(patched);
  EXPECT_EQ(dt::body_of(patched)["spec"]["control"]["pressure"], 1.5);
  const std::vector<dt::SseEvent> events = dt::read_events(d.process(), id, std::nullopt, 4, 15s);
  ASSERT_GE(events.size(), 4u);
  EXPECT_EQ(events[0].event, "state");  // the stream starts with the state, then the news
  const auto series = c.Get(("/v1/runs/" + id + "/files/timeseries.csv").c_str());
  ASSERT_TRUE(series && series->status == 200) << dt::describe(series);
  EXPECT_EQ(series->body.rfind("step,", 0), 0u) << series->body.substr(0, 80);

  // The snapshot and control sockets with a listed CURVE key.
  zmq::context_t context;
  zmq::socket_t control = zmq_socket(context, zmq::socket_type::dealer, Keys::get().client_curve);
  control.connect(d.endpoint("control"));
  auto reply = ask(control, "hello/v1", 1, nullptr, dt::hello_body(), 10s);
  ASSERT_EQ(reply.size(), 2u);
  const json hello = dt::frame_json(reply[1]);
  EXPECT_EQ(hello["security"], "curve") << hello.dump();
  zmq::socket_t snapshots = zmq_socket(context, zmq::socket_type::dealer, Keys::get().client_curve);
  snapshots.connect(d.endpoint("snapshot"));
  reply = ask(snapshots, "get_snapshot/v1", 2, id, json::object(), 10s);
  ASSERT_EQ(reply.size(), 8u);
  EXPECT_EQ(dt::frame_json(reply[0])["type"], "snapshot/v1");
  EXPECT_EQ(dt::frame_json(reply[1])["count"], 100);
  EXPECT_EQ(reply[2].size(), 100u * 8u);
  ASSERT_EQ(c.Post(("/v1/runs/" + id + ":cancel").c_str(), "", "application/json")->status, 200);

  // The CLI over CURVE: submit, set, watch (the data socket), fetch. Strain 60: a few
  // seconds of shear even on an idle machine, so that watch, started after submit and set,
  // still sees obs events (at strain 20 the run could end before it subscribed).
  const CliResult submitted = d.cli("submit " + d.scene_file(60).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string run = first_run_id(submitted.output);
  ASSERT_FALSE(run.empty()) << submitted.output;
  const CliResult set = d.cli("set " + run + " --pressure 1.25 -o json");
  ASSERT_EQ(set.exit_code, 0) << set.output;
  EXPECT_EQ(json::parse(set.output)["control"]["pressure"], 1.25);
  const CliResult watched = d.cli("watch " + run + " -o json");
  ASSERT_EQ(watched.exit_code, 0) << watched.output;
  std::istringstream lines(watched.output);
  std::string line, last_state;
  int obs = 0;
  while (std::getline(lines, line)) {
    const json m = json::parse(line, nullptr, false);
    ASSERT_TRUE(m.is_object()) << line;
    obs += m["header"]["type"] == "obs/v1";
    if (m["header"]["type"] == "state/v1") last_state = m["body"]["status"]["state"];
  }
  EXPECT_GE(obs, 1) << watched.output;
  EXPECT_EQ(last_state, "SUCCEEDED");
  const fs::path out = d.dir() / "fetched";
  const CliResult fetched = d.cli("fetch " + run + " --out " + out.string());
  ASSERT_EQ(fetched.exit_code, 0) << fetched.output;
  EXPECT_EQ(json::parse(dt::read_text(out / "run.json"))["metadata"]["id"], run);
  EXPECT_EQ(dt::read_text(out / "snapshot.vtk").rfind("# vtk DataFile Version 3.0", 0), 0u);
  EXPECT_EQ(json::parse(dt::read_text(out / "summary.json"))["scene"]["grains"]["count"], 100);
}

TEST(SecureDaemon, RefusesClientsWithoutTheKeysOnEverySocket) {
  SecureDaemon d;
  ASSERT_FALSE(::testing::Test::HasFatalFailure());
  const int port = d.process().http_port();

  // REST: plain HTTP to the TLS port, HTTPS without the CA (the system's store) and with a CA
  // that did not sign the certificate all fail; the right CA works (the control).
  httplib::Client plain("127.0.0.1", port);
  plain.set_connection_timeout(3, 0);
  plain.set_read_timeout(3, 0);
  const auto clear = plain.Get("/livez");
  EXPECT_FALSE(clear && clear->status == 200) << dt::describe(clear);
  httplib::Client no_ca("https://127.0.0.1:" + std::to_string(port));
  no_ca.enable_server_certificate_verification(true);
  const auto unverified = no_ca.Get("/livez");
  ASSERT_FALSE(unverified);
  EXPECT_EQ(unverified.error(), httplib::Error::SSLServerVerification);
  httplib::Client wrong_ca = dt::http_client(port, Keys::get().other_ca);
  const auto wrong = wrong_ca.Get("/livez");
  ASSERT_FALSE(wrong);
  EXPECT_EQ(wrong.error(), httplib::Error::SSLServerVerification);
  httplib::Client good = d.https();
  const auto ok = good.Get("/livez");
  ASSERT_TRUE(ok && ok->status == 200) << dt::describe(ok);

  // A run that publishes while the subscribers listen.
  const std::string id = dt::submit(good, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  dt::wait_shearing(good, id);

  zmq::context_t context;
  const fs::path none, stranger = Keys::get().stranger_curve;
  for (const fs::path& key : {none, stranger}) {
    SCOPED_TRACE(key.empty() ? "no CURVE key" : "an unlisted CURVE key");
    for (const char* socket : {"control", "snapshot"}) {
      zmq::socket_t dealer = zmq_socket(context, zmq::socket_type::dealer, key);
      dealer.connect(d.endpoint(socket));
      // A listed key's reply comes within milliseconds on loopback.
      EXPECT_TRUE(ask(dealer, "hello/v1", 1, nullptr, dt::hello_body(), 1s).empty()) << socket;
      EXPECT_TRUE(ask(dealer, "get_snapshot/v1", 2, id, json::object(), 300ms).empty()) << socket;
    }
  }
  for (const char* socket : {"control", "snapshot"}) {  // the control: a listed key
    zmq::socket_t dealer = zmq_socket(context, zmq::socket_type::dealer, Keys::get().client_curve);
    dealer.connect(d.endpoint(socket));
    EXPECT_EQ(ask(dealer, "hello/v1", 1, nullptr, dt::hello_body(), 1s).size(), 2u) << socket;
  }
  zmq::socket_t listed = zmq_socket(context, zmq::socket_type::sub, Keys::get().client_curve);
  zmq::socket_t bare = zmq_socket(context, zmq::socket_type::sub);
  zmq::socket_t unlisted = zmq_socket(context, zmq::socket_type::sub, stranger);
  for (zmq::socket_t* sub : {&listed, &bare, &unlisted}) {
    sub->set(zmq::sockopt::subscribe, "");
    sub->connect(d.endpoint("data"));
  }
  // Heartbeats each second and the run's messages: the listed key gets them (the control),
  // the others nothing in the same time.
  const auto got = topics_within(listed, 2500ms);
  EXPECT_TRUE(has_prefix(got, "sys/hb/"));
  EXPECT_TRUE(has_prefix(got, "r/" + id + "/"));
  EXPECT_TRUE(topics_within(bare, 500ms).empty());
  EXPECT_TRUE(topics_within(unlisted, 500ms).empty());

  // The CLI says why, within its timeout, with exit 9.
  const auto start = Clock::now();
  const CliResult keyless = d.cli("get " + id, fs::path());
  EXPECT_EQ(keyless.exit_code, 9) << keyless.output;
  EXPECT_NE(keyless.output.find("requires CURVE"), std::string::npos) << keyless.output;
  const CliResult refused = d.cli("get " + id, stranger);
  EXPECT_EQ(refused.exit_code, 9) << refused.output;
  EXPECT_NE(refused.output.find("refused this client's CURVE key"), std::string::npos)
      << refused.output;
  EXPECT_LT(Clock::now() - start, 20s);  // two commands, each well within --timeout 10
  const std::string log = dt::read_text(d.process().log());
  EXPECT_NE(log.find("curve client refused"), std::string::npos);
  EXPECT_NE(log.find(keypair(stranger).public_key), std::string::npos);  // named in the log
  // The keyless client's refusal on the control socket, by either of the two ways the race
  // between the greetings ends (the mismatch seen here, or the client hanging up first).
  EXPECT_TRUE(log.find("socket=control reason=\"a client without CURVE\"") != std::string::npos ||
              log.find("socket=control reason=\"a client that hung up in the greeting") !=
                  std::string::npos)
      << log;
  EXPECT_EQ(log.find("error 0x"), std::string::npos) << log;  // every refusal is named
}

TEST(SecureDaemon, EncryptsTheWorkerSocketWithItsCurveKey) {
  SecureDaemon d({Keys::get().client_curve}, {"--executor", "process"});
  ASSERT_FALSE(::testing::Test::HasFatalFailure());
  httplib::Client c = d.https();
  // A worker process gets the daemon's public key and connects with CURVE: the run succeeds.
  const std::string id = dt::submit(c, {{"scene", tiny_scene(0.5)}})["metadata"]["id"];
  const json done = dt::wait_state(c, id, "SUCCEEDED", 60s);
  EXPECT_EQ(done["status"]["executor"]["kind"], "process");
  const fs::path data = d.process().data_root();
  EXPECT_EQ(dt::read_text(data / "worker-curve.pub"),
            keypair(Keys::get().server_curve).public_key + "\n");

  // A peer in clear text gets nothing: the CURVE handshake fails before any message.
  std::string endpoint = dt::read_text(data / "worker-endpoint");
  while (!endpoint.empty() && endpoint.back() == '\n') endpoint.pop_back();
  zmq::context_t context;
  zmq::socket_t plain(context, zmq::socket_type::dealer);
  plain.set(zmq::sockopt::linger, 0);
  plain.set(zmq::sockopt::rcvtimeo, 2000);
  plain.connect(endpoint);
  plain.send(zmq::buffer(std::string("hello")), zmq::send_flags::sndmore);
  plain.send(zmq::buffer(json{{"run", id}, {"secret", "x"}}.dump()));
  zmq::message_t reply;
  EXPECT_FALSE(plain.recv(reply)) << "a clear-text peer was answered: " << reply.to_string();
}

TEST(SecureDaemon, RotationAddsAndRevokesKeysWithoutARestart) {
  SecureDaemon d;
  ASSERT_FALSE(::testing::Test::HasFatalFailure());
  const fs::path client = Keys::get().client_curve, stranger = Keys::get().stranger_curve;
  zmq::context_t context;
  zmq::socket_t established = zmq_socket(context, zmq::socket_type::dealer, client);
  established.connect(d.endpoint("control"));
  ASSERT_EQ(ask(established, "hello/v1", 1, nullptr, dt::hello_body(), 10s).size(), 2u);
  EXPECT_EQ(d.cli("list", stranger).exit_code, 9);

  // Added: the stranger's key is admitted from the next handshake on.
  write_authorized(d.authorized(), {client, stranger});
  const CliResult admitted = d.cli("list -o json", stranger);
  EXPECT_EQ(admitted.exit_code, 0) << admitted.output;

  // Revoked: the client's key is refused on a new connection, and the connection it already
  // has gets no more replies.
  write_authorized(d.authorized(), {stranger});
  const CliResult revoked = d.cli("list", client);
  EXPECT_EQ(revoked.exit_code, 9) << revoked.output;
  EXPECT_TRUE(ask(established, "list/v1", 2, nullptr, json::object(), 2s).empty());
  EXPECT_EQ(d.cli("list", stranger).exit_code, 0);
  EXPECT_NE(dt::read_text(d.process().log()).find("authorized keys reloaded"), std::string::npos);

  // A bad line at a reload is skipped, not fatal: the keys around it still count.
  {
    std::ofstream out(d.authorized());
    out << "not-a-key\n" << dt::read_text(stranger.string() + ".pub");
  }
  EXPECT_EQ(d.cli("list", stranger).exit_code, 0);
  EXPECT_NE(dt::read_text(d.process().log()).find("authorized-keys line skipped"),
            std::string::npos);
}

TEST(SecureDaemonConfig, BadKeyOptionsAreExit2NamingTheFlagAndWhy) {
  const Keys& k = Keys::get();
  const fs::path dir = dt::scratch("badkeys");
  std::ofstream(dir / "garbage.pem") << "not a certificate\n";
  std::ofstream(dir / "bad_authorized")
      << "# one good, one bad\n"
      << dt::read_text(k.client_curve.string() + ".pub") << "tooshort\n";
  write_authorized(dir / "authorized", {k.client_curve});
  const std::string curve = " --curve-secret-key " + k.server_curve.string() +
                            " --curve-authorized-keys " + (dir / "authorized").string();
  const std::string tls = " --tls-cert " + k.cert.string() + " --tls-key " + k.key.string();
  std::vector<std::pair<std::string, std::string>> cases = {
      {"--tls-cert " + k.cert.string(), "--tls-cert: given without --tls-key"},
      {"--tls-key " + k.key.string(), "--tls-key: given without --tls-cert"},
      {"--tls-cert " + (dir / "missing.pem").string() + " --tls-key " + k.key.string(),
       "cannot read the file"},
      {"--tls-cert " + (dir / "garbage.pem").string() + " --tls-key " + k.key.string(),
       "not a PEM certificate"},
      {"--tls-cert " + k.cert.string() + " --tls-key " + (k.dir / "ca-key.pem").string(),
       "not the key of the certificate"},
      {"--curve-secret-key " + k.server_curve.string(), "given without --curve-authorized-keys"},
      {"--curve-secret-key " + k.server_curve.string() + ".pub --curve-authorized-keys " +
           (dir / "authorized").string(),
       "a public key alone (a .pub file?)"},
      {"--curve-secret-key " + k.server_curve.string() + " --curve-authorized-keys " +
           (dir / "bad_authorized").string(),
       "bad_authorized:3: not a CURVE public key"},
      {curve + " --no-zmq", "ZeroMQ is off"},
      // Beyond loopback: a token is not enough, nor TLS without CURVE.
      {"--bind 0.0.0.0 --token t", "refusing to serve REST beyond loopback in clear text"},
      {"--bind 0.0.0.0 --token t" + tls, "refusing to serve ZeroMQ beyond loopback"},
      // Executors: a known one, a worker binary that exists, a worker socket on loopback
      // unless said otherwise (it is not encrypted).
      {"--executor docker", "--executor: expected threads, process or slurm, got \"docker\""},
      {"--executor process --worker-binary /nonexistent/worker",
       "--worker-binary /nonexistent/worker: not an executable file"},
      {"--executor slurm --worker-endpoint tcp://0.0.0.0:7610",
       "--worker-endpoint tcp://0.0.0.0:7610: the worker socket is not encrypted"},
      {"--executor slurm --worker-endpoint udp://x", "expected tcp://host:port or ipc://path"},
  };
  // The config file's keys, as the flags.
  std::ofstream(dir / "config.json") << json({{"tls_cert", k.cert.string()}}).dump();
  cases.push_back({"--config " + (dir / "config.json").string(), "--tls-cert: given without"});
  std::ofstream(dir / "config2.json") << json({{"curve_secret_key", k.server_curve.string()},
                                               {"curve_authorized_keys", "/nonexistent/keys"}})
                                             .dump();
  cases.push_back({"--config " + (dir / "config2.json").string(),
                   "--curve-authorized-keys /nonexistent/keys: cannot read the file"});
  for (const auto& [flags, expected] : cases) {
    const CliResult r = run_shell(std::string(SHEARCELLD) + " --data-root " +
                                  (dir / "data").string() + " " + flags + " 2>&1");
    EXPECT_EQ(r.exit_code, 2) << flags << "\n" << r.output;
    EXPECT_NE(r.output.find(expected), std::string::npos) << flags << "\n" << r.output;
  }
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST(Keygen, WritesAPrivateKeypairAndItsPublicKey) {
  const fs::path dir = dt::scratch("keygen");
  const fs::path file = dir / "me.key";
  const CliResult r = run_cli("keygen --out " + file.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto keys = keypair(file);  // the secret gives the public key, or this throws
  EXPECT_NE(r.output.find(keys.public_key), std::string::npos) << r.output;
  EXPECT_EQ(dt::read_text(file.string() + ".pub"), keys.public_key + " me.key\n");
  EXPECT_EQ(shearcell::proto::read_public_key(file.string() + ".pub", "test"), keys.public_key);
  struct ::stat st {};
  ASSERT_EQ(::stat(file.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  ASSERT_EQ(::stat((file.string() + ".pub").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0644u);

  const CliResult again = run_cli("keygen --out " + file.string());
  EXPECT_EQ(again.exit_code, 4) << again.output;
  EXPECT_NE(again.output.find("exists already"), std::string::npos) << again.output;
  const CliResult forced = run_cli("keygen --force --out " + file.string() + " -o json");
  ASSERT_EQ(forced.exit_code, 0) << forced.output;
  EXPECT_NE(json::parse(forced.output)["public_key"], keys.public_key);
  EXPECT_EQ(keypair(file).public_key, json::parse(forced.output)["public_key"]);
  std::error_code ec;
  fs::remove_all(dir, ec);
}
