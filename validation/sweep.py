#!/usr/bin/env python3
"""Runs the paper's sweep of plane-shear states with `shearcell simulate` (da Cruz et al. 2005,
Secs. V-IX): mu = 0.4, e = 0.1, kappa = 1e4 over I_g from 0.005 to 0.3, plus mu = 0 and e = 0.9
at a few I_g. Each point runs until it has been steady over `steady_strain` (or reaches the
strain limit), or, with target errors, until the steady part gives each listed bulk value to
its target (run.target_error), in parallel on the machine's cores. Writes OUT/<point>/ (the runner's files) and
OUT/results.json, which validation/analyze.py turns into docs/validation.md and figures.

  validation/sweep.py [--quick] [--jobs N] [--out DIR] [--cli PATH]

The full sweep: 17 main points in the standard cell (1000 grains, L = 40 d, H ~ 26 d), except
below I_g = 0.08 (a measured I below about 0.06), where that cell reads mu* low by up to 0.018
(docs/finite-size.md) and a cell of 4400 grains (H ~ 110 d) runs instead. Three checks: the
standard cell at I_g = 0.04 (where the main series is tall) and the tall cell at I_g = 0.1
(where it is standard), each showing the size bias on its side of the boundary, and a halved
time step at I_g = 0.1.
--quick: 400 grains, L = 20 d (H ~ 21 d), target errors twice the full sweep's, cap strain 14,
11 points.
Standard library only."""
import argparse
import concurrent.futures
import json
import os
import sys
import time

import runs

# The target errors: mu* to +-0.005 and nu to +-0.002 (the full sweep), twice those (quick);
# a point stops at its target or at max_strain, whichever comes first.
# Main points with I_g below "tall"["below"] run in a cell of "tall"["grains"] grains: at
# L = 40 d, mu*(H) = mu*_inf - c / H with c = 0.53 at I ~ 0.007 puts a cell of H ~ 110 d within
# 0.005 of the limit, the standard cell 0.018 low; from I ~ 0.075 on (I_g = 0.1) the standard
# cell is within 0.0035 of taller ones (docs/finite-size.md, "At the same measured I").
FULL = {
    "grains": 1000, "length": 40, "max_strain": 40,
    "tall": {"below": 0.08, "grains": 4400},
    "target_error": {"friction": 0.005, "solid_fraction": 0.002},
    "series": [
        {"friction": 0.4, "restitution": 0.1,
         "inertial_numbers": [0.005, 0.01, 0.02, 0.04, 0.07, 0.1, 0.15, 0.2, 0.3]},
        {"friction": 0.0, "restitution": 0.1, "inertial_numbers": [0.01, 0.05, 0.1, 0.2]},
        {"friction": 0.4, "restitution": 0.9, "inertial_numbers": [0.01, 0.05, 0.1, 0.2]},
        # Checks of the main series, either side of the tall cell's boundary (the standard
        # cell where the main series is tall, the tall one where it is standard), and a halved
        # time step.
        {"friction": 0.4, "restitution": 0.1, "inertial_numbers": [0.04], "grains": 1000,
         "check": True},
        {"friction": 0.4, "restitution": 0.1, "inertial_numbers": [0.1], "grains": 4400,
         "check": True},
        {"friction": 0.4, "restitution": 0.1, "inertial_numbers": [0.1], "time_step": 0.005,
         "check": True},
    ],
}
QUICK = {
    "grains": 400, "length": 20, "max_strain": 14,
    "target_error": {"friction": 0.01, "solid_fraction": 0.004},
    "series": [
        {"friction": 0.4, "restitution": 0.1,
         "inertial_numbers": [0.01, 0.02, 0.04, 0.07, 0.1, 0.2, 0.3]},
        {"friction": 0.0, "restitution": 0.1, "inertial_numbers": [0.02, 0.1]},
        {"friction": 0.4, "restitution": 0.9, "inertial_numbers": [0.02, 0.1]},
    ],
}


def main_grains(plan, inertial_number):
    """The main series' cell at I_g: the plan's, or the tall one below its boundary."""
    tall = plan.get("tall")
    return tall["grains"] if tall and inertial_number < tall["below"] else plan["grains"]


def scene(plan, series, inertial_number, seed):
    """One point. A series may override the plan's grains, length and time_step (dt/tau_c);
    points whose cell or step differs from the plan's defaults say so in their name."""
    friction, restitution = series["friction"], series["restitution"]
    grains = series.get("grains", main_grains(plan, inertial_number))
    length = series.get("length", plan["length"])
    time_step = series.get("time_step", 0.01)
    name = f"mu{friction:g}_e{restitution:g}_I{inertial_number:g}"
    if grains != plan["grains"] or grains != main_grains(plan, inertial_number):
        name += f"_n{grains}"
    if length != plan["length"]:
        name += f"_L{length:g}"
    if time_step != 0.01:
        name += f"_dt{time_step:g}"
    return {
        "schema": "shearcell/scene/v1",
        "name": name,
        "seed": seed,
        "grains": {"count": grains, "polydispersity": 0.2},
        "cell": {"length": length},
        "material": {"friction": friction, "restitution": restitution, "kappa": 1e4},
        "control": {"pressure": 1, "inertial_number": inertial_number},
        "preparation": {"kind": "loose"},
        "numerics": {"integrator": "gear3", "time_step": time_step},
        "run": {"shear_strain": plan["max_strain"], "target_error": plan["target_error"],
                "sample_every_strain": 0.05},
    }


def run_point(cli, out, point):
    started = time.time()
    directory, summary, log = runs.simulate(cli, out, point, ok_codes=(0, 5))
    if summary is None:
        return point["name"], None, log
    angular = None
    angular_path = os.path.join(directory, "angular.csv")
    if os.path.exists(angular_path):
        with open(angular_path) as f:
            rows = [line.strip().split(",") for line in f][1:]
        angular = {"phi": [float(r[0]) for r in rows], "rho": [float(r[1]) for r in rows],
                   "zeta_n": [float(r[2]) for r in rows], "zeta_t": [float(r[3]) for r in rows]}
    return point["name"], {"scene": point, "summary": summary, "angular": angular,
                           "elapsed_seconds": time.time() - started}, log


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="reduced sweep (minutes)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default=None)
    parser.add_argument("--cli", default="build/client/shearcell")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    plan = QUICK if args.quick else FULL
    out = args.out or ("validation/out/quick" if args.quick else "validation/out/full")
    os.makedirs(out, exist_ok=True)
    if not os.access(args.cli, os.X_OK):
        sys.exit(f"error: {args.cli} is not an executable; build first (make build)")
    points, role = [], {}
    for s in plan["series"]:
        for i in s["inertial_numbers"]:
            points.append(scene(plan, s, i, args.seed))
            role[points[-1]["name"]] = "check" if s.get("check") else "main"
    # Costly points (many grains, small I) first, so the pool stays busy to the end.
    points.sort(key=lambda p: -p["grains"]["count"] / p["control"]["inertial_number"]
                / p["numerics"]["time_step"])
    results, failures = {}, []
    started = time.time()
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_point, args.cli, out, p) for p in points]
        for future in concurrent.futures.as_completed(futures):
            name, result, log = future.result()
            if result is None:
                failures.append(name)
                print(f"FAILED {name}:\n{log}", file=sys.stderr)
                continue
            result["role"] = role[name]
            results[name] = result
            s = result["summary"]
            bulk = (s["observables"].get("bulk") or {})
            print(f"{name:>22}: {s['steady_state']['verdict']:>9} strain {s['shear_strain']:6.2f}"
                  f"  {s['stop_reason']:>12}"
                  f"  I = {bulk.get('inertial_number', {}).get('value', float('nan')):.4f}"
                  f"  mu* = {bulk.get('friction', {}).get('value', float('nan')):.4f}"
                  f"  nu = {bulk.get('solid_fraction', {}).get('value', float('nan')):.4f}"
                  f"  {s['cpu_seconds']:.0f} s CPU", flush=True)
    document = {"plan": "quick" if args.quick else "full", "settings": plan,
                "wall_seconds": time.time() - started, "points": results, "failed": failures}
    with open(os.path.join(out, "results.json"), "w") as f:
        json.dump(document, f, indent=1)
    print(f"wrote {out}/results.json ({len(results)} points, {len(failures)} failed, "
          f"{document['wall_seconds']:.0f} s)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
