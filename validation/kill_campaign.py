#!/usr/bin/python3
"""The kill -9 campaign (issue 14): shearcelld is killed with SIGKILL at random moments while
it runs small scenes, restarted each time, and must lose no run and end every run exactly as
an uninterrupted `shearcell simulate` of the same scene does.

    /usr/bin/python3 validation/kill_campaign.py [--kills 36] [--runs 6] [--seed S]

Steps: shearcelld on free loopback ports (--http-port 0 ... --ports-file) with a scratch data
root; RUNS scenes submitted over REST (a few hundred grains, different seeds); then, until
KILLS kills are done, sleep a random time, SIGKILL, restart, check that every submitted id is
still listed (a new batch of RUNS is submitted whenever all have ended, so that every kill
meets running work). Then the daemon runs everything to its end, each scene is run again
with `shearcell simulate SCENE --out DIR`, and the files compared (COMPARED below). Exit
status 0 only when no run was lost, every run SUCCEEDED, and every compared file is
byte-identical. The random choices come from --seed (printed), so a failing campaign can be
run again as it was.
"""
import argparse
import json
import os
import random
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import runs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The files of a run directory (proto/OUTPUTS.md) compared byte for byte: the physics, all
# written from simulated state only. checkpoint.bin is the final one (simulation, observables
# sums, monitor), so it covers every grain's position, velocity and contact history.
COMPARED = ["timeseries.csv", "profiles.csv", "angular.csv", "snapshot.vtk", "snapshot.vtu",
            "checkpoint.bin"]
# Not byte-compared, and why: summary.json holds wall_seconds, cpu_seconds, steps/s, the
# provenance's start and end times and each control change's wall_time; control.log that
# wall_time too. Both are compared as JSON without those keys (WALL_CLOCK_KEYS).
WALL_CLOCK_KEYS = ["wall_seconds", "cpu_seconds", "particle_steps_per_second", "provenance"]


def scene(seed, grains, strain):
    return {
        "schema": "shearcell/scene/v1",
        "name": "kill-campaign-%d" % seed,
        "seed": seed,
        "grains": {"count": grains},
        "cell": {"length": 16},
        "preparation": {"window": 1},
        "run": {"shear_strain": strain},
    }


def submit(daemon, body):
    status, run = daemon.request("POST", "/v1/runs", body)
    if status != 201:
        raise RuntimeError("POST /v1/runs: %d %s" % (status, run))
    return run["metadata"]["id"]


def states(daemon, ids):
    """{id: state} of the runs the daemon knows, by GET of each (None: 404)."""
    out = {}
    for run_id in ids:
        status, run = daemon.request("GET", "/v1/runs/" + run_id)
        out[run_id] = run["status"]["state"] if status == 200 else None
    return out


def without_wall_clock(record):
    """A control change (summary.json's control.history, a control.log line) less wall_time."""
    return {k: v for k, v in record.items() if k != "wall_time"}


def summary_physics(path):
    summary = json.load(open(path))
    for key in WALL_CLOCK_KEYS:
        summary.pop(key, None)
    control = summary.get("control", {})
    control["history"] = [without_wall_clock(c) for c in control.get("history", [])]
    return summary


def control_log(path):
    return [without_wall_clock(json.loads(line)) for line in open(path) if line.strip()]


def compare(run_dir, reference_dir):
    """(identical, differences): COMPARED byte for byte, summary.json and control.log as JSON
    without their wall-clock keys."""
    differences = []
    for name in COMPARED:
        mine, theirs = os.path.join(run_dir, name), os.path.join(reference_dir, name)
        if os.path.exists(mine) != os.path.exists(theirs):
            differences.append(name + " (present in one only)")
        elif os.path.exists(mine) and open(mine, "rb").read() != open(theirs, "rb").read():
            differences.append(name)
    if summary_physics(os.path.join(run_dir, "summary.json")) != summary_physics(
            os.path.join(reference_dir, "summary.json")):
        differences.append("summary.json (beyond its wall-clock keys)")
    if control_log(os.path.join(run_dir, "control.log")) != control_log(
            os.path.join(reference_dir, "control.log")):
        differences.append("control.log (beyond wall_time)")
    return not differences, differences


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=36)
    parser.add_argument("--runs", type=int, default=6, help="runs per batch")
    parser.add_argument("--grains", type=int, default=300)
    parser.add_argument("--strain", type=float, default=3.0)
    parser.add_argument("--seed", type=int, default=None, help="default: from the clock")
    parser.add_argument("--max-interval", type=float, default=2.0,
                        help="kills come after a uniform random 0..this many seconds of running")
    parser.add_argument("--checkpoint-seconds", type=float, default=0.5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--build", default=os.path.join(ROOT, "build"))
    parser.add_argument("--keep", action="store_true", help="keep the scratch directory")
    args = parser.parse_args()
    seed = args.seed if args.seed is not None else int(time.time() * 1000) % 1000000
    rng = random.Random(seed)
    print("kill campaign: seed %d (--seed %d repeats these choices), %d kills, batches of %d "
          "runs of %d grains to shear strain %g" % (seed, seed, args.kills, args.runs,
                                                  args.grains, args.strain), flush=True)

    scratch = tempfile.mkdtemp(prefix="shearcell-kill-campaign-")
    daemon = runs.Daemon(os.path.join(args.build, "server", "shearcelld"), scratch,
                         ["--checkpoint-seconds", str(args.checkpoint_seconds),
                          "--workers", str(args.workers)])
    scenes = {}  # id -> scene
    ready_times = []
    lost_seen = set()
    try:
        daemon.start()

        def submit_batch():
            for _ in range(args.runs):
                s = scene(rng.randrange(1, 2**31), args.grains, args.strain)
                scenes[submit(daemon, {"scene": s})] = s

        submit_batch()
        kills = hits = 0
        while kills < args.kills:
            if all(state in ("SUCCEEDED", "FAILED", "CANCELLED")
                   for state in states(daemon, scenes).values()):
                submit_batch()
            time.sleep(rng.uniform(0, args.max_interval))
            daemon.kill9()
            kills += 1
            ready_times.append(daemon.start())
            now = states(daemon, scenes)
            lost = [i for i, state in now.items() if state is None]
            lost_seen.update(lost)
            running = sum(1 for state in now.values() if state in ("RUNNING", "PENDING"))
            # Unfinished after the restart: unfinished when killed, so the kill met work.
            hits += running > 0
            print("kill %2d: ready again in %.3f s, %d of %d runs unfinished%s" %
                  (kills, ready_times[-1], running, len(scenes),
                   ", LOST: " + " ".join(lost) if lost else ""), flush=True)

        # Everything to its end, without kills.
        deadline = time.monotonic() + 1800
        while True:
            now = states(daemon, scenes)
            if all(state in ("SUCCEEDED", "FAILED", "CANCELLED", None) for state in now.values()):
                break
            if time.monotonic() > deadline:
                raise RuntimeError("runs still unfinished after 30 min: %s" % now)
            time.sleep(0.5)
        lost_seen.update(i for i, state in now.items() if state is None)
        daemon.terminate()

        # The same scenes uninterrupted, and the comparison.
        simulate = os.path.join(args.build, "client", "shearcell")
        rows = []
        for run_id, s in scenes.items():
            reference = os.path.join(scratch, "reference", run_id)
            scene_path = os.path.join(scratch, "reference", run_id + ".json")
            os.makedirs(os.path.dirname(scene_path), exist_ok=True)
            json.dump(s, open(scene_path, "w"))
            subprocess.run([simulate, "simulate", scene_path, "--out", reference, "--quiet"],
                           check=True, stdout=subprocess.DEVNULL)
            run_dir = os.path.join(scratch, "data", "runs", run_id)
            if now[run_id] is None or not os.path.isdir(run_dir):
                rows.append((run_id, "LOST", False, ["(no run directory)"]))
                continue
            identical, differences = compare(run_dir, reference)
            rows.append((run_id, now[run_id], identical, differences))
    finally:
        if daemon.process and daemon.process.poll() is None:
            daemon.kill9()

    print("\n%-16s %-10s %s" % ("run", "state", "result vs shearcell simulate"))
    for run_id, state, identical, differences in rows:
        print("%-16s %-10s %s" % (run_id, state, "identical" if identical
                                  else "DIFFERS: " + ", ".join(differences)))
    succeeded = sum(1 for r in rows if r[1] == "SUCCEEDED")
    identical = sum(1 for r in rows if r[2])
    print("\n| runs | kills (with runs unfinished) | lost | succeeded | identical "
          "| restart to ready (mean / max) |")
    print("|---|---|---|---|---|---|")
    print("| %d | %d (%d) | %d | %d | %d | %.3f s / %.3f s |" %
          (len(rows), len(ready_times), hits, len(lost_seen), succeeded, identical,
           statistics.mean(ready_times), max(ready_times)))
    print("compared byte for byte: %s; as JSON: summary.json without %s and wall_time, "
          "control.log without wall_time" % (", ".join(COMPARED), ", ".join(WALL_CLOCK_KEYS)))
    ok = not lost_seen and succeeded == len(rows) and identical == len(rows)
    if args.keep or not ok:
        print("scratch directory kept: " + scratch)
    else:
        shutil.rmtree(scratch, ignore_errors=True)
    print("PASS" if ok else "FAIL (seed %d)" % seed)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
