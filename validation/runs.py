"""What the validation scripts share: one scene run by `shearcell simulate` into its own
directory, shearcelld on loopback for the studies that need the daemon, the machine's CPU
model for their reports, and the findings written by hand that a regenerated report keeps.
Standard library only."""
import json
import os
import platform
import signal
import subprocess
import time
import urllib.error
import urllib.request


def simulate(cli, out, scene, ok_codes=(0,)):
    """Runs `scene` in OUT/<scene name>/ and returns (directory, summary or None, output); the
    summary is None when the exit code is not in `ok_codes`."""
    directory = os.path.join(out, scene["name"])
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, "scene.json")
    with open(path, "w") as f:
        json.dump(scene, f, indent=2)
    done = subprocess.run([cli, "simulate", path, "--out", directory, "-q"],
                          capture_output=True, text=True)
    if done.returncode not in ok_codes:
        return directory, None, done.stdout + done.stderr
    with open(os.path.join(directory, "summary.json")) as f:
        return directory, json.load(f), done.stdout


class Daemon:
    """shearcelld on free loopback ports (--http-port 0 ... --ports-file) with its data under
    ROOT/data and its log in ROOT/shearcelld.log; `args`, more of its flags. start() waits for
    /readyz; kill9() and terminate() stop it; request() is one REST call (status, JSON)."""

    def __init__(self, binary, root, args=()):
        self.binary, self.root = binary, root
        self.args = list(args)
        self.process = None
        self.port = None
        self.starts = 0

    def start(self):
        """Starts shearcelld and waits until /readyz answers 200; seconds that took."""
        ports = os.path.join(self.root, "ports.json")
        if os.path.exists(ports):
            os.remove(ports)
        log = open(os.path.join(self.root, "shearcelld.log"), "ab")
        began = time.monotonic()
        self.process = subprocess.Popen(
            [self.binary, "--data-root", os.path.join(self.root, "data"), "--bind", "127.0.0.1",
             "--http-port", "0", "--zmq-control-port", "0", "--zmq-data-port", "0",
             "--zmq-snapshot-port", "0", "--ports-file", ports] + self.args,
            stdout=log, stderr=log)
        log.close()
        self.starts += 1
        while True:
            if self.process.poll() is not None:
                raise RuntimeError("shearcelld exited with %d; see %s" %
                                   (self.process.returncode, os.path.join(self.root, "shearcelld.log")))
            if time.monotonic() - began > 60:
                raise RuntimeError("shearcelld not ready after 60 s")
            if os.path.exists(ports):
                self.port = json.load(open(ports))["http"]
                try:
                    with urllib.request.urlopen(self.url("/readyz"), timeout=5) as r:
                        if r.status == 200:
                            return time.monotonic() - began
                except (urllib.error.URLError, ConnectionError):
                    pass
            time.sleep(0.005)

    def kill9(self):
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()

    def terminate(self):
        self.process.send_signal(signal.SIGTERM)
        return self.process.wait(timeout=120)

    def url(self, path):
        return "http://127.0.0.1:%d%s" % (self.port, path)

    def request(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url(path), data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def findings_section(name):
    """The lines of a report's "## Findings" from validation/NAME (written by people from the
    report's numbers, kept next to the scripts so that regenerating the report keeps them);
    none when the file does not exist."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return ["## Findings", "", f.read().strip(), ""]
