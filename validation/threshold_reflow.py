#!/usr/bin/env python3
"""The flow threshold of a packing that has flowed and jammed (docs/threshold.md, "After a
flow"): on one run of the daemon, the small cell of validation/threshold.py (300 grains,
mu = 0.4, e = 0.1) first flows at S/P = 0.55 and is ramped down until it jams (mu_stop), as
threshold.py's down-ramps that held their high S/P (its "_hi" retry); once jammed, a live
control change (PATCH control.protocol, what `shearcell set --protocol` sends) ramps S/P up
again at the same rate (mu_start of the second ramp). threshold.py's up-ramps start from the
dense preparation instead; this is the same measurement after a flow.

  /usr/bin/python3 validation/threshold_reflow.py [--rate 1e-4] [--seeds 1,2,3]
      [--daemon build/server/shearcelld] [--jobs 2]

The daemon runs on free loopback ports with a scratch data root; the script drives it with
the Python client (client/python). Prints one line per seed and the seed mean ± its standard
error. Needs numpy (threshold.py, whose scenes it runs)."""
import argparse
import os
import statistics
import sys
import tempfile
import time

import runs
import threshold

# The daemon's Python client (client/python), as a user would script this.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "client", "python"))
from shearcell_client import Client  # noqa: E402

MATERIAL = (0.4, 0.1)
CELL = "small"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=1e-4, help="d(S/P)/dt of both ramps")
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--daemon", default="build/server/shearcelld")
    parser.add_argument("--jobs", type=int, default=max(1, os.cpu_count() or 2))
    args = parser.parse_args()
    if not os.access(args.daemon, os.X_OK):
        sys.exit(f"error: {args.daemon} is not an executable; build first (make tools)")
    (up_from, up_to), _ = threshold.RAMPS[MATERIAL[0]]
    start = time.time()
    daemon = runs.Daemon(args.daemon, tempfile.mkdtemp(prefix="shearcell-reflow-"),
                         ["--workers", str(args.jobs)])
    daemon.start()
    client = Client(daemon.url(""))
    pending = {}
    for seed in [int(s) for s in args.seeds.split(",")]:
        scene = threshold.ramp_scene(MATERIAL, CELL, "down", args.rate, seed, retry=True)
        scene.pop("study")
        scene["name"] = f"reflow_{threshold.material_tag(MATERIAL)}_{CELL}_r{args.rate:g}_s{seed}"
        jammed_by = scene["run"]["max_time"]  # the down-ramp's end, and AFTER past it
        scene["run"]["max_time"] = (jammed_by + threshold.HOLD_UP + (up_to - up_from) / args.rate
                                    + threshold.AFTER)
        run = client.submit(scene)
        pending[run["metadata"]["id"]] = {"seed": seed, "switch": jammed_by, "down": None}
    results = []
    while pending:
        for run_id, p in list(pending.items()):
            status = client.get(run_id)["status"]
            statistics_ = status.get("statistics") or {}
            if p["down"] is None and statistics_.get("shear_time", 0) >= p["switch"]:
                p["down"] = statistics_["protocol"]
                p["condition"] = statistics_["flow"]["condition"]
                client.set(run_id, protocol={"kind": "ramp", "from": up_from, "to": up_to,
                                             "rate": args.rate, "hold": threshold.HOLD_UP})
            if status["state"] in ("SUCCEEDED", "FAILED", "CANCELLED"):
                if status["state"] != "SUCCEEDED":
                    sys.exit(f"error: {run_id} {status['state']}: {status.get('error', '')}")
                up = status["statistics"]["protocol"]
                results.append((p["seed"], p["down"]["mu_stop"], p["condition"], up["mu_start"],
                                up["resolution"]))
                del pending[run_id]
        time.sleep(1)
    daemon.terminate()
    print(f"mu = {MATERIAL[0]:g}, e = {MATERIAL[1]:g}, {threshold.CELLS[CELL][0]} grains; "
          f"ramps at {args.rate:g} per sqrt(m/P); {runs.cpu_model()}, "
          f"{time.time() - start:.0f} s wall\n")
    print("| seed | mu_stop of the down-ramp from 0.55 | at the switch | mu_start of the "
          f"up-ramp from {up_from:g} after it |\n|---|---|---|---|")
    for seed, stop, condition, start_, _ in sorted(results):
        print(f"| {seed} | {stop if stop is None else f'{stop:.4f}'} | {condition} | "
              f"{start_ if start_ is None else f'{start_:.4f}'} |")

    def mean_error(values):
        values = [v for v in values if v is not None]
        if len(values) < 2:
            return "-"
        return (f"{statistics.mean(values):.4f} ± "
                f"{statistics.stdev(values) / len(values) ** 0.5:.4f} ({len(values)} seeds)")
    print(f"\nmu_stop {mean_error([r[1] for r in results])}; "
          f"mu_start after the flow {mean_error([r[3] for r in results])}; "
          f"resolution ± {results[0][4]:.2g}")


if __name__ == "__main__":
    main()
