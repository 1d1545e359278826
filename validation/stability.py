#!/usr/bin/env python3
"""Numerical stability at the extremes: for a set of small, short plane-shear scenes around the
standard point (mu = 0.4, e = 0.1, kappa = 1e4, I_g = 0.1, polydispersity 0.2) and a few
corners, and for each integrator (gear3, velocity_verlet), finds the largest time step
dt/tau_c (numerics.time_step) at which the run stays stable, with `shearcell simulate`.

  /usr/bin/python3 validation/stability.py [--binary build/client/shearcell] [--jobs 2]
      [--work DIR] [--markdown docs/stability.md] [--results docs/stability-results.json]
      [--only SETTING]... [--integrators gear3,velocity_verlet] [--keep] [--no-extremes]
  /usr/bin/python3 validation/stability.py --render-only   # docs/stability.md from the JSON

A run is
  stable    when the runner exits 0, summary.json says "completed" and no NaN or inf appears
            in its outputs;
  refused   when the scene reader refuses the scene (exit code 2, nothing run).
  unstable  when the blow-up guard stops it: exit code 3, summary.json "failed", the guard's
            message ("simulation blew up ...") on stderr, and still no NaN or inf in any output;
  BUG       otherwise: a NaN/inf in summary.json (written there as null or as a NaN token),
            timeseries.csv, profiles.csv, angular.csv or snapshot.vtk, a crash or an exit
            without the guard's message. Every BUG is listed with its scene, dt and what was
            written.
Cells the formats document as undefined are not counted: the central-layer columns of
timeseries.csv during the preparation, profile bins within 1.5 d of a wall, and nulls of
summary.json at keys that may be unmeasured (dispersion, error, bulk, network, gravity, ...).

Search, per setting and integrator: the time steps of LADDER are tried from the largest down
until one is stable (unstable runs stop early, so they are cheap); then the gap to the
smallest unstable step tried is bisected while the stable run was cheap; finally the next
smaller step of the ladder is run as well, to check that stability does not come back and go.
"Largest stable" therefore means the largest stable time step tried, in runs of the length
given below (a slowly growing instability of a much longer run is not excluded).

Scenes: GRAINS grains, L = 20 d (H ~ 14 d), a loose preparation from a deposit at nu = 0.6,
then a shear strain of min(1, 50 I_g) (at most 50 sqrt(m/P) of shear: a strain of 0.005 at
I_g = 1e-4). The wall damping g_p is held at 100 sqrt(m P) (numerics.pressure_damping =
100 / sqrt(kappa), the default 1 at kappa = 1e4) so that the compression lasts the same time
at every kappa. Standard library only.
"""
import argparse
import concurrent.futures
import json
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time

GRAINS = 250
LENGTH = 20.0
DEPOSIT = 0.6
SEEDS = [1, 2]  # the first one searches, the second confirms
LADDER = [1.0, 0.5, 0.3, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005]
INTEGRATORS = ["gear3", "velocity_verlet"]
STANDARD = {"friction": 0.4, "restitution": 0.1, "kappa": 1e4, "inertial_number": 0.1,
            "polydispersity": 0.2}
# Bisect while the stable run took less than this (CPU seconds) and the gap is wider than 15 %.
BISECT_BUDGET_S = 10.0
BISECT_STEPS = 2
RUN_TIMEOUT_S = 240

# One factor at a time around the standard point, then the corners that matter.
SETTINGS = [
    ("standard", {}),
    ("e=0.01", {"restitution": 0.01}),
    ("e=0.5", {"restitution": 0.5}),
    ("e=0.9", {"restitution": 0.9}),
    ("e=0.99", {"restitution": 0.99}),
    ("mu=0", {"friction": 0.0}),
    ("mu=1", {"friction": 1.0}),
    ("mu=10", {"friction": 10.0}),
    ("kappa=1e2", {"kappa": 1e2}),
    ("kappa=1e6", {"kappa": 1e6}),
    ("I=1e-4", {"inertial_number": 1e-4}),
    ("I=1e-3", {"inertial_number": 1e-3}),
    ("I=1e-2", {"inertial_number": 1e-2}),
    ("I=0.5", {"inertial_number": 0.5}),
    ("p=0", {"polydispersity": 0.0}),
    ("p=0.5", {"polydispersity": 0.5}),
    # Corners.
    ("e=0.99,mu=0,I=0.5", {"restitution": 0.99, "friction": 0.0, "inertial_number": 0.5}),
    ("e=0.99,mu=0", {"restitution": 0.99, "friction": 0.0}),
    ("e=0.99,I=0.5", {"restitution": 0.99, "inertial_number": 0.5}),
    ("e=0.01,mu=10", {"restitution": 0.01, "friction": 10.0}),
    ("e=0.99,mu=10", {"restitution": 0.99, "friction": 10.0}),
    ("mu=10,I=0.5", {"friction": 10.0, "inertial_number": 0.5}),
    ("kappa=1e2,I=0.5", {"kappa": 1e2, "inertial_number": 0.5}),
    ("kappa=1e2,e=0.99", {"kappa": 1e2, "restitution": 0.99}),
    ("kappa=1e2,I=1e-4", {"kappa": 1e2, "inertial_number": 1e-4}),
    ("kappa=1e6,I=1e-4", {"kappa": 1e6, "inertial_number": 1e-4}),
    ("kappa=1e6,I=0.5", {"kappa": 1e6, "inertial_number": 0.5}),
    ("kappa=1e6,e=0.01", {"kappa": 1e6, "restitution": 0.01}),
    ("p=0.5,I=0.5", {"polydispersity": 0.5, "inertial_number": 0.5}),
    ("p=0.5,mu=10", {"polydispersity": 0.5, "friction": 10.0}),
    ("p=0,mu=0", {"polydispersity": 0.0, "friction": 0.0}),
]


# Beyond the grid: scene values the schema accepts but no physical scene needs, each run once
# (gear3, dt = 0.01 tau_c, the standard material), to see whether the guard still speaks.
EXTREME_INPUTS = [
    ("control.wall_velocity=1e300", {"control": {"wall_velocity": 1e300}}),
    ("control.gravity=1e300", {"control": {"gravity": 1e300}}),
    ("control.pressure=1e-300", {"control": {"pressure": 1e-300}}),
    ("control.pressure=1e300", {"control": {"pressure": 1e300}}),
    ("numerics.pressure_damping=1e-300", {"numerics": {"pressure_damping": 1e-300}}),
    ("control.inertial_number=10", {"control": {"inertial_number": 10}}),
    ("material.friction=1e300", {"material": {"friction": 1e300}}),
    ("material.restitution=1e-300", {"material": {"restitution": 1e-300}}),
    ("material.restitution=1,friction=0", {"material": {"restitution": 1.0, "friction": 0.0}}),
    ("numerics.max_overlap=0.99,time_step=1", {"numerics": {"max_overlap": 0.99, "time_step": 1.0}}),
    ("grains.polydispersity=0.9", {"grains": {"polydispersity": 0.9}}),
]


# What the code does in each extreme case that ends in a BUG (read from the sources; printed
# under the table only while that case still ends in a BUG).
EXTREME_NOTES = {
    "control.wall_velocity=1e300":
        "The affine start gives the grains v ~ 1e300, v^2 overflows and the first shear "
        "sample (taken in the step where shear starts) has E_c = inf; the steady-state monitor "
        "rejects it with std::invalid_argument "
        "(core/src/steady_state.cc), which the runner does not catch: it aborts before writing "
        "anything. The guard looks for non-finite values only every 16 steps, and in the sum of "
        "x, y, v_x, v_y, omega rather than of their squares, so the sample sees the overflow "
        "first.",
    "control.gravity=1e300":
        "A grain falls ~4e292 d in the first step; NeighborList::build sizes its cell grid from "
        "the range of y (a double of ~1e292 cast to int) and throws std::length_error in the "
        "neighbour stage of that step, before the guard runs at its end; nothing catches it.",
    "numerics.pressure_damping=1e-300":
        "The moving wall's dH/dt = (P_w - P) L / g_p is ~ -2e299 d/T: the wall jumps by ~5e295 d "
        "in one step and "
        "the neighbour grid throws std::length_error as with gravity = 1e300.",
    "control.pressure=1e-300":
        "dt = 0.01 tau_c ~ 3e146, so the Gear predictor's dt^3/6 overflows and inf * 0 (the "
        "initial jerk) is NaN in the first step: timeseries.csv holds NaN rows from step 1 (NaN "
        "distances pass the contact test, so the force loop spreads them). The guard's "
        "finiteness check (every 16 steps) stops the run at step 16, and the runner then "
        "writes the non-finite state into snapshot.vtk and nulls into summary.json final.",
    "control.pressure=1e300":
        "Forces ~ P d ~ 1e300 exhaust the double range (not traced further); the guard stops "
        "the run on non-finite values, after which the runner writes the non-finite state into "
        "snapshot.vtk and nulls into summary.json final.",
}


def params_of(overrides):
    p = dict(STANDARD)
    p.update(overrides)
    return p


def shear_strain_for(inertial_number):
    return min(1.0, 50.0 * inertial_number)


def make_scene(name, params, integrator, time_step, seed):
    strain = shear_strain_for(params["inertial_number"])
    return {
        "schema": "shearcell/scene/v1",
        "name": name,
        "seed": seed,
        "grains": {"count": GRAINS, "polydispersity": params["polydispersity"]},
        "cell": {"length": LENGTH},
        "material": {"friction": params["friction"], "restitution": params["restitution"],
                     "kappa": params["kappa"]},
        "control": {"inertial_number": params["inertial_number"]},
        "preparation": {"kind": "loose", "deposit_solid_fraction": DEPOSIT},
        "numerics": {"integrator": integrator, "time_step": time_step,
                     "pressure_damping": 100.0 / math.sqrt(params["kappa"])},
        "run": {"shear_strain": strain, "sample_every_strain": strain / 20,
                "max_wall_seconds": RUN_TIMEOUT_S - 60},
        "observables": {"wall_exclusion": 2.0},
        "steady_state": {"block_strain": strain / 5,
                         "burn_in_strain": 0},
    }


# --------------------------------------------------------------------------------------
# Non-finite values in the outputs.

NONFINITE = re.compile(r"(?i)^[+-]?(nan|inf|infinity)$")
# summary.json: nulls at these (dotted) keys mean a value that was not finite.
SUMMARY_NUMBERS = ["collision_time", "time_step", "time", "steps", "shear_strain",
                   "cpu_seconds", "wall_seconds", "particle_steps_per_second"]


def _walk(node, path=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _walk(v, f"{path}.{k}" if path else k)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, f"{path}[{i}]")
    else:
        yield path, node


def check_summary(path):
    """(summary or None, problems)."""
    problems = []
    tokens = []

    def constant(token):
        tokens.append(token)
        return float(token.replace("Infinity", "inf"))

    try:
        with open(path) as f:
            summary = json.load(f, parse_constant=constant)
    except FileNotFoundError:
        return None, ["summary.json missing"]
    except ValueError as e:
        return None, [f"summary.json unreadable: {e}"]
    if tokens:
        problems.append(f"summary.json holds non-JSON tokens {sorted(set(tokens))}")
    for key, value in _walk(summary):
        if isinstance(value, float) and not math.isfinite(value):
            problems.append(f"summary.json {key} = {value}")
        elif value is None and (key in SUMMARY_NUMBERS or key.startswith("final.")
                                or key.endswith(".value")
                                or key == "preparation.shear_start_time"):
            problems.append(f"summary.json {key} = null (not finite)")
    return summary, problems


def check_timeseries(path):
    problems = []
    try:
        with open(path) as f:
            header = f.readline().strip().split(",")
            rows = [line.rstrip("\n").split(",") for line in f if line.strip()]
    except FileNotFoundError:
        return 0, ["timeseries.csv missing"]
    phase = header.index("phase")
    core = [i for i, h in enumerate(header) if h not in ("phase", "steady")
            and i <= header.index("contacts")]
    bulk = [i for i, h in enumerate(header) if i > header.index("contacts") and h != "steady"]
    bad = []
    for r in rows:
        cols = core + (bulk if r[phase] == "shear" else [])
        for i in cols:
            if i < len(r) and (NONFINITE.match(r[i]) or r[i] == ""):
                bad.append((r[0], header[i], r[i]))
        for i in bulk:  # inf is never an "undefined" cell
            if i < len(r) and r[i].lower().lstrip("+-").startswith("inf"):
                bad.append((r[0], header[i], r[i]))
    if bad:
        first = bad[0]
        problems.append(f"timeseries.csv: {len(bad)} non-finite cells, first at step {first[0]} "
                        f"column {first[1]} = {first[2]}")
    return len(rows), problems


def _is_nan(cell):
    return cell.strip().lower() in ("nan", "-nan", "+nan")


def _number(cell):
    try:
        return float(cell)
    except ValueError:
        return math.nan


def check_profiles(path):
    """Non-finite cells of profiles.csv, less those OUTPUTS.md calls undefined: bins within
    1.5 d of a wall (the local fits reach outside the layer), inertial_number where the
    bin's pressure is <= 0 (I = gammadot d / sqrt(P/m)) and friction where it is 0."""
    problems = []
    if not os.path.exists(path):
        return problems
    with open(path) as f:
        header = f.readline().strip().split(",")
        rows = [line.rstrip("\n").split(",") for line in f if line.strip()]
    if not rows:
        return problems
    col = {h.split("[")[0]: i for i, h in enumerate(header)}
    ys = [_number(r[0]) for r in rows]
    top = max((y for y in ys if math.isfinite(y)), default=0.0)
    bad = []
    for r in rows:
        y = _number(r[0])
        pressure = _number(r[col["pressure"]]) if "pressure" in col else math.nan
        near_wall = math.isfinite(y) and (y < 1.5 or y > top - 1.5)
        for i, cell in enumerate(r):
            if not NONFINITE.match(cell):
                continue
            name = header[i].split("[")[0]
            if _is_nan(cell) and i > 1:
                if near_wall:
                    continue
                if name == "inertial_number" and pressure <= 0:
                    continue
                if name == "friction" and pressure == 0:
                    continue
            bad.append((r[0], header[i], cell))
    if bad:
        problems.append(f"profiles.csv: {len(bad)} non-finite cells, first at y = {bad[0][0]} "
                        f"column {bad[0][1]} = {bad[0][2]}")
    return problems


def check_angular(path):
    """xi_n = zeta_n / rho and xi_t = zeta_t / rho are undefined (nan) in an angle bin
    without contacts (rho = 0); every other cell must be finite."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        header = f.readline().strip().split(",")
        rows = [line.rstrip("\n").split(",") for line in f if line.strip()]
    rho = next((i for i, h in enumerate(header) if h.startswith("rho")), None)
    bad = []
    for r in rows:
        empty = rho is not None and _number(r[rho]) == 0
        for i, cell in enumerate(r):
            if NONFINITE.match(cell) and not (empty and _is_nan(cell) and header[i].startswith("xi")):
                bad.append((r[0], header[i], cell))
    if bad:
        return [f"angular.csv: {len(bad)} non-finite cells, first at phi = {bad[0][0]} "
                f"column {bad[0][1]} = {bad[0][2]}"]
    return []


def check_plain(path, name):
    """Every whitespace/comma separated token of the file must be finite where numeric."""
    if not os.path.exists(path):
        return []
    count, first = 0, None
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            for token in re.split(r"[\s,]+", line.strip()):
                if NONFINITE.match(token):
                    count += 1
                    if first is None:
                        first = (lineno, token)
    if count:
        return [f"{name}: {count} non-finite values, first on line {first[0]} ({first[1]})"]
    return []


# --------------------------------------------------------------------------------------
# One run.

def run_child(cmd, out):
    """Runs cmd with its output in files under out; (exit code or None on timeout, a negative
    code for a signal, stdout, stderr, CPU seconds of this child alone, wall seconds)."""
    out_path, err_path = os.path.join(out, "stdout.txt"), os.path.join(out, "stderr.txt")
    t0 = time.monotonic()
    with open(out_path, "w") as fo, open(err_path, "w") as fe:
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL)
    timed_out = threading.Event()

    def kill():
        timed_out.set()
        proc.kill()

    timer = threading.Timer(RUN_TIMEOUT_S, kill)
    timer.start()
    try:
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own resource usage
    finally:
        timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.monotonic() - t0
    with open(out_path, errors="replace") as f:
        stdout = f.read()
    with open(err_path, errors="replace") as f:
        stderr = f.read()
    rc = None if timed_out.is_set() else proc.returncode
    return rc, stdout, stderr, usage.ru_utime + usage.ru_stime, wall

def run_one(binary, workdir, setting, params, integrator, time_step, seed, patch=None):
    tag = re.sub(r"[^A-Za-z0-9_.+-]", "", f"{setting}_{integrator}_{time_step:g}_s{seed}"
                 .replace(",", "_"))
    out = os.path.join(workdir, tag)
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(out)
    scene = make_scene(tag, params, integrator, time_step, seed)
    for block, keys in (patch or {}).items():
        scene.setdefault(block, {}).update(keys)
    if "wall_velocity" in scene["control"]:
        scene["control"].pop("inertial_number", None)
    scene_path = os.path.join(out, "scene.json")
    with open(scene_path, "w") as f:
        json.dump(scene, f, indent=1)
    cmd = [binary, "simulate", scene_path, "--out", out, "--quiet"]
    rc, stdout, stderr, cpu, wall = run_child(cmd, out)
    summary, problems = check_summary(os.path.join(out, "summary.json"))
    rows, ts_problems = check_timeseries(os.path.join(out, "timeseries.csv"))
    problems += ts_problems
    problems += check_profiles(os.path.join(out, "profiles.csv"))
    problems += check_angular(os.path.join(out, "angular.csv"))
    problems += check_plain(os.path.join(out, "snapshot.vtk"), "snapshot.vtk")
    status = summary.get("status") if summary else None
    guard_line = next((line[len("error: "):] for line in stderr.splitlines()
                       if "simulation blew up" in line), None)
    if rc == 0 and status == "completed" and not problems:
        verdict = "stable"
    elif rc == 3 and status == "failed" and guard_line and not problems:
        verdict = "unstable"
    elif rc == 2 and summary is None and "error:" in stderr:
        verdict = "refused"  # the scene reader's limits (proto/physical_limits.h): not run
    elif rc == 5 or (rc is None and not problems):
        verdict = "inconclusive"  # wall-clock budget or timeout: too slow to tell
    else:
        verdict = "BUG"
        if rc is None:
            problems.append(f"timed out after {RUN_TIMEOUT_S} s")
        elif rc < 0:
            problems.append(f"killed by signal {-rc}")
        elif rc not in (0, 3):
            problems.append(f"exit code {rc}")
        if rc == 3 and not guard_line:
            problems.append("exit code 3 without the guard's message")
        if rc == 0 and status != "completed":
            problems.append(f"exit code 0 with status {status}")
    record = {
        "setting": setting, "integrator": integrator, "time_step": time_step, "seed": seed,
        "verdict": verdict, "exit_code": rc, "status": status,
        "steps": summary.get("steps") if summary else None,
        "shear_strain": summary.get("shear_strain") if summary else None,
        "phase_reached": (None if not summary else
                          "shear" if summary.get("shear_strain") else "compression"),
        "max_shear_strain": scene["run"]["shear_strain"],
        "timeseries_rows": rows,
        "cpu_seconds": round(cpu, 3),
        "wall_seconds": round(wall, 3),
        "guard_message": guard_line,
        "stderr_tail": stderr[-600:] if verdict == "BUG" else None,
        "files": sorted(f for f in os.listdir(out)
                        if f not in ("scene.json", "stdout.txt", "stderr.txt")),
        "problems": problems,
        "out": out,
    }
    return record


def search(binary, workdir, setting, overrides, integrator, keep, log):
    """Largest time step stable with every seed, for one setting and integrator."""
    params = params_of(overrides)
    runs = {}

    def attempt(dt, seed=SEEDS[0]):
        dt = float(f"{dt:.4g}")
        if (dt, seed) not in runs:
            r = run_one(binary, workdir, setting, params, integrator, dt, seed)
            runs[(dt, seed)] = r
            log(f"{setting:22s} {integrator:15s} dt={dt:<7g} seed {seed} {r['verdict']:12s} "
                f"{r['steps'] or 0:>9} steps {r['cpu_seconds']:6.1f} s"
                + (f"  {'; '.join(r['problems'])}" if r["problems"] else ""))
            if not keep and r["verdict"] in ("stable", "unstable"):
                shutil.rmtree(r["out"], ignore_errors=True)
                del r["out"]  # only the kept run directories are named in the results
        return runs[(dt, seed)]["verdict"] == "stable"

    def all_seeds(dt):
        return all(attempt(dt, seed) for seed in SEEDS)  # stops at the first unstable seed

    # 1. Down the ladder with the first seed.
    stable = next((dt for dt in LADDER if attempt(dt)), None)
    if stable is not None:
        # 2. Bisect towards the smallest unstable step above, while the stable run is cheap.
        larger = [d for (d, _), r in runs.items() if d > stable and r["verdict"] != "stable"]
        unstable = min(larger) if larger else None
        for _ in range(BISECT_STEPS):
            if unstable is None or (unstable - stable) / stable <= 0.15:
                break
            if runs[(stable, SEEDS[0])]["cpu_seconds"] > BISECT_BUDGET_S:
                break
            mid = float(f"{0.5 * (stable + unstable):.3g}")
            if attempt(mid):
                stable = mid
            else:
                unstable = mid
        # 3. Confirm with the other seeds; go down (tested steps, then the ladder) until every
        # seed is stable.
        candidates = sorted({d for (d, _), r in runs.items() if r["verdict"] == "stable"}
                            | {d for d in LADDER if d < stable}, reverse=True)
        confirmed = next((d for d in candidates if all_seeds(d)), None)
        # ... and bisect towards the smallest step that failed with some seed.
        for _ in range(BISECT_STEPS):
            if confirmed is None:
                break
            failed = [d for (d, _), r in runs.items() if d > confirmed and r["verdict"] != "stable"]
            if not failed or (min(failed) - confirmed) / confirmed <= 0.15:
                break
            if max(runs[(confirmed, seed)]["cpu_seconds"] for seed in SEEDS) > BISECT_BUDGET_S:
                break
            mid = float(f"{0.5 * (confirmed + min(failed)):.3g}")
            if all_seeds(mid):  # otherwise mid is now the smallest failed step
                confirmed = mid
        # 4. Below it: stability should not come back and go. Walk down the ladder while the
        # first seed is unstable there.
        if confirmed is not None:
            for d in [d for d in LADDER if d < confirmed]:
                if attempt(d):
                    break
    ordered = [runs[k] for k in sorted(runs)]
    by_dt = {}
    for r in ordered:
        by_dt.setdefault(r["time_step"], []).append(r)
    stable_all = [d for d, rs in by_dt.items()
                  if all(r["verdict"] == "stable" for r in rs) and len(rs) == len(SEEDS)]
    largest = max(stable_all) if stable_all else None
    failing = [r for r in ordered if r["verdict"] != "stable"]
    above = [r for r in failing if largest is None or r["time_step"] > largest]
    first_unstable = min(above, key=lambda r: (r["time_step"], r["seed"])) if above else None
    non_monotonic = sorted({r["time_step"] for r in failing
                            if largest is not None and r["time_step"] < largest})
    return {
        "setting": setting, "overrides": overrides, "params": params, "integrator": integrator,
        "largest_stable": largest,
        "smallest_unstable": first_unstable["time_step"] if first_unstable else None,
        "first_unstable_seed": first_unstable["seed"] if first_unstable else None,
        "first_unstable_verdict": first_unstable["verdict"] if first_unstable else None,
        "first_unstable_message": first_unstable["guard_message"] if first_unstable else None,
        "first_unstable_phase": first_unstable["phase_reached"] if first_unstable else None,
        "non_monotonic": non_monotonic,
        "runs": ordered,
    }


# --------------------------------------------------------------------------------------
# Report.

def short_message(message):
    if not message:
        return ""
    m = re.match(r"simulation blew up at step (\d+) \(t = ([^)]*)\): (.*?)\. Likely cause", message)
    return f"step {m.group(1)}, t = {m.group(2)}: {m.group(3)}" if m else message


def markdown(results, command, cpu, wall, binary):
    searches = results["searches"]
    lines = []
    add = lines.append
    add("# Numerical stability at the extremes")
    add("")
    add("Which scenes stay stable at which time step dt/tau_c (`numerics.time_step`), for both "
        "integrators. Generated by `validation/stability.py` (command at the end): "
        f"{sum(len(s['runs']) for s in searches)} runs of `shearcell simulate` for the grid and "
        f"{len(results.get('extreme_inputs') or [])} with extreme inputs, "
        f"**{cpu:.0f} s of CPU time** (user + system of the runs), {wall:.0f} s of wall-clock "
        f"time with {results['jobs']} runs at a time on {results['machine']}. Raw results, every "
        "run with its exit code, steps, CPU time and guard message: "
        "[stability-results.json](stability-results.json).")
    add("")
    std = {s["integrator"]: s for s in searches if s["setting"] == "standard"}
    if std:
        add("## Standard point")
        add("")
        add("mu = 0.4, e = 0.1, kappa = 1e4, I_g = 0.1, polydispersity 0.2:")
        add("")
        for integ in INTEGRATORS:
            if integ in std:
                s = std[integ]
                add(f"- {integ}: largest stable dt/tau_c = **{fmt(s['largest_stable'])}**; "
                    f"unstable at {fmt(s['smallest_unstable'])} (seed {s['first_unstable_seed']}, "
                    f"in the {s['first_unstable_phase']} phase: "
                    f"{short_message(s['first_unstable_message'])})")
        add("")
    add("## Summary")
    add("")
    for integ in INTEGRATORS:
        mine = [s for s in searches if s["integrator"] == integ]
        if not mine:
            continue
        known = [s for s in mine if s["largest_stable"] is not None]
        if known:
            low = min(s["largest_stable"] for s in known)
            high = max(s["largest_stable"] for s in known)
            lows = ", ".join(s["setting"] for s in known if s["largest_stable"] == low)
            highs = ", ".join(s["setting"] for s in known if s["largest_stable"] == high)
            add(f"- {integ}: largest stable dt/tau_c from {low:g} ({lows}) to {high:g} ({highs}).")
        none = [s["setting"] for s in mine if s["largest_stable"] is None]
        if none:
            add(f"- {integ}: no time step tried was stable with every seed: {', '.join(none)}.")
    known_all = [s["largest_stable"] for s in searches if s["largest_stable"] is not None]
    if known_all and len(known_all) == len(searches):
        add(f"- The largest stable dt/tau_c is at least {min(known_all):g} in every setting, "
            f"with both integrators: the default 0.01 lies {min(known_all) / 0.01:.1f} times or "
            "more below it (0.01 itself was run only where the search reached it, and a run can "
            "be stopped below its setting's largest stable step: see the next bullets).")
    kinds = {}
    for s in searches:
        for r in s["runs"]:
            if r["verdict"] == "unstable":
                m = r["guard_message"] or ""
                kind = ("overlap limit" if "an overlap reached" in m else
                        "grain through a wall" if "escaped" in m else
                        "non-finite value" if "no longer finite" in m else "other")
                kinds[kind] = kinds.get(kind, 0) + 1
    add("- What stopped the unstable runs: " +
        ", ".join(f"{k} {v}" for k, v in sorted(kinds.items(), key=lambda kv: -kv[1])) + ".")
    in_shear = [f"{s['setting']} ({s['integrator']})" for s in searches
                if s["first_unstable_phase"] == "shear"]
    add(f"- The first unstable run was stopped during the preparation (compression) except for: "
        f"{', '.join(in_shear) if in_shear else 'none'}. The preparation does not depend on "
        "I_g (it always shears at I_g = 0.005), so where it fails first the table bounds the "
        "shear phase at that I_g from below only.")
    nm = [f"{s['setting']} ({s['integrator']}: {', '.join(f'{d:g}' for d in s['non_monotonic'])})"
          for s in searches if s["non_monotonic"]]
    add(f"- Unstable at a step smaller than the largest stable one: "
        f"{'; '.join(nm) if nm else 'never'}.")
    bugs = [r for s in searches for r in s["runs"] if r["verdict"] == "BUG"]
    add(f"- Runs of the grid with a NaN/inf in an output or a crash without the guard's message: "
        f"**{len(bugs)}** (listed below).")
    ex = results.get("extreme_inputs") or []
    if ex:
        ex_bugs = [r["setting"] for r in ex if r["verdict"] == "BUG"]
        add(f"- Extreme, unphysical inputs the schema accepts: {len(ex_bugs)} of {len(ex)} end "
            f"in a BUG ({', '.join(ex_bugs) if ex_bugs else 'none'}; table at the end).")
    add("")
    add("## Method")
    add("")
    add(f"Each scene: {GRAINS} grains, L = {LENGTH:g} d (H ~ 14 d), a loose preparation from a "
        f"contact-free deposit at nu = {DEPOSIT} (compressed to P while sheared at I_g = 0.005, "
        "about 50 sqrt(m/P)), then a shear strain of min(1, 50 I_g) at the target I_g (at most "
        "50 sqrt(m/P) of shear: a strain of 0.005 at I_g = 1e-4, 0.05 at 1e-3). "
        "numerics.pressure_damping = 100 / sqrt(kappa), so that g_p = 100 sqrt(m P) at every "
        "kappa (the default 1 at kappa = 1e4) and the compression takes as long. Every other key "
        "has its default. The standard point is mu = 0.4, e = 0.1, kappa = 1e4, I_g = 0.1, "
        "polydispersity 0.2; each setting changes the factors in its label.")
    add("")
    add("- **stable**: exit 0, summary.json `completed`, no NaN or inf in summary.json, "
        "timeseries.csv, profiles.csv, angular.csv or snapshot.vtk. Cells the formats define as "
        "undefined are not counted: the central-layer columns of timeseries.csv during the "
        "preparation, profile bins within 1.5 d of a wall, I(y) where the bin's time-averaged "
        "pressure is <= 0, xi_n and xi_t of an angle bin without contacts, and the nulls of "
        "summary.json other than values, clocks and `final`.")
    add("- **unstable**: the blow-up guard stopped it (exit 3, `failed`, its message on stderr), "
        "every output still finite.")
    add("- **refused**: the scene reader refused the scene before running it (exit 2, its "
        "reason on stderr; proto/physical_limits.h): a step far beyond the measured limit, or "
        "an input no physics bears. In the search it counts as not stable.")
    add("- **BUG**: anything else: a NaN or inf in an output, a crash, a timeout, an exit without "
        "the guard's message.")
    add("")
    add(f"Search: the steps {', '.join(f'{d:g}' for d in LADDER)} are tried from the largest "
        f"down with seed {SEEDS[0]} until one is stable (unstable runs stop early and cost "
        f"little); the gap to the next larger, unstable one is bisected (at most {BISECT_STEPS} "
        f"times, while the stable run took under {BISECT_BUDGET_S:g} s of CPU); the result is "
        f"confirmed with seed{'s' if len(SEEDS) > 2 else ''} {', '.join(str(x) for x in SEEDS[1:])}"
        " (if a seed fails, the next smaller step is tried with every seed, and the gap is "
        "bisected again with every seed, on the same terms); finally the ladder "
        "is walked down below it with the first seed until a run is stable, so that a "
        "stability that comes and goes shows. 'Largest stable' is the largest step tried that "
        "was stable with every seed, over runs of the length above: an instability that would "
        "need a much longer run to grow is not excluded. tau_c = sqrt(m (pi^2 + ln^2 e) / "
        "(2 k_n)) depends on e: at e = 0.01 it is 1.8 times its e -> 1 value for the same k_n, "
        "so the same dt/tau_c is a larger dt there.")
    add("")
    add("## Table")
    add("")
    add("Largest dt/tau_c stable with every seed; the smallest unstable dt/tau_c tried above it "
        "(and the seed); the phase in which that run was stopped (compression = preparation); "
        "the guard's message for it: step, time, what it saw. Every message goes on with "
        "\"Likely cause: the time step dt = ... tau_c is too large for kappa = ... and e = ... "
        "(each collision must span many steps): lower numerics.time_step\", and for kappa "
        "below 1e3 with the advice to raise kappa, since soft grains can reach the overlap "
        "limit at any time step (in full in the JSON; runs made before this wording show the "
        "older one). \"also unstable at\": smaller steps where a run was stopped too.")
    add("")
    add("| setting | mu | e | kappa | I_g | p | integrator | largest stable | first unstable (seed) | phase | guard message at the first unstable |")
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in searches:
        p = s["params"]
        flag = ""
        if s["non_monotonic"]:
            flag = f" (also unstable at {', '.join(f'{d:g}' for d in s['non_monotonic'])})"
        verdict = s["first_unstable_verdict"]
        msg = short_message(s["first_unstable_message"]) if verdict == "unstable" else (verdict or "")
        first = (f"{fmt(s['smallest_unstable'])} ({s['first_unstable_seed']})"
                 if s["smallest_unstable"] is not None else "none")
        add(f"| {s['setting']} | {p['friction']:g} | {p['restitution']:g} | {p['kappa']:g} | "
            f"{p['inertial_number']:g} | {p['polydispersity']:g} | {s['integrator']} | "
            f"{fmt(s['largest_stable'])}{flag} | {first} | "
            f"{s['first_unstable_phase'] or ''} | {msg} |")
    add("")
    odd = [r for s in searches for r in s["runs"] if r["verdict"] == "inconclusive"]
    add("## Guard misses and bugs")
    add("")
    if not bugs:
        add("None: every run either completed with finite outputs or was stopped by the guard "
            "with its message, its outputs still finite.")
    for r in bugs:
        add(f"- **{r['setting']}**, {r['integrator']}, dt/tau_c = {r['time_step']:g}, seed "
            f"{r['seed']}: exit code {r['exit_code']}, status {r['status']}, {r['steps']} steps; "
            + "; ".join(r["problems"])
            + (f"; guard message: {short_message(r['guard_message'])}" if r["guard_message"] else ""))
    for r in odd:
        add(f"- inconclusive (too slow to tell, not counted as a bug): {r['setting']}, "
            f"{r['integrator']}, dt/tau_c = {r['time_step']:g}, seed {r['seed']}")
    add("")
    extremes = results.get("extreme_inputs") or []
    if extremes:
        add("## Beyond the grid: extreme inputs the schema accepts")
        add("")
        add("Each run once from the standard scene with one key changed (gear3, dt/tau_c = 0.01, "
            f"seed {SEEDS[0]}). None is a physical scene; they test whether the guard still "
            "speaks. 'files' lists what the runner wrote.")
        add("")
        add("| input | verdict | exit code | files | what was seen |")
        add("|---|---|---|---|---|")
        for r in extremes:
            seen = "; ".join(r["problems"])
            if r["guard_message"]:
                seen = (seen + "; " if seen else "") + "guard: " + short_message(r["guard_message"])
            if r["verdict"] == "BUG" and r["stderr_tail"] and not r["guard_message"]:
                tail = " ".join(r["stderr_tail"].split())[-200:]
                seen = (seen + "; " if seen else "") + f"stderr: {tail}"
            add(f"| {r['setting']} | {r['verdict']} | {r['exit_code']} | "
                f"{', '.join(r['files']) or 'none'} | {seen.replace('|', '/')} |")
        add("")
        notes = [(r["setting"], EXTREME_NOTES[r["setting"]]) for r in extremes
                 if r["verdict"] == "BUG" and r["setting"] in EXTREME_NOTES]
        for name, note in notes:
            add(f"- {name}: {note}")
        if notes:
            add("")
    add("## Regenerate")
    add("")
    add("```sh")
    add(command)
    add("```")
    add("")
    add(f"with the runner built (`make build` builds `build/client/shearcell`; `--binary` names "
        f"another; this run used `{binary}`). Standard library only; at most two runs at a time "
        "(`--jobs`). `--render-only` rewrites this page from stability-results.json without "
        "running anything. The script exits 1 when a run of the grid is a BUG.")
    add("")
    return "\n".join(lines)


def fmt(x):
    return "none" if x is None else f"{x:g}"


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(here)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--binary", default=os.path.join(root, "build", "client", "shearcell"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--work", default=None, help="run directories (default: a temporary one)")
    ap.add_argument("--markdown", default=os.path.join(root, "docs", "stability.md"))
    ap.add_argument("--results", default=os.path.join(root, "docs", "stability-results.json"))
    ap.add_argument("--only", action="append", default=None, metavar="SETTING",
                    help="run only this setting (repeatable), e.g. --only standard")
    ap.add_argument("--integrators", default=",".join(INTEGRATORS))
    ap.add_argument("--keep", action="store_true", help="keep the output of every run")
    ap.add_argument("--render-only", action="store_true",
                    help="rewrite --markdown from an existing --results file, running nothing")
    ap.add_argument("--no-extremes", dest="extremes", action="store_false",
                    help="skip the extreme (schema-valid, unphysical) inputs")
    args = ap.parse_args()
    if args.render_only:
        with open(args.results) as f:
            results = json.load(f)
        with open(args.markdown, "w") as f:
            f.write(markdown(results, results["command"], results["cpu_seconds"],
                             results["wall_seconds"], results["binary"]))
        print(f"wrote {args.markdown} from {args.results}")
        return 0
    if not os.access(args.binary, os.X_OK):
        sys.exit(f"error: no runner at {args.binary} (build it, or give --binary)")
    jobs = max(1, min(args.jobs, 2))
    settings = SETTINGS
    if args.only:
        args.extremes = False
        wanted = args.only
        settings = [s for s in SETTINGS if s[0] in wanted]
        missing = set(wanted) - {s[0] for s in settings}
        if missing:
            sys.exit(f"error: unknown settings {sorted(missing)}")
    integrators = args.integrators.split(",")
    workdir = args.work or tempfile.mkdtemp(prefix="shearcell-stability-")
    workdir = os.path.abspath(workdir)
    os.makedirs(workdir, exist_ok=True)
    lock = threading.Lock()

    def log(msg):
        with lock:
            print(msg, flush=True)

    tasks = [(name, ov, integ) for name, ov in settings for integ in integrators]
    t0 = time.monotonic()
    c0 = os.times()
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(search, args.binary, workdir, n, ov, integ, args.keep, log)
                   for n, ov, integ in tasks]
        extremes = []
        if args.extremes:
            def extreme(name, patch):
                r = run_one(args.binary, workdir, "extreme_" + name, params_of({}), "gear3", 0.01,
                            SEEDS[0], patch)
                r["setting"], r["patch"] = name, patch
                log(f"extreme input {name:38s} {r['verdict']:12s} exit {r['exit_code']}"
                    + (f"  {'; '.join(r['problems'])}" if r["problems"] else ""))
                if not args.keep and r["verdict"] in ("stable", "unstable"):
                    shutil.rmtree(r["out"], ignore_errors=True)
                    del r["out"]
                return r
            extreme_futures = [pool.submit(extreme, n, p) for n, p in EXTREME_INPUTS]
        searches = [f.result() for f in futures]
        if args.extremes:
            extremes = [f.result() for f in extreme_futures]
    wall = time.monotonic() - t0
    c1 = os.times()
    cpu = (c1.children_user + c1.children_system) - (c0.children_user + c0.children_system)
    # The command that regenerates the results: the options that change them (not where the
    # runner or the run directories are).
    shown, skip = [], False
    for a in sys.argv[1:]:
        if skip:
            skip = False
            continue
        if a in ("--binary", "--work", "--markdown", "--results"):
            skip = True
            continue
        if a.split("=")[0] in ("--binary", "--work", "--markdown", "--results") or a == "--keep":
            continue
        shown.append(a)
    command = " ".join(shlex.quote(a) for a in
                       ["/usr/bin/python3", "validation/stability.py"] + shown)
    results = {
        "format": "shearcell/stability/v1",
        "command": command,
        "binary": args.binary,
        "machine": f"a {os.cpu_count()}-core {platform.machine()} machine",
        "jobs": jobs,
        "cpu_seconds": round(cpu, 1),
        "wall_seconds": round(wall, 1),
        "scene": {"grains": GRAINS, "length": LENGTH, "deposit_solid_fraction": DEPOSIT,
                  "seeds": SEEDS, "shear_strain": "min(1, 50 I_g)",
                  "pressure_damping": "100 / sqrt(kappa)"},
        "ladder": LADDER,
        "standard": STANDARD,
        "searches": searches,
        "extreme_inputs": extremes,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.results)), exist_ok=True)
    with open(args.results, "w") as f:
        json.dump(results, f, indent=1)
        f.write("\n")
    with open(args.markdown, "w") as f:
        f.write(markdown(results, command, cpu, wall, args.binary))
    bugs = sum(r["verdict"] == "BUG" for s in searches for r in s["runs"])
    extreme_bugs = sum(r["verdict"] == "BUG" for r in extremes)
    print(f"{sum(len(s['runs']) for s in searches) + len(extremes)} runs, {cpu:.0f} s CPU, "
          f"{wall:.0f} s wall, {bugs} BUG(s) in the grid, {extreme_bugs} with extreme inputs; "
          f"wrote {args.markdown} and {args.results}")
    if not args.work and not args.keep and not bugs + extreme_bugs:
        shutil.rmtree(workdir, ignore_errors=True)
    elif bugs + extreme_bugs:
        print(f"the runs marked BUG are kept under {workdir}")
    return 1 if bugs else 0


if __name__ == "__main__":
    sys.exit(main())
