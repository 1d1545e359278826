#!/usr/bin/env python3
"""The Python client (client/python/shearcell_client) against a real shearcelld: started on
free loopback ports (--http-port 0 ... --ports-file) with a token and a scratch data root,
stopped with SIGTERM at the end (SIGKILL if it hangs), failures included.

    /usr/bin/python3 client/python/tests/test_client.py SHEARCELLD [SCRATCH_DIR]

(or SHEARCELLD in the environment; build/server/shearcelld by default). Exits 77 (ctest's
skip) when numpy is missing; every other failure fails. pyzmq (python3-zmq) and matplotlib
are optional: the parts that need them are skipped without.
"""

import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest
from pathlib import Path

try:
    import numpy as np
except ImportError:
    print("numpy is missing (Debian python3-numpy): skipped")
    sys.exit(77)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import shearcell_client as sc  # noqa: E402
from shearcell_client import Client  # noqa: E402

try:
    import zmq  # noqa: F401
    HAVE_ZMQ = True
except ImportError:
    HAVE_ZMQ = False
try:
    import matplotlib  # noqa: F401
    HAVE_MATPLOTLIB = True
except ImportError:
    HAVE_MATPLOTLIB = False

REPO = HERE.parent.parent.parent
TOKEN = "python-client-test-token-0123456789"
SHEARCELLD = os.environ.get("SHEARCELLD", str(REPO / "build" / "server" / "shearcelld"))
SCRATCH = None  # set from argv
DAEMON_LOG = ""  # the tail of the daemon's log, once stopped
WATCHDOG_SECONDS = 150  # ctest's TIMEOUT is 180


def tiny_scene(strain, seed=1):
    """100 grains in a cell of length 10 (tests/server/executor_reference.h): about 0.1 to
    0.25 s per unit of strain on one core."""
    return {"seed": seed, "grains": {"count": 100}, "cell": {"length": 10},
            "preparation": {"window": 1}, "run": {"shear_strain": strain}}


RUNNING_DAEMONS = []  # for the watchdog


def _die_with_parent():
    """In the daemon's child process: SIGTERM when this test process dies (Linux prctl
    PR_SET_PDEATHSIG), so that a killed test leaves no daemon behind."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _watchdog(signum, frame):
    """Past the time limit: the daemon killed, its log shown, exit 1 (before ctest's TIMEOUT
    would kill this process alone)."""
    print(f"the test ran past {WATCHDOG_SECONDS} s: stopped", file=sys.stderr)
    for daemon in RUNNING_DAEMONS:
        print(f"--- shearcelld log (tail) ---\n{daemon.log()}", file=sys.stderr)
        if daemon.process is not None and daemon.process.poll() is None:
            daemon.process.kill()
    sys.stderr.flush()
    os._exit(1)


def prometheus_samples(text, metric):
    """{sorted label pairs: value} of `metric` in Prometheus text."""
    samples = {}
    for line in text.splitlines():
        m = re.match(r"^(\w+)(?:\{(.*)\})?\s+(\S+)$", line)
        if m and m[1] == metric:
            labels = tuple(sorted(re.findall(r'(\w+)="((?:[^"\\]|\\.)*)"', m[2] or "")))
            samples[labels] = float(m[3])
    return samples


class Daemon:
    """shearcelld as a child process on free loopback ports."""

    def __init__(self, directory, token):
        self.dir = Path(directory)
        self.token = token
        self.process = None
        self.ports = None
        self.log_path = self.dir / "daemon.log"

    def start(self, timeout=30):
        ports_file = self.dir / "ports.json"
        command = [SHEARCELLD, "--data-root", str(self.dir / "data"), "--http-port", "0",
                   "--zmq-control-port", "0", "--zmq-data-port", "0", "--zmq-snapshot-port",
                   "0", "--ports-file", str(ports_file), "--token", self.token,
                   "--workers", "2", "--proto-dir", str(REPO / "proto")]
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        RUNNING_DAEMONS.append(self)
        deadline = time.monotonic() + timeout
        while not ports_file.exists():
            if self.process.poll() is not None:
                raise RuntimeError(f"shearcelld exited {self.process.returncode}:\n{self.log()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"shearcelld wrote no ports file:\n{self.log()}")
            time.sleep(0.02)
        self.ports = json.loads(ports_file.read_text())
        client = Client(self.url)
        while not client.ready():
            if time.monotonic() > deadline:
                raise RuntimeError(f"shearcelld never ready:\n{self.log()}")
            time.sleep(0.02)

    @property
    def url(self):
        return f"http://127.0.0.1:{self.ports['http']}"

    def log(self):
        try:
            return self.log_path.read_text(errors="replace")[-4000:]
        except OSError:
            return ""

    def stop(self):
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5)


class CuttingProxy:
    """A loopback TCP proxy to the daemon that cuts each of the first `cuts` /events
    connections once it has passed `after` bytes of the reply: a dropped connection, mid-event."""

    def __init__(self, port, after, cuts):
        self.port, self.after, self.cuts_left = port, after, cuts
        self.cut = 0
        self.lock = threading.Lock()
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.listener.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn):
        upstream = socket.create_connection(("127.0.0.1", self.port))
        try:
            first = conn.recv(65536)
            with self.lock:
                cut = b"/events" in first and self.cuts_left > 0
                if cut:
                    self.cuts_left -= 1
            upstream.sendall(first)

            def pump_up():
                try:
                    while True:
                        data = conn.recv(65536)
                        if not data:
                            break
                        upstream.sendall(data)
                except OSError:
                    pass
            threading.Thread(target=pump_up, daemon=True).start()
            passed = 0
            while True:
                data = upstream.recv(65536)
                if not data:
                    break
                if cut and passed + len(data) >= self.after:
                    conn.sendall(data[:self.after - passed])
                    with self.lock:
                        self.cut += 1
                    break
                conn.sendall(data)
                passed += len(data)
        except OSError:
            pass
        finally:
            for s in (conn, upstream):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()

    def close(self):
        self.listener.close()


class PythonClientTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = Path(tempfile.mkdtemp(prefix="shearcell_pyclient_", dir=SCRATCH))
        cls.daemon = Daemon(cls.dir, TOKEN)
        cls.addClassCleanup(shutil.rmtree, cls.dir, True)
        cls.addClassCleanup(cls.keep_log)
        cls.addClassCleanup(cls.daemon.stop)
        cls.daemon.start()
        cls.client = Client(cls.daemon.url, token=TOKEN)

    @classmethod
    def keep_log(cls):
        """The daemon's log, kept before its directory goes, for main() to show on failure."""
        global DAEMON_LOG
        DAEMON_LOG = cls.daemon.log()

    # -----------------------------------------------------------------------------------------

    def test_a_run_end_to_end(self):
        """submit, list, get, watch with set during the run, then fetch, series, observables,
        profiles and snapshots of the finished run."""
        c = self.client
        labels = {"suite": "python-client", "case": "end-to-end"}
        run = c.submit(tiny_scene(20), labels=labels, name="py-end-to-end")
        rid = run["metadata"]["id"]
        self.assertRegex(rid, r"^r-[0-9a-f]{12}$")
        self.assertEqual(run["metadata"]["labels"], labels)
        self.assertEqual(run["metadata"]["generation"], 1)

        listed = [r["metadata"]["id"] for r in c.list(labels=labels)]
        self.assertEqual(listed, [rid])
        self.assertIn(rid, [r["metadata"]["id"] for r in c.list()])
        self.assertEqual(c.list(labels={"suite": "nobody"}), [])
        got = c.get(rid)
        self.assertEqual(got["spec"]["scene"]["name"], "py-end-to-end")
        self.assertEqual(got["spec"]["scene"]["grains"]["count"], 100)

        # ZeroMQ: the data socket followed beside the SSE stream.
        zmq_messages = []
        zmq_thread = None
        if HAVE_ZMQ:
            zc = Client(self.daemon.url, token=TOKEN, zmq=True)
            self.addCleanup(zc.close)

            def follow():
                for m in zc.stream([rid], idle_timeout=60):
                    zmq_messages.append(m)
            zmq_thread = threading.Thread(target=follow, daemon=True)
            zmq_thread.start()

        other = Client(self.daemon.url, token=TOKEN)
        watch = c.watch(rid)
        strains, controls, kinds, event_ids = [], [], set(), []
        set_done = False
        applied = None
        for event in watch:
            kinds.add(event["kind"])
            if event["event_id"] is not None:
                event_ids.append(event["event_id"])
            if event["kind"] == "obs":
                strains.append(event["strain"])
                if not set_done:
                    set_done = True
                    r = c.set(rid, pressure=1.25)
                    self.assertEqual(r["metadata"]["generation"], 2)
                    self.assertEqual(r["spec"]["control"]["pressure"], 1.25)
                    # Someone else changes the run: this client's ETag (2) is stale, its
                    # PATCH meets 412, and set() fetches the run and tries again.
                    self.assertEqual(other.set(rid, pressure=1.2)["metadata"]["generation"], 3)
                    # An explicit generation that is not the run's: 412, not retried.
                    with self.assertRaises(sc.PreconditionFailed) as stale:
                        c.set(rid, pressure=1.0, if_generation=2)
                    self.assertEqual(stale.exception.status, 412)
                    self.assertIn("generation 3", stale.exception.message)
                    applied = c.set(rid, pressure=1.3, wait=True, timeout=30)
                    self.assertEqual(applied["metadata"]["generation"], 4)
                    self.assertEqual(applied["spec"]["control"]["pressure"], 1.3)
                    # fetch of a run still going: a summary derived from the resource.
                    live = self.dir / "fetched-live"
                    c.fetch(rid, live)
                    derived = json.loads((live / "summary.json").read_text())
                    self.assertEqual(derived["schema"], "shearcell/fetch-summary/v1")
                    self.assertEqual(derived["control"]["pressure"], 1.3)
                    self.assertTrue((live / "timeseries.csv").exists())
            elif event["kind"] == "control":
                controls.append(event)
        self.assertTrue(set_done, f"no obs event; kinds {kinds}")
        self.assertTrue(watch.terminal)
        self.assertEqual(watch.state["status"]["state"], "SUCCEEDED")
        self.assertLessEqual({"state", "obs", "control", "log"}, kinds)
        self.assertEqual(event_ids, sorted(set(event_ids)), "event ids repeat or go back")
        self.assertGreater(len(strains), 50)
        self.assertTrue(all(b > a for a, b in zip(strains, strains[1:])),
                        "the strain of the obs events does not increase")
        self.assertGreater(strains[-1], 19.9)
        # set(wait=True) returned once the worker used generation 4 (or the run had ended).
        if applied["status"]["state"] == "RUNNING":
            self.assertGreaterEqual(applied["status"]["observed_generation"], 4)
        self.assertEqual(controls[-1]["generation"], 4)
        self.assertEqual(controls[-1]["control"]["pressure"], 1.3)
        self.assertEqual(controls[-1]["source"]["via"], "rest")

        # Two 412s: the explicit if_generation, and the stale ETag that set() retried.
        requests = prometheus_samples(c.metrics(), "shearcell_http_requests_total")
        self.assertEqual(requests.get((("code", "412"), ("route", "PATCH /v1/runs/{id}"))), 2,
                         requests)

        final = c.get(rid)
        self.assertEqual(final["status"]["state"], "SUCCEEDED")
        self.assertEqual(final["status"]["observed_generation"], 4)
        self.assertEqual(final["metadata"]["generation"], 4)

        # A terminal run refuses a change: 409.
        with self.assertRaises(sc.Conflict) as refused:
            c.set(rid, pressure=1.0)
        self.assertEqual(refused.exception.status, 409)

        # fetch: the files, byte for byte; summary.json with the control history.
        out = self.dir / "fetched"
        written = {p.name for p in c.fetch(rid, out)}
        self.assertLessEqual({"run.json", "summary.json", "timeseries.csv", "profiles.csv",
                              "snapshot.vtk", "snapshot.vtu"}, written)
        summary = json.loads((out / "summary.json").read_text())
        self.assertEqual(summary["schema"], "shearcell/summary/v4")
        self.assertEqual(summary["status"], "completed")
        history = summary["control"]["history"]
        self.assertEqual([h["generation"] for h in history][0], 1)
        self.assertEqual(history[-1]["generation"], 4)
        self.assertEqual(history[-1]["control"]["pressure"], 1.3)
        self.assertEqual(history[-1]["source"]["via"], "rest")
        self.assertEqual(summary["control"]["in_effect"]["pressure"], 1.3)
        self.assertEqual((out / "timeseries.csv").read_bytes(), c.file(rid, "timeseries.csv"))

        # series: one entry per row of timeseries.csv, in its units.
        with open(out / "timeseries.csv", newline="") as f:
            rows = list(csv.reader(f))[1:]
        series = c.series(rid)
        self.assertGreater(len(rows), 100)
        for name, column in series.items():
            self.assertEqual(len(column), len(rows), name)
        self.assertEqual(series.units["height"], "d")
        self.assertEqual(series.units["time"], "T")
        self.assertEqual(series["step"].dtype, np.int64)
        self.assertEqual(series["step"].tolist(), [int(r[0]) for r in rows])
        np.testing.assert_allclose(series["height"], [float(r[4]) for r in rows])
        shear = series.where(series["phase"] == "shear")
        self.assertTrue(np.all(np.diff(shear["shear_strain"]) > 0))

        # observables: the shear rows, as obs/v1 says them.
        obs = c.observables(rid)
        self.assertEqual(obs.rows, shear.rows)
        np.testing.assert_array_equal(obs["step"], shear["step"])
        np.testing.assert_allclose(obs["strain"], shear["shear_strain"], rtol=1e-8)
        # The stress control's columns too: the wall's velocity, S/P (nan under velocity
        # control) and the Flowing / Jammed condition as words.
        np.testing.assert_allclose(obs["wall_velocity"], shear["wall_velocity"], rtol=1e-8)
        self.assertTrue(np.all(np.isnan(obs["stress_ratio"])))
        self.assertEqual(obs["flow"].tolist(), shear["flow"].tolist())
        self.assertEqual(obs.units["wall_velocity"], "d/T")
        # Every sample since the watch began came as an event, once, in order.
        # (The page holds timeseries.csv's 10 digits, the events full doubles.)
        np.testing.assert_allclose(obs["strain"][len(obs["strain"]) - len(strains):], strains,
                                   rtol=1e-8, atol=1e-12)

        # profiles: the latest profile, one entry per bin.
        profiles = c.profiles(rid)
        self.assertGreater(profiles.rows, 10)
        self.assertEqual({len(v) for v in profiles.values()}, {profiles.rows})
        self.assertIn(profiles.meta["averaged_over"], ("steady", "provisional"))
        self.assertEqual(profiles.units["velocity_x"], "d/T")

        # snapshot: one entry per grain of the scene.
        snap = c.snapshot(rid)
        self.assertEqual(snap.count, 100)
        for name in ("x", "y", "vx", "vy", "omega", "radius"):
            column = getattr(snap, name)
            self.assertEqual(column.shape, (100,), name)
            self.assertTrue(np.all(np.isfinite(column)), name)
        self.assertTrue(np.all(snap.radius > 0))
        self.assertTrue(np.all((snap.y > 0) & (snap.y < snap.height)))
        self.assertEqual(snap.cell_length, 10.0)
        self.assertEqual(snap.step, final["status"]["step"])
        # With the contacts: snapshot.vtu, walls too, flowing grains first.
        full = c.snapshot(rid, contacts=True)
        self.assertEqual(int(np.sum(full.kind == 0)), 100)
        self.assertTrue(np.all(full.kind[:100] == 0))
        np.testing.assert_array_equal(full.x[:100], snap.x)
        np.testing.assert_array_equal(full.radius[:100], snap.radius)
        self.assertGreater(len(full.contacts), 0)
        self.assertEqual(full.contacts.shape[1], 2)
        self.assertTrue(np.all((full.contacts >= 0) & (full.contacts < full.count)))
        self.assertEqual(len(full.normal_force), len(full.contacts))
        self.assertEqual(len(full.tangential_force), len(full.contacts))
        self.assertAlmostEqual(full.strain, summary["shear_strain"], places=9)

        if HAVE_ZMQ:
            zmq_thread.join(30)
            self.assertFalse(zmq_thread.is_alive(), "stream() did not end at the terminal state")
            zobs = [m["strain"] for m in zmq_messages if m["kind"] == "obs"]
            self.assertGreater(len(zobs), 50)
            self.assertTrue(all(b > a for a, b in zip(zobs, zobs[1:])))
            self.assertTrue(all(m["run"] == rid for m in zmq_messages if m["kind"] != "gap"))
            self.assertIn("SUCCEEDED", [m["status"]["state"] for m in zmq_messages
                                        if m["kind"] == "state"])
            # The snapshot socket's frames hold the same grains as REST's JSON.
            zsnap = zc.snapshot(rid)
            self.assertEqual(zsnap.count, 100)
            np.testing.assert_array_equal(zsnap.x, snap.x)
            np.testing.assert_array_equal(zsnap.omega, snap.omega)
            self.assertEqual(zsnap.height, snap.height)

        # delete: gone at once.
        c.delete(rid)
        with self.assertRaises(sc.NotFound) as gone:
            c.get(rid)
        self.assertEqual(gone.exception.status, 404)

    def test_watch_resumes_after_a_dropped_connection(self):
        """The stream cut twice mid-event: watch() reconnects with Last-Event-ID and yields
        every event once, in order, as an uncut replay does."""
        c = self.client
        rid = c.submit(tiny_scene(3, seed=2), labels={"suite": "python-client"})["metadata"]["id"]
        self.assertEqual(c.wait(rid, timeout=60)["status"]["state"], "SUCCEEDED")
        direct = [(e["event_id"], e["kind"]) for e in c.watch(rid, last_event_id=0)]
        self.assertGreater(len(direct), 50)
        self.assertIn("state", [k for _, k in direct])
        proxy = CuttingProxy(self.daemon.ports["http"], after=20000, cuts=2)
        self.addCleanup(proxy.close)
        cut = Client(proxy.url, token=TOKEN)
        watch = cut.watch(rid, last_event_id=0)
        resumed = [(e["event_id"], e["kind"]) for e in watch]
        self.assertEqual(proxy.cut, 2)
        self.assertEqual(watch.reconnects, 2)
        self.assertEqual(resumed, direct)
        # Starting after a given event: only the later ones.
        middle = direct[len(direct) // 2][0]
        self.assertEqual([(e["event_id"], e["kind"]) for e in c.watch(rid, last_event_id=middle)],
                         [d for d in direct if d[0] > middle])
        obs_only = [e["event_id"] for e in c.watch(rid, kinds=("obs",), last_event_id=0)]
        self.assertEqual(obs_only, [i for i, k in direct if k == "obs"])

    def test_pause_resume_cancel(self):
        c = self.client
        rid = c.submit(tiny_scene(500, seed=4), labels={"suite": "python-client"})["metadata"]["id"]
        deadline = time.monotonic() + 30
        while c.state(rid) != "RUNNING":
            self.assertLess(time.monotonic(), deadline, "never RUNNING")
            time.sleep(0.05)
        c.pause(rid)
        while c.state(rid) != "PAUSED":
            self.assertLess(time.monotonic(), deadline, "never PAUSED")
            time.sleep(0.05)
        self.assertIn(c.resume(rid)["status"]["state"], ("PENDING", "RUNNING"))
        self.assertEqual(c.cancel(rid)["status"]["state"], "CANCELLED")
        # A watch of a terminal run: the current state, then the end.
        events = list(c.watch(rid))
        self.assertEqual(events[0]["kind"], "state")
        self.assertEqual(events[0]["status"]["state"], "CANCELLED")
        with self.assertRaises(sc.Conflict):
            c.resume(rid)
        self.assertIn(rid, [r["metadata"]["id"] for r in c.list(state="cancelled")])
        c.delete(rid)
        self.assertNotIn(rid, [r["metadata"]["id"] for r in c.list()])

    def test_set_starts_and_ends_an_s_over_p_protocol(self):
        """set(protocol=...) puts a stress-controlled run on a live ramp (control.protocol, the
        drive stress_ratio = from, the status's protocol block); set(protocol=False) ends it."""
        c = self.client
        scene = tiny_scene(5000, seed=5)
        scene["control"] = {"stress_ratio": 0.1}
        scene["run"].update({"max_time": 200, "sample_every_time": 0.5,
                             "sample_every_strain": 0.5, "flow": {"window": 2}})
        rid = c.submit(scene, labels={"suite": "python-client"})["metadata"]["id"]
        self.addCleanup(lambda: c.cancel(rid) if c.state(rid) == "RUNNING" else None)
        deadline = time.monotonic() + 60
        while not (c.state(rid) == "RUNNING" and c.get(rid)["status"].get("phase") == "shear"):
            self.assertLess(time.monotonic(), deadline, "never shearing")
            time.sleep(0.1)
        with self.assertRaises(ValueError):  # one drive at a time, refused before any request
            c.set(rid, protocol={"kind": "ramp", "from": 0.1, "to": 0.3}, stress_ratio=0.2)
        with self.assertRaises(sc.InvalidArgument) as bad:
            c.set(rid, protocol={"kind": "ramp", "from": 0.1, "to": 0.3, "rate": 5})
        self.assertIn("control.protocol.rate", bad.exception.message)

        ramp = {"kind": "ramp", "from": 0.1, "to": 0.3, "rate": 0.01, "hold": 0.5}
        started = c.set(rid, protocol=ramp, wait=True, timeout=30)
        self.assertEqual(started["metadata"]["generation"], 2)
        self.assertEqual(started["spec"]["control"]["protocol"], ramp)
        self.assertEqual(started["spec"]["control"]["stress_ratio"], 0.1)
        self.assertGreaterEqual(started["status"]["observed_generation"], 2)
        # The status's protocol block (summary.json's) once a state message carries it.
        deadline = time.monotonic() + 30
        while True:
            protocol = ((c.get(rid)["status"].get("statistics") or {}).get("protocol") or {})
            if protocol.get("kind") == "ramp":
                break
            self.assertLess(time.monotonic(), deadline, f"no protocol in the status: {protocol}")
            time.sleep(0.2)
        self.assertEqual((protocol["from"], protocol["to"], protocol["rate"]), (0.1, 0.3, 0.01))
        self.assertTrue(protocol["active"])

        ended = c.set(rid, protocol=False, wait=True, timeout=30)
        self.assertEqual(ended["metadata"]["generation"], 3)
        self.assertNotIn("protocol", ended["spec"]["control"])
        self.assertEqual(ended["spec"]["control"]["stress_ratio"], 0.1)  # the ramp's from
        self.assertGreaterEqual(ended["status"]["observed_generation"], 3)
        self.assertEqual(c.cancel(rid)["status"]["state"], "CANCELLED")

    def test_a_wrong_token_is_401(self):
        for token in ("not-the-token-0123456789", None):
            with self.subTest(token=token):
                anonymous = Client(self.daemon.url, token=token or "")
                with self.assertRaises(sc.Unauthenticated) as e:
                    anonymous.list()
                self.assertEqual(e.exception.status, 401)
                self.assertEqual(e.exception.code, "UNAUTHENTICATED")
                self.assertIsInstance(e.exception, sc.ShearcellError)
        with self.assertRaises(sc.Unauthenticated):
            next(Client(self.daemon.url, token="wrong-token-wrong-token").watch("r-000000000000"))

    def test_a_bad_scene_names_the_key(self):
        c = self.client
        with self.assertRaises(sc.InvalidArgument) as e:
            c.submit({"grains": {"count": 100, "bogus": 1}})
        self.assertEqual(e.exception.status, 400)
        self.assertEqual(e.exception.code, "INVALID_ARGUMENT")
        self.assertIn("scene.grains.bogus", e.exception.message)
        self.assertIn("scene.grains.bogus", str(e.exception))
        with self.assertRaises(sc.InvalidArgument) as e:
            c.submit(tiny_scene(1), overrides={"control.pressure": -1})
        self.assertIn("scene.control.pressure", e.exception.message)
        self.assertEqual(e.exception.problem["instance"], "/v1/runs")

    def test_unknown_run_and_bad_arguments(self):
        c = self.client
        with self.assertRaises(sc.NotFound) as e:
            c.get("r-000000000000")
        self.assertEqual(e.exception.status, 404)
        with self.assertRaises(sc.InvalidArgument) as e:
            c.list(state="SLEEPING")
        self.assertIn("state", e.exception.message)
        with self.assertRaises(ValueError):
            c.set("r-000000000000")
        with self.assertRaises(sc.ConnectionFailed):
            Client("http://127.0.0.1:1", timeout=2).list()

    @unittest.skipUnless(HAVE_MATPLOTLIB, "matplotlib is missing (python3-matplotlib)")
    def test_the_example_draws_a_run(self):
        """examples/live_convergence.py --headless on a short run writes its PNG."""
        scene = self.dir / "example_scene.json"
        scene.write_text(json.dumps(tiny_scene(4, seed=3)))
        png = self.dir / "convergence.png"
        result = subprocess.run(
            [sys.executable, str(HERE.parent / "examples" / "live_convergence.py"), "--url",
             self.daemon.url, "--token", TOKEN, "--scene", str(scene), "--set",
             "run.sample_every_strain=0.1", "--headless", str(png)],
            capture_output=True, text=True, timeout=120)
        self.assertEqual(result.returncode, 0, result.stderr)
        self.assertIn("SUCCEEDED", result.stderr)
        self.assertEqual(png.read_bytes()[:8], b"\x89PNG\r\n\x1a\n")


def main():
    global SHEARCELLD, SCRATCH
    args = sys.argv[1:]
    rest = [a for a in args if a.startswith("-")]
    paths = [a for a in args if not a.startswith("-")]
    if paths:
        SHEARCELLD = paths[0]
    if len(paths) > 1:
        SCRATCH = paths[1]
        os.makedirs(SCRATCH, exist_ok=True)
    if not os.access(SHEARCELLD, os.X_OK):
        print(f"{SHEARCELLD}: not an executable (give the path of shearcelld)")
        return 1
    signal.signal(signal.SIGALRM, _watchdog)
    signal.alarm(WATCHDOG_SECONDS)
    started = time.monotonic()
    program = unittest.main(argv=[sys.argv[0]] + rest, exit=False, verbosity=2)
    print(f"{time.monotonic() - started:.1f} s")
    if not program.result.wasSuccessful():
        print(f"--- shearcelld log (tail) ---\n{DAEMON_LOG}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
