#!/usr/bin/python3
"""Throughput of the executors (issue 15): N standard runs through one daemon, one after
another (threads executor, --workers 1) against all at once through the slurm (or process)
executor (--workers N), in pairs, alternating which goes first. Prints the CPU model, each
wall time and the ratio parallel / sequential.

  bench/executor_throughput.py [--build build] [--runs 8] [--strain 2] [--pairs 1]
                               [--executor slurm|process]

The runs are examples/standard.json with run.shear_strain set to --strain (the full 40 takes
minutes per run); the slurm executor needs a cluster (tests/cluster/slurm-up.sh as root)."""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "validation"))
from runs import cpu_model  # noqa: E402  (one home for the CPU line of every measurement)


def request(port, method, path, body=None):
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or b"null")


def batch(build, scene, runs, flags):
    """Wall seconds from the first submission to the last run SUCCEEDED."""
    work = tempfile.mkdtemp(prefix="shearcell_throughput_")
    ports_file = os.path.join(work, "ports.json")
    log = open(os.path.join(work, "daemon.log"), "w")
    daemon = subprocess.Popen(
        [os.path.join(build, "server", "shearcelld"), "--data-root", os.path.join(work, "data"),
         "--http-port", "0", "--no-zmq", "--ports-file", ports_file, "--log-level", "warn"]
        + flags, stdout=log, stderr=log)
    try:
        while not os.path.exists(ports_file):
            if daemon.poll() is not None:
                sys.exit(f"the daemon exited: see {log.name}")
            time.sleep(0.05)
        port = json.load(open(ports_file))["http"]
        start = time.monotonic()
        ids = [request(port, "POST", "/v1/runs", {"scene": dict(scene, seed=k + 1)})["metadata"]["id"]
               for k in range(runs)]
        pending = set(ids)
        while pending:
            for run_id in list(pending):
                state = request(port, "GET", f"/v1/runs/{run_id}")["status"]["state"]
                if state == "SUCCEEDED":
                    pending.discard(run_id)
                elif state in ("FAILED", "CANCELLED"):
                    sys.exit(f"run {run_id} {state}: see {work}")
            time.sleep(0.2)
        return time.monotonic() - start
    finally:
        daemon.terminate()
        daemon.wait(timeout=60)
        log.close()
        shutil.rmtree(work, ignore_errors=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--build", default=os.path.join(ROOT, "build"))
    p.add_argument("--runs", type=int, default=8)
    p.add_argument("--strain", type=float, default=2.0)
    p.add_argument("--pairs", type=int, default=1)
    p.add_argument("--executor", default="slurm", choices=["slurm", "process"])
    a = p.parse_args()
    scene = json.load(open(os.path.join(ROOT, "examples", "standard.json")))
    scene["run"]["shear_strain"] = a.strain
    scene["run"].pop("target_error", None)  # every run the same length
    print(f"cpu: {cpu_model()} ({os.cpu_count()} logical CPUs)")
    print(f"{a.runs} runs of examples/standard.json to strain {a.strain}")
    sequential_flags = ["--workers", "1"]
    parallel_flags = ["--workers", str(a.runs), "--executor", a.executor]
    ratios = []
    for k in range(a.pairs):
        order = [("sequential", sequential_flags), (a.executor, parallel_flags)]
        if k % 2:
            order.reverse()
        times = {}
        for name, flags in order:
            times[name] = batch(a.build, scene, a.runs, flags)
            print(f"pair {k + 1}: {name}: {times[name]:.1f} s", flush=True)
        ratios.append(times[a.executor] / times["sequential"])
        print(f"pair {k + 1}: {a.executor} / sequential = {ratios[-1]:.3f}", flush=True)
    print(f"ratio {a.executor} / sequential: " + ", ".join(f"{r:.3f}" for r in ratios))


if __name__ == "__main__":
    main()
