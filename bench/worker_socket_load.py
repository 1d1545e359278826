#!/usr/bin/python3
"""How much worker traffic one shearcelld sustains (issue 15, docs/scale-out.md "Limits").

The daemon runs with --executor process and a fake worker as its --worker-binary, so that no
simulation competes for the CPU. By default that is a shell shim (the daemon spawns it with
--connect EP --run ID --run-dir DIR --secret-file FILE --attempt N; it hands its arguments to
one load-generator process and sleeps, so that the daemon's process watch sees a live worker
with its command line); with --per-process it is this script, one Python process per run.
Either way each fake run reads the run's secret, says hello (running false), takes the
assign, then sends what a real shearcelld-worker sends for a run in its shear phase:

  status    sequenced, every STATUS_EVERY s (the driver's default: 1), phases spread: the
            assign's status, state RUNNING, phase shear, step increasing, with conditions and
            observables shaped like proto/examples/run_running.json (about 3 kB)
  event     sequenced, kind obs, RATE per second: an obs/v1 body as RunDriver::on_sample
  rows      every 0.5 s, the series rows of the samples since the last (one per obs)
  progress  every 0.5 s;  heartbeat every 0.5 s

and records the daemon's heartbeat acks ({"acked": seq}, every 0.5 s per run): sequenced
messages acknowledged per second, the backlog (sent seq minus acked seq) and the age, at its
ack, of the newest message acked (up to 0.5 s of it is the wait for the next heartbeat).
For each RUNS:RATE[:STATUS_EVERY] of --plan the bench starts a fresh daemon (--workers
RUNS, a scratch data root under /tmp, loopback), creates RUNS runs over REST, waits until
every fake run is assigned, measures 2 s of idle (heartbeats only), then --seconds of
traffic (the first --warmup s not counted), and reads from /proc: the daemon's CPU
(utime+stime), its busiest thread, the time its threads waited for a CPU while runnable
(schedstat: a starved daemon, not a slow one), the load generator's CPU and wait, the rest
of the machine's CPU, and the daemon's RSS. It stops the daemon (SIGTERM), the generator and
every shim at the end of each measurement, on errors and on ^C too.

  /usr/bin/python3 bench/worker_socket_load.py [--daemon /tmp/bench-bin/shearcelld]
        [--plan 10:20,10:500,50:20,...] [--seconds 10] [--json out.json] [--per-process]

Numbers are indicative: the fake workers run on the same machine, and the machine may be
shared (the "other CPU" column says how much of it something else used)."""
import argparse
import glob
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "validation"))
from runs import cpu_model  # noqa: E402  (one home for the CPU line of every measurement)
CTL_ENV = "SHEARCELL_WORKER_LOAD_CTL"
TICKS = os.sysconf("SC_CLK_TCK")
SERIES_HEADER = ("step,time,phase,shear_strain,height,wall_pressure,wall_shear_stress,"
                 "kinetic_energy,solid_fraction,contacts,bulk_solid_fraction,bulk_friction,"
                 "coordination,steady\n")


# ------------------------------------------------------------------------------------------
# The fake workers: one FakeRun per run, driven by a process of its own (--per-process) or,
# by default, all of them by one load generator (the daemon spawns a shell shim per run that
# hands its arguments to the generator and sleeps, so that its pid and command line are
# those of a worker for the daemon's process watch).
# ------------------------------------------------------------------------------------------

SHIM = """#!/bin/bash
# A fake shearcelld-worker for bench/worker_socket_load.py: hands its arguments (and pid)
# to the load generator, then stays alive while its daemon does.
ctl="$%s"
parent=$PPID
printf '%%s\\n' "$$" "$@" > "$ctl/spawned/.$$" && mv "$ctl/spawned/.$$" "$ctl/spawned/$$"
while kill -0 "$parent" 2>/dev/null && [ ! -e "$ctl/quit" ]; do sleep 1; done
""" % CTL_ENV


def worker_args(argv):
    a = argparse.ArgumentParser()
    a.add_argument("--connect", required=True)
    a.add_argument("--run", required=True)
    a.add_argument("--run-dir", required=True)
    a.add_argument("--secret-file", required=True)
    a.add_argument("--attempt", default="1")
    o, _ = a.parse_known_args(argv)
    return o


class FakeRun:
    def __init__(self, zmq, context, ctl, cfg, o, pid):
        self.zmq, self.ctl, self.o, self.pid = zmq, ctl, o, pid
        self.secret = open(o.secret_file).read().split("\n")[0]
        s = context.socket(zmq.DEALER)
        s.setsockopt(zmq.ROUTING_ID, f"{o.run}.{o.attempt}.{pid}".encode())
        s.setsockopt(zmq.SNDHWM, 0)
        s.setsockopt(zmq.RCVHWM, 0)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(o.connect)
        self.sock = s
        self.rate = float(cfg["rate"])
        self.status_every = float(cfg["status_every"])
        self.drain = float(cfg["drain"])
        self.rng = random.Random(o.run)
        self.seq = 0
        self.send_time = [0.0]    # send_time[seq]
        self.acks = []            # (t, acked, sent) at each heartbeat received in the window
        self.delays = []          # age of the newest acked message, at each ack
        self.unsequenced = 0      # heartbeat, progress, rows sent in the window
        self.status = None
        self.generation = 1
        self.step, self.strain = 0, 0.0
        self.rows = []
        self.t0 = self.t1 = self.w0 = None
        self.seq_w0 = self.seq_t1 = None  # (t, seq) at the start and the end of the window
        self.events = 0
        self.next_status = self.next_half = 0.0
        self.stats_written = False
        self.releasing = False
        self.done = None          # an exit code once finished
        self.last_acked = 0
        self.started = time.monotonic()
        self.hello()

    def send(self, kind, text):
        self.sock.send_multipart([kind, text.encode()])

    def hello(self):
        self.send(b"hello", json.dumps({"run": self.o.run, "secret": self.secret,
                                        "attempt": int(self.o.attempt), "pid": self.pid,
                                        "host": socket.gethostname(), "running": False,
                                        "acked": 0}))

    def receive(self):
        zmq = self.zmq
        while self.done is None:
            try:
                kind, body = self.sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            now = time.monotonic()
            b = json.loads(body)
            if kind == b"assign" and self.status is None:
                run = b["run"]
                self.generation = run["metadata"].get("generation", 1)
                status = dict(run["status"])
                for key in ("phase", "conditions", "observables", "steps_per_second"):
                    status[key] = EXAMPLE_STATUS[key]
                status["state"] = "RUNNING"
                status["observed_generation"] = self.generation
                status.pop("executor", None)
                self.status = status
                open(os.path.join(self.ctl, "ready", self.o.run), "w").close()
            elif kind in (b"heartbeat", b"welcome"):
                acked = int(b.get("acked", 0))
                if self.t0 is not None and self.t0 <= now:
                    self.acks.append((now, acked, self.seq))
                    if self.last_acked < acked < len(self.send_time):
                        self.delays.append(now - self.send_time[acked])
                self.last_acked = max(self.last_acked, acked)
                if self.releasing and acked >= self.seq:
                    self.done = 0
            elif kind in (b"stop", b"cancel", b"pause", b"abandon") and not self.releasing:
                self.seq += 1
                self.send_time.append(now)
                self.send(b"released", json.dumps({"seq": self.seq, "stopped": kind == b"stop"}))
                self.releasing = True
            elif kind in (b"who", b"unknown"):
                self.hello()
            elif kind == b"refused":
                sys.stderr.write(f"refused: {body!r}\n")
                self.done = 3

    def tick(self, now, go):
        if self.done is not None or self.releasing:
            return
        if self.status is None:
            if now - self.started > 120:
                self.done = 4
            return
        if self.t0 is None and go:
            self.t0, self.t1, self.w0 = go
            # Runs' status writes are spread over the period, not all at t0.
            self.next_status = self.t0 + self.rng.uniform(0, self.status_every)
        active = self.t0 is not None and self.t0 <= now < self.t1
        if self.t0 is not None:
            if self.seq_w0 is None and now >= self.w0:
                self.seq_w0 = (now, self.seq)
            if self.seq_t1 is None and now >= self.t1:
                self.seq_t1 = (now, self.seq)
        if active:
            # The obs events due by now (a steady rate, sent in small bursts).
            due = int((now - self.t0) * self.rate)
            rng, rows = self.rng, self.rows
            while self.events < due:
                self.events += 1
                self.seq += 1
                self.step += 100
                self.strain += 0.002
                step, strain, t = self.step, self.strain, self.step * 1e-4
                height = 25.6 + rng.uniform(-0.05, 0.05)
                ke = 312.0 + rng.uniform(-5, 5)
                nu = 0.769 + rng.uniform(-0.003, 0.003)
                mu = 0.38 + rng.uniform(-0.02, 0.02)
                z = 3.1 + rng.uniform(-0.1, 0.1)
                pw = 1.0 + rng.uniform(-0.01, 0.01)
                sw = 0.379 + rng.uniform(-0.01, 0.01)
                self.send_time.append(now)
                self.send(b"event",
                          '{"seq":%d,"event":{"kind":"obs","generation":%d,"step":%d,'
                          '"time":%.10g,"body":{"strain":%.10g,"height":%.10g,'
                          '"kinetic_energy":%.10g,"solid_fraction":%.10g,"friction":%.10g,'
                          '"coordination":%.10g,"wall_pressure":%.10g,'
                          '"wall_shear_stress":%.10g,"steady":"steady"}}}'
                          % (self.seq, self.generation, step, t, strain, height, ke, nu, mu, z,
                             pw, sw))
                rows.append("%d,%.10g,shear,%.10g,%.10g,%.10g,%.10g,%.10g,%.10g,%d,%.8g,%.8g,"
                            "%.8g,steady\n" % (step, t, strain, height, pw, sw, ke, nu,
                                                rng.randint(180, 220), nu, mu, z))
            if now >= self.next_status:
                self.next_status = now + self.status_every
                self.seq += 1
                self.status["step"] = self.step
                self.status["time"] = self.step * 1e-4
                self.status["strain"] = self.strain
                self.send_time.append(now)
                self.send(b"status", json.dumps({"seq": self.seq, "status": self.status,
                                                 "publish": True}))
        if now >= self.next_half:
            self.next_half = now + 0.5
            self.send(b"heartbeat", "{}")
            self.send(b"progress", json.dumps({"strain": self.strain, "target_strain": 5000.0,
                                               "steps_per_second": 50000.0}))
            n = 2
            if self.rows:
                self.send(b"rows", json.dumps({"reset": False,
                                               "csv": SERIES_HEADER + "".join(self.rows)}))
                self.rows = []
                n += 1
            if active:
                self.unsequenced += n
        if self.t1 is not None and now > self.t1 + self.drain and not self.stats_written:
            self.stats_written = True
            tmp = os.path.join(self.ctl, "stats", self.o.run + ".tmp")
            with open(tmp, "w") as f:
                json.dump({"run": self.o.run, "t0": self.t0, "t1": self.t1, "sent": self.seq,
                           "events": self.events, "unsequenced": self.unsequenced,
                           "seq_w0": self.seq_w0, "seq_t1": self.seq_t1,
                           "acks": self.acks, "delays": self.delays}, f)
            os.rename(tmp, os.path.join(self.ctl, "stats", self.o.run + ".json"))


EXAMPLE_STATUS = json.load(open(os.path.join(ROOT, "proto", "examples",
                                             "run_running.json")))["status"]


def drive(runs, poll_new, stop):
    """Drives FakeRuns until stop(): their messages, then what is due."""
    import zmq
    poller = zmq.Poller()
    by_socket = {}
    go = None
    next_look = 0.0
    last = time.monotonic()
    while not stop():
        now = time.monotonic()
        if now - last > 0.2:  # the load generator itself stalled: said, since it skews the load
            sys.stderr.write(f"load generator: a {now - last:.2f} s gap at {now:.2f}\n")
        last = now
        if now >= next_look:
            next_look = now + 0.05
            for r in poll_new():
                runs.append(r)
                poller.register(r.sock, zmq.POLLIN)
                by_socket[r.sock] = r
            if go is None and os.path.exists(os.path.join(CTL, "go.json")):
                try:
                    g = json.load(open(os.path.join(CTL, "go.json")))
                    go = (g["t0"], g["t1"], g["w0"])
                except (ValueError, KeyError):
                    pass
        for sock, _ in poller.poll(5):
            by_socket[sock].receive()
        now = time.monotonic()
        for r in runs:
            r.tick(now, go)
        for r in [r for r in runs if r.done is not None]:
            poller.unregister(r.sock)
            del by_socket[r.sock]
            r.sock.close()
            runs.remove(r)


CTL = os.environ.get(CTL_ENV, "")


def fake_worker(argv):
    """--per-process: this process is the run's worker."""
    import zmq
    o = worker_args(argv)
    cfg = json.load(open(os.path.join(CTL, "config.json")))
    with open(os.path.join(CTL, "pids", o.run), "w") as f:
        f.write(str(os.getpid()))
    parent = os.getppid()
    run = FakeRun(zmq, zmq.Context(1), CTL, cfg, o, os.getpid())
    pending = [run]
    runs = []

    def new():
        out = list(pending)
        pending.clear()
        return out
    drive(runs, new, lambda: run.done is not None or os.getppid() != parent
          or os.path.exists(os.path.join(CTL, "quit")))
    return run.done or 0


def generator():
    """The default: one process drives the runs of every shim the daemon spawned."""
    import zmq
    cfg = json.load(open(os.path.join(CTL, "config.json")))
    context = zmq.Context(1)
    seen = set()
    parent = os.getppid()

    def new():
        out = []
        for name in os.listdir(os.path.join(CTL, "spawned")):
            if name.startswith(".") or name in seen:
                continue
            seen.add(name)
            lines = open(os.path.join(CTL, "spawned", name)).read().split("\n")
            pid, argv = int(lines[0]), [x for x in lines[1:] if x]
            with open(os.path.join(CTL, "pids", name), "w") as f:
                f.write(str(pid))
            out.append(FakeRun(zmq, context, CTL, cfg, worker_args(argv), pid))
        return out
    drive([], new, lambda: os.getppid() != parent or os.path.exists(os.path.join(CTL, "quit")))
    return 0


# ------------------------------------------------------------------------------------------
# The bench
# ------------------------------------------------------------------------------------------

def cpu_ticks(stat_path):
    try:
        with open(stat_path) as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])  # utime, stime
    except (OSError, IndexError):
        return 0


def threads_ticks(pid):
    out = {}
    for path in glob.glob(f"/proc/{pid}/task/*/stat"):
        out[path.split("/")[4]] = cpu_ticks(path)
    return out


def runqueue_wait_s(pid):
    """Seconds the process's threads have waited for a CPU while runnable (schedstat)."""
    total = 0
    for path in glob.glob(f"/proc/{pid}/task/*/schedstat"):
        try:
            total += int(open(path).read().split()[1])
        except (OSError, IndexError, ValueError):
            pass
    return total / 1e9


def machine_ticks():
    """(busy, total) jiffies of all CPUs, from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + v[4]
    return sum(v) - idle, sum(v)


def rss_mb(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def request(port, method, path, body=None):
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or b"null")


def worker_pids(ctl):
    pids = []
    for path in glob.glob(os.path.join(ctl, "pids", "*")):
        try:
            pids.append(int(open(path).read()))
        except (OSError, ValueError):
            pass
    return pids


def kill_all(daemon, generator, ctl):
    """The daemon first (SIGTERM: it stops its workers), then the load generator, then
    whatever fake worker is left, by pid."""
    if daemon and daemon.poll() is None:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=15)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon.wait()
    open(os.path.join(ctl, "quit"), "w").close()
    if generator and generator.poll() is None:
        try:
            generator.wait(timeout=5)
        except subprocess.TimeoutExpired:
            generator.kill()
            generator.wait()
    time.sleep(0.2)
    for pid in worker_pids(ctl):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def percentile(values, q):
    if not values:
        return float("nan")
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def measure(args, runs, rate, status_every, work):
    ctl = os.path.join(work, "ctl")
    for d in ("pids", "ready", "stats", "spawned"):
        os.makedirs(os.path.join(ctl, d))
    with open(os.path.join(ctl, "config.json"), "w") as f:
        json.dump({"rate": rate, "status_every": status_every, "drain": args.drain}, f)
    data = os.path.join(work, "data")
    ports_file = os.path.join(work, "ports.json")
    log = open(os.path.join(work, "daemon.log"), "w")
    env = dict(os.environ, **{CTL_ENV: ctl})
    generator = None
    if args.per_process:
        binary = os.path.abspath(__file__)
    else:
        binary = os.path.join(ctl, "fake-worker.sh")
        with open(binary, "w") as f:
            f.write(SHIM)
        os.chmod(binary, 0o755)
        generator = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--generate"],
                                     env=env, stdout=log, stderr=log)
    daemon = subprocess.Popen(
        [args.daemon, "--data-root", data, "--http-port", "0", "--no-zmq", "--ports-file",
         ports_file, "--executor", "process", "--worker-binary", binary,
         "--workers", str(runs), "--log-level", "warn"],
        stdout=log, stderr=log, env=env)
    try:
        deadline = time.monotonic() + 30
        while not os.path.exists(ports_file):
            if daemon.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the daemon did not start: see {log.name}")
            time.sleep(0.05)
        time.sleep(0.1)
        port = json.load(open(ports_file))["http"]
        scene = {"grains": {"count": 100}, "cell": {"length": 10}, "preparation": {"window": 1},
                 "run": {"shear_strain": 5000}}
        for _ in range(runs):
            request(port, "POST", "/v1/runs", {"scene": scene})
        deadline = time.monotonic() + 60 + runs * 0.5
        while len(os.listdir(os.path.join(ctl, "ready"))) < runs:
            if daemon.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"only {len(os.listdir(os.path.join(ctl, 'ready')))} of "
                                   f"{runs} fake workers assigned: see {log.name}")
            time.sleep(0.1)
        time.sleep(1.0)
        pid = daemon.pid
        wpids = [generator.pid] if generator else worker_pids(ctl)
        # Idle: every run held, only heartbeats and progress.
        i0, it0 = cpu_ticks(f"/proc/{pid}/stat"), time.monotonic()
        time.sleep(2.0)
        idle_cpu = (cpu_ticks(f"/proc/{pid}/stat") - i0) / TICKS / (time.monotonic() - it0)
        t0 = time.monotonic() + 0.3
        t1 = t0 + args.seconds
        with open(os.path.join(ctl, "go.tmp"), "w") as f:
            json.dump({"t0": t0, "t1": t1, "w0": t0 + args.warmup}, f)
        os.rename(os.path.join(ctl, "go.tmp"), os.path.join(ctl, "go.json"))
        # The window measured: after a warm-up of 2 s.
        w0 = t0 + args.warmup
        time.sleep(max(0.0, w0 - time.monotonic()))
        c0, th0, wc0 = cpu_ticks(f"/proc/{pid}/stat"), threads_ticks(pid), \
            sum(cpu_ticks(f"/proc/{p}/stat") for p in wpids)
        b0 = machine_ticks()
        q0 = runqueue_wait_s(pid), sum(runqueue_wait_s(p) for p in wpids)
        m0 = time.monotonic()
        time.sleep(max(0.0, t1 - time.monotonic()))
        c1, th1, wc1 = cpu_ticks(f"/proc/{pid}/stat"), threads_ticks(pid), \
            sum(cpu_ticks(f"/proc/{p}/stat") for p in wpids)
        b1 = machine_ticks()
        q1 = runqueue_wait_s(pid), sum(runqueue_wait_s(p) for p in wpids)
        m1 = time.monotonic()
        rss = rss_mb(pid)
        span = m1 - m0
        daemon_cpu = (c1 - c0) / TICKS / span
        busiest = max(((th1[t] - th0.get(t, 0)) / TICKS / span for t in th1), default=0.0)
        workers_cpu = (wc1 - wc0) / TICKS / span
        daemon_wait = (q1[0] - q0[0]) / span
        load_wait = (q1[1] - q0[1]) / span
        machine_busy = os.cpu_count() * (b1[0] - b0[0]) / max(b1[1] - b0[1], 1)
        deadline = t1 + args.drain + 20
        while len(glob.glob(os.path.join(ctl, "stats", "*.json"))) < runs:
            if time.monotonic() > deadline:
                break
            time.sleep(0.2)
        stats = [json.load(open(p)) for p in glob.glob(os.path.join(ctl, "stats", "*.json"))]
        if daemon.poll() is not None:
            raise RuntimeError(f"the daemon exited during the measurement: see {log.name}")
    finally:
        kill_all(daemon, generator, ctl)
        log.close()

    # Acked sequenced messages per second in [w0, t1], per run, summed; the backlog
    # (sent - acked) at the acks in the first and the last third of the window; the delays.
    acked_rate = sent_rate = 0.0
    backlog_first, backlog_last, backlog_end, delays = [], [], [], []
    sent_seq = unseq = stalled = 0
    drained_rate = 0.0  # acked per second from w0 to the last ack, the drain included
    for s in stats:
        later = [a for a in s["acks"] if a[0] >= w0]
        if len(later) >= 2 and later[-1][0] - later[0][0] > 1.0:
            drained_rate += (later[-1][1] - later[0][1]) / (later[-1][0] - later[0][0])
        inside = [a for a in s["acks"] if w0 <= a[0] <= t1]
        if s["seq_w0"] and s["seq_t1"]:
            sent_rate += (s["seq_t1"][1] - s["seq_w0"][1]) / (s["seq_t1"][0] - s["seq_w0"][0])
        if len(inside) < 2 or inside[-1][1] == inside[0][1]:
            stalled += 1  # no ack, or no progress of its acks, in the window
        if len(inside) >= 2 and inside[-1][0] - inside[0][0] > 1.0:
            acked_rate += (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])
        third = (t1 - w0) / 3
        backlog_first += [a[2] - a[1] for a in inside if a[0] < w0 + third]
        backlog_last += [a[2] - a[1] for a in inside if a[0] >= t1 - third]
        after = [a for a in s["acks"] if a[0] > t1]
        if after:
            backlog_end.append(after[-1][2] - after[-1][1])
        delays += s["delays"]
        sent_seq += s["sent"]
        unseq += s["unsequenced"]
    offered_seq = runs * (rate + 1.0 / status_every)
    offered_unseq = runs * (3 / 0.5 if rate > 0 else 2 / 0.5)
    mean = lambda v: sum(v) / len(v) if v else float("nan")
    growth = (mean(backlog_last) - mean(backlog_first)) / (2 * (t1 - w0) / 3)  # msgs/s per run
    saturated = (len(stats) < runs or stalled > 0 or not backlog_last
                 or acked_rate < 0.9 * sent_rate
                 or growth > 0.05 * (rate + 1.0 / status_every)
                 or busiest > 0.9 or daemon_cpu > 0.95 * os.cpu_count())
    return {
        "runs": runs, "rate": rate, "status_every": status_every, "stats_from": len(stats),
        "stalled_runs": stalled,
        "machine_busy": machine_busy, "daemon_runqueue_wait": daemon_wait,
        "load_runqueue_wait": load_wait,
        "other_cpu": max(0.0, machine_busy - daemon_cpu - workers_cpu),
        "offered_seq_per_s": offered_seq, "sent_seq_per_s": sent_rate,
        "acked_seq_per_s": acked_rate, "acked_incl_drain_per_s": drained_rate,
        "unsequenced_per_s": offered_unseq,
        "daemon_cpu": daemon_cpu, "busiest_thread_cpu": busiest, "idle_cpu": idle_cpu,
        "workers_cpu": workers_cpu, "rss_mb": rss,
        "backlog_mean_first": mean(backlog_first), "backlog_mean_last": mean(backlog_last),
        "backlog_after_drain_max": max(backlog_end, default=float("nan")),
        "backlog_growth_per_run_per_s": growth,
        "delay_p50": percentile(delays, 0.5), "delay_p99": percentile(delays, 0.99),
        "delay_max": max(delays, default=float("nan")),
        "us_cpu_per_msg": 1e6 * daemon_cpu / max(acked_rate + offered_unseq, 1e-9),
        "saturated": saturated,
    }


# The event rate with few runs (the messages' cost), the status writes alone (the store's),
# then the number of runs at a realistic rate, and that again without status writes.
DEFAULT_PLAN = ("10:20,10:100,10:500,10:2000,10:5000,1:0:0.01,10:0:0.05,"
                "50:20,100:20,200:20,200:20:1000")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--daemon", default="/tmp/bench-bin/shearcelld")
    p.add_argument("--runs", help="with --rates, instead of --plan: e.g. 10,50,200")
    p.add_argument("--rates", help="obs events per second per run: e.g. 20,100,500")
    p.add_argument("--seconds", type=float, default=10)
    p.add_argument("--warmup", type=float, default=2)
    p.add_argument("--drain", type=float, default=3)
    p.add_argument("--status-every", type=float, default=1.0,
                   help="seconds between status messages per run (the driver's default: 1)")
    p.add_argument("--plan", default=DEFAULT_PLAN,
                   help="RUNS:RATE[:STATUS_EVERY],... (default: %(default)s)")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--keep", action="store_true", help="keep the data roots")
    p.add_argument("--per-process", action="store_true",
                   help="one Python process per fake worker (the daemon spawns this script); "
                        "default: one load generator drives them all")
    args = p.parse_args()
    if not os.access(args.daemon, os.X_OK):
        sys.exit(f"no daemon at {args.daemon} (--daemon)")
    if not (args.runs and args.rates):
        plan = []
        for item in args.plan.split(","):
            f = item.split(":")
            plan.append((int(f[0]), float(f[1]), float(f[2]) if len(f) > 2 else args.status_every))
    else:  # --runs x --rates
        plan = [(int(n), float(r), args.status_every)
                for n in args.runs.split(",") for r in args.rates.split(",")]
    print(f"CPU: {cpu_model()} x {os.cpu_count()} (shared machine: numbers are indicative)")
    print(f"daemon: {args.daemon}; fake workers: {os.path.abspath(__file__)}")
    print(f"window {args.seconds:g} s ({args.warmup:g} s warm-up not counted), status every "
          f"--status-every s per run (default {args.status_every:g}), rows/progress/heartbeat "
          f"every 0.5 s per run")
    print("load: " + ("one process per fake worker" if args.per_process
                      else "one load generator process drives all fake workers"))
    cols = ["runs", "obs/s/run", "status every s", "offered seq/s", "sent seq/s",
            "acked seq/s (incl. drain)", "unseq/s",
            "daemon CPU", "busiest thread", "idle CPU", "runq wait", "load CPU", "load runq wait", "other CPU", "RSS MB",
            "backlog/run first->last", "ack age p50/p99/max s", "us CPU/msg", "saturated"]
    print(" | ".join(cols))
    results = []
    # SIGTERM as ^C: measure()'s finally stops the daemon and the fake workers.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    for runs, rate, status_every in plan:
        work = tempfile.mkdtemp(prefix=f"shearcell_wload_{runs}_{int(rate)}_")
        try:
            r = measure(args, runs, rate, status_every, work)
        except RuntimeError as e:
            print(f"{runs} | {rate:g} | {status_every:g} | failed: {e}", flush=True)
            continue
        finally:
            if not args.keep:
                shutil.rmtree(work, ignore_errors=True)
        results.append(r)
        print(" | ".join([
            f"{runs}", f"{rate:g}", f"{status_every:g}", f"{r['offered_seq_per_s']:.0f}",
            f"{r['sent_seq_per_s']:.0f}",
            f"{r['acked_seq_per_s']:.0f} ({r['acked_incl_drain_per_s']:.0f})",
            f"{r['unsequenced_per_s']:.0f}", f"{100 * r['daemon_cpu']:.0f}%",
            f"{100 * r['busiest_thread_cpu']:.0f}%", f"{100 * r['idle_cpu']:.0f}%",
            f"{100 * r['daemon_runqueue_wait']:.0f}%",
            f"{100 * r['workers_cpu']:.0f}%", f"{100 * r['load_runqueue_wait']:.0f}%",
            f"{100 * r['other_cpu']:.0f}%",
            f"{r['rss_mb']:.0f}",
            f"{r['backlog_mean_first']:.1f} -> {r['backlog_mean_last']:.1f}",
            f"{r['delay_p50']:.2f}/{r['delay_p99']:.2f}/{r['delay_max']:.2f}",
            f"{r['us_cpu_per_msg']:.1f}", "YES" if r["saturated"] else "no"]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cpu": cpu_model(), "cores": os.cpu_count(), "args": vars(args),
                       "results": results}, f, indent=1)


if __name__ == "__main__":
    if "--connect" in sys.argv[1:]:
        sys.exit(fake_worker(sys.argv[1:]))
    if sys.argv[1:] == ["--generate"]:
        sys.exit(generator())
    main()
