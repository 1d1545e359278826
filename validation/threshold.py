#!/usr/bin/env python3
"""The flow threshold under stress control (issue 18): mu_start and mu_stop of ramps of S/P
against the ramp rate, the material (mu = 0 and 0.4, e = 0.1 and 0.9) and the system size,
against mu*_min of the velocity-controlled friction law measured by the same code; the
consistency of stress control with that law (a prescribed S/P above mu*_min flows at the I the
law gives, below it the wall stops) and the creep rate of the jammed wall. Runs
`shearcell simulate` in parallel (niced), writes OUT/results.json, docs/threshold.md (its
findings from validation/threshold_findings.md, written by hand) and the figures in
docs/figures/threshold/.

  /usr/bin/python3 validation/threshold.py [--seeds 3] [--jobs 2] [--out DIR] [--cli PATH]
                                           [--analyze-only]

Every ramp starts from the dense preparation of its seed (frictionless compaction, then the
grains' friction): an up-ramp holds S/P low for HOLD_UP (the packing jams), then raises it; a
down-ramp of the same seed (the same packing) holds S/P high for HOLD_DOWN (the layer flows)
and lowers it. The clock is time in sqrt(m/P); the criterion run.flow (W = 20 sqrt(m/P),
I_w < 1e-5: jammed) reports a transition up to rate (W + 0.5) late (summary's resolution).
Numerics: Verlet at tau_c / 25, as finite_size.py. Needs numpy and matplotlib."""
import argparse
import concurrent.futures
import csv
import json
import math
import os
import sys
import time

import numpy as np

import runs

# (mu, e) of the grains.
MATERIALS = [(0.4, 0.1), (0.4, 0.9), (0.0, 0.1), (0.0, 0.9)]
# The cells: grains and L (20 grains per unit length: H ~ 22 d and ~ 43 d).
CELLS = {"small": (300, 15), "large": (1200, 30)}
LARGE_MATERIALS = [(0.4, 0.1)]
RATES = [1e-3, 3e-4, 1e-4]           # d(S/P)/dt, per sqrt(m/P)
SLOW_RATE = 3e-5                      # the slowest, small cell of SLOW_MATERIALS only
SLOW_MATERIALS = [(0.4, 0.1)]
SLOW_SEEDS = 2
LARGE_SEEDS = 2
# Seeds of the small cell's ramps: all of them (--seeds) for SEEDED_MATERIALS, else 2.
SEEDED_MATERIALS = [(0.4, 0.1)]
OTHER_SEEDS = 2
# S/P ranges of the ramps per mu: (up from, up to), (down from, down to).
RAMPS = {0.4: ((0.15, 0.50), (0.45, 0.10)), 0.0: ((0.02, 0.30), (0.30, 0.02))}
HOLD_UP = 50.0                        # sqrt(m/P) at the low S/P before an up-ramp
HOLD_DOWN = {"small": 300.0, "large": 1000.0}   # at the high S/P before a down-ramp
AFTER = 40.0                          # run on past the ramp's end (a late transition)
# Velocity-controlled points of the friction law (I_g and the strain run).
VELOCITY = [(0.003, 3.0), (0.01, 8.0), (0.03, 10.0), (0.1, 15.0)]
VELOCITY_SEEDS = 2
# Constant S/P, small cell, started flowing (loose preparation sheared at I = 0.05): offsets
# from the material's mu*_min guess, and how long.
MU_MIN_GUESS = {0.4: 0.25, 0.0: 0.14}
CONSTANT_OFFSETS = {(0.4, 0.1): [-0.08, -0.04, 0.04, 0.10, 0.20]}
CONSTANT_OFFSETS_OTHER = [-0.05, 0.10]
CONSTANT_TIME = 1000.0
CONSTANT_SEEDS = {(0.4, 0.1): 2}  # 1 for the others
FIGURES = "docs/figures/threshold"


def material_tag(m):
    return f"mu{m[0]:g}_e{m[1]:g}"


def base_scene(name, material, cell, seed):
    grains, length = CELLS[cell]
    return {
        "schema": "shearcell/scene/v1", "name": name, "seed": seed,
        "grains": {"count": grains, "polydispersity": 0.2}, "cell": {"length": length},
        "material": {"friction": material[0], "restitution": material[1], "kappa": 1e4},
        "preparation": {"kind": "dense", "window": 2.0},
        "numerics": {"integrator": "velocity_verlet", "time_step": 0.04},
        "observables": {"network": False, "profiles": False},
    }


# A down-ramp whose packing held the high S/P through the hold (it never flowed, so it
# measures no mu_stop: its mu_start lies above) is run again from this S/P (a retry, "_hi").
RETRY_FROM = {0.4: 0.55, 0.0: 0.40}


def ramp_scene(material, cell, direction, rate, seed, retry=False):
    (up_from, up_to), (down_from, down_to) = RAMPS[material[0]]
    frm, to, hold = ((up_from, up_to, HOLD_UP) if direction == "up"
                     else (down_from, down_to, HOLD_DOWN[cell]))
    if retry:
        frm = RETRY_FROM[material[0]]
    s = base_scene(f"ramp_{direction}_{material_tag(material)}_{cell}_r{rate:g}_s{seed}"
                   + ("_hi" if retry else ""), material, cell, seed)
    s["control"] = {"pressure": 1, "stress_ratio": frm}
    end = hold + abs(to - frm) / rate
    s["run"] = {"shear_strain": 10000, "sample_every_strain": 0.1, "max_time": end + AFTER,
                "protocol": {"kind": "ramp", "from": frm, "to": to, "rate": rate,
                             "hold": hold}}
    s["study"] = {"kind": "ramp", "direction": direction, "rate": rate, "cell": cell,
                  "material": list(material), "seed": seed, "retry": retry}
    return s


def velocity_scene(material, cell, ig, strain, seed):
    s = base_scene(f"vel_{material_tag(material)}_{cell}_I{ig:g}_s{seed}", material, cell, seed)
    s["control"] = {"pressure": 1, "inertial_number": ig}
    s["observables"]["profiles"] = True
    s["run"] = {"shear_strain": strain, "sample_every_strain": 0.02}
    s["study"] = {"kind": "velocity", "ig": ig, "cell": cell, "material": list(material),
                  "seed": seed}
    return s


def constant_scene(material, cell, ratio, seed):
    s = base_scene(f"const_{material_tag(material)}_{cell}_S{ratio:.3f}_s{seed}", material,
                   cell, seed)
    s["preparation"] = {"kind": "loose", "shear_inertial_number": 0.05}
    s["control"] = {"pressure": 1, "stress_ratio": ratio}
    s["observables"]["profiles"] = True
    s["run"] = {"shear_strain": 10000, "sample_every_strain": 0.1, "max_time": CONSTANT_TIME}
    s["study"] = {"kind": "constant", "ratio": ratio, "cell": cell, "material": list(material),
                  "seed": seed}
    return s


def points(seeds):
    out = []
    for m in MATERIALS:
        cells = ["small"] + (["large"] if m in LARGE_MATERIALS else [])
        for cell in cells:
            n = (min(seeds, LARGE_SEEDS) if cell == "large" else
                 seeds if m in SEEDED_MATERIALS else min(seeds, OTHER_SEEDS))
            rates = RATES + ([SLOW_RATE] if cell == "small" and m in SLOW_MATERIALS else [])
            for rate in rates:
                n_rate = min(n, SLOW_SEEDS) if rate == SLOW_RATE else n
                for seed in range(1, n_rate + 1):
                    for direction in ("up", "down"):
                        out.append(ramp_scene(m, cell, direction, rate, seed))
            for ig, strain in VELOCITY:
                for seed in range(1, min(seeds, VELOCITY_SEEDS) + 1):
                    out.append(velocity_scene(m, cell, ig, strain, seed))
        offsets = CONSTANT_OFFSETS.get(m, CONSTANT_OFFSETS_OTHER)
        for off in offsets:
            for seed in range(1, min(seeds, CONSTANT_SEEDS.get(m, 1)) + 1):
                out.append(constant_scene(m, "small", round(MU_MIN_GUESS[m[0]] + off, 3), seed))
    return out


def cost(p):
    """Grains times simulated time, to start the costly runs first."""
    grains = p["grains"]["count"]
    if p["study"]["kind"] == "velocity":
        return grains * p["run"]["shear_strain"] / p["study"]["ig"]
    return grains * p["run"]["max_time"]


def read_series(directory):
    """The shear rows of timeseries.csv as columns (floats; flow as words)."""
    with open(os.path.join(directory, "timeseries.csv")) as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if r["phase"] == "shear"]
    def col(name):
        return np.array([float(r[name]) for r in rows])
    return {"time": col("time[T]"), "strain": col("shear_strain"), "height": col("height[d]"),
            "stress_ratio": col("stress_ratio"), "wall_inertial_number": col("wall_inertial_number"),
            "flow": [r["flow"] for r in rows]}


def binned_path(series, pressure, width):
    """(t, S/P, I) in bins of `width` sqrt(m/P): I the wall's mean (V/H) sqrt(m/P) over the bin,
    from its strain; S/P the bin's mean applied value."""
    tau = 1.0 / math.sqrt(pressure)
    t = (series["time"] - series["time"][0]) / tau
    edges = np.arange(0.0, t[-1] + width, width)
    idx = np.searchsorted(t, edges)
    out = []
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a < 2:
            continue
        dt = t[b - 1] - t[a]
        if dt <= 0:
            continue
        i = abs(series["strain"][b - 1] - series["strain"][a]) / dt
        out.append((round(float(t[a:b].mean()), 2), round(float(series["stress_ratio"][a:b].mean()), 5),
                    float(f"{i:.4g}")))
    return out


def mean_inertial_number(series, pressure, blocks=5):
    """The wall's mean I over the second half of the run, and its error from `blocks` blocks."""
    tau = 1.0 / math.sqrt(pressure)
    t = (series["time"] - series["time"][0]) / tau
    half = t[-1] / 2
    edges = np.linspace(half, t[-1], blocks + 1)
    values = []
    for a, b in zip(edges[:-1], edges[1:]):
        i0, i1 = np.searchsorted(t, a), min(np.searchsorted(t, b), len(t) - 1)
        values.append(abs(series["strain"][i1] - series["strain"][i0]) / (t[i1] - t[i0]))
    values = np.array(values)
    return float(values.mean()), float(values.std(ddof=1) / math.sqrt(blocks))


def extract(point, directory, summary):
    """What the analysis keeps of one run (results.json stays small)."""
    study = point["study"]
    out = {"name": point["name"], "study": study, "cpu_seconds": summary["cpu_seconds"],
           "stop_reason": summary["stop_reason"], "flow": summary["flow"],
           "protocol": summary["protocol"], "height": None,
           # Absolute time at the start of shear (P = 1: sqrt(m/P) = 1) and the final strain.
           "shear_start": (summary["time"] - summary["protocol"]["shear_time"]
                           if summary["protocol"] else None),
           "shear_strain": summary["shear_strain"]}
    if study["kind"] == "velocity":
        obs = summary["observables"]
        wall, bulk = obs["wall"], obs["bulk"]
        h = obs["height"]["value"]
        out["height"] = h
        out["wall_inertial_number"] = summary["final"]["wall_velocity"] / h  # P = 1, m = 1
        out["wall_friction"] = wall["friction"]
        out["bulk_friction"] = bulk["friction"] if bulk else None
        out["bulk_inertial_number"] = bulk["inertial_number"] if bulk else None
        out["steady"] = summary["steady_state"]["verdict"]
        return out
    series = read_series(directory)
    out["height"] = float(series["height"].mean())
    if study["kind"] == "ramp":
        width = max(5.0, point["run"]["max_time"] / 800)
        out["path"] = binned_path(series, 1.0, width)
    else:
        out["mean_inertial_number"] = mean_inertial_number(series, 1.0)
        bulk = (summary["observables"] or {}).get("bulk")
        out["bulk_inertial_number"] = bulk["inertial_number"] if bulk else None
        out["bulk_friction"] = bulk["friction"] if bulk else None
        out["path"] = binned_path(series, 1.0, 10.0)
    return out


def run_all(args, pts):
    pts.sort(key=lambda p: -cost(p))
    started = time.time()
    results, failed = [], []

    def one(p):
        scene = {k: v for k, v in p.items() if k != "study"}
        directory, summary, log = runs.simulate(args.cli, args.out, scene)
        if summary is None:
            return p, None, log
        return p, extract(p, directory, summary), log

    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for future in concurrent.futures.as_completed([pool.submit(one, p) for p in pts]):
            p, r, log = future.result()
            if r is None:
                failed.append(p["name"])
                print(f"FAILED {p['name']}:\n{log}", file=sys.stderr, flush=True)
                continue
            results.append(r)
            pr = r["protocol"] or {}
            print(f"{p['name']:>44}: {r['flow']['condition']:>8} mu_start {pr.get('mu_start')} "
                  f"mu_stop {pr.get('mu_stop')} {r['cpu_seconds']:.0f} s CPU", flush=True)
    return {"seeds": args.seeds, "jobs": args.jobs, "cpu": runs.cpu_model(),
            "wall_seconds": time.time() - started, "results": results, "failed": failed}


# ---------------------------------------------------------------------------------------
# Analysis.

def mean_err(values):
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else float("nan")), len(v)


def fmt(m, e, digits=3):
    if not math.isfinite(m):
        return "-"
    return f"{m:.{digits}f} ± {e:.{digits}f}" if math.isfinite(e) else f"{m:.{digits}f} ± ?"


def linear_fit(x, y, sigma):
    """Weighted straight line y = a + b x; (a, b, err a, err b, chi2/dof), the covariance
    scaled by chi2/dof when it exceeds 1."""
    x, y, s = map(lambda z: np.asarray(z, float), (x, y, sigma))
    w = 1 / s ** 2
    A = np.vstack([np.ones_like(x), x]).T
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    a, b = cov @ (A.T @ (w * y))
    dof = max(1, len(x) - 2)
    chi2 = float(np.sum(w * (y - a - b * x) ** 2) / dof)
    cov = cov * max(1.0, chi2)
    return float(a), float(b), float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1])), chi2


def velocity_law(results, material, cell):
    """Per I_g the seed means of the wall's I and mu*_w (and the bulk's), and the fits."""
    rows = []
    for ig, _ in VELOCITY:
        rs = [r for r in results if r["study"]["kind"] == "velocity" and
              tuple(r["study"]["material"]) == material and r["study"]["cell"] == cell and
              r["study"]["ig"] == ig]
        if not rs:
            continue
        mu = [r["wall_friction"]["value"] for r in rs]
        mu_err = [r["wall_friction"]["error"] for r in rs if r["wall_friction"]["error"]]
        m, e, n = mean_err(mu)
        # The error of the seed mean: the seeds' scatter, or the runs' own errors over sqrt(n)
        # where that is larger (two seeds scatter by chance little).
        own = (math.sqrt(sum(x * x for x in mu_err)) / len(mu_err)) if mu_err else float("nan")
        e = max(x for x in (e, own) if math.isfinite(x)) if math.isfinite(e) or math.isfinite(own) else 0.01
        bm = mean_err([r["bulk_friction"]["value"] for r in rs if r["bulk_friction"]])
        bi = mean_err([r["bulk_inertial_number"]["value"] for r in rs if r["bulk_inertial_number"]])
        rows.append({"ig": ig, "I_w": mean_err([r["wall_inertial_number"] for r in rs])[0],
                     "mu_w": m, "mu_w_err": max(e, 0.002), "n": n, "bulk_mu": bm, "bulk_I": bi,
                     "height": mean_err([r["height"] for r in rs])[0],
                     "steady": sum(r["steady"] == "steady" for r in rs)})
    fit = bulk_fit = None
    if len(rows) >= 3:
        fit = linear_fit([r["I_w"] for r in rows], [r["mu_w"] for r in rows],
                         [r["mu_w_err"] for r in rows])
        good = [r for r in rows if math.isfinite(r["bulk_mu"][0])]
        if len(good) >= 3:
            bulk_fit = linear_fit([r["bulk_I"][0] for r in good], [r["bulk_mu"][0] for r in good],
                                  [max(r["bulk_mu"][1], 0.003) if math.isfinite(r["bulk_mu"][1])
                                   else 0.005 for r in good])
    return rows, fit, bulk_fit


def ramp_runs(results, material, cell, rate, direction):
    """The ramps of a setting, a retry (from a higher S/P) in place of its original."""
    rs = [r for r in results if r["study"]["kind"] == "ramp" and
          tuple(r["study"]["material"]) == material and r["study"]["cell"] == cell and
          r["study"]["rate"] == rate and r["study"]["direction"] == direction]
    retried = {r["study"]["seed"] for r in rs if r["study"].get("retry")}
    return [r for r in rs if r["study"].get("retry") or r["study"]["seed"] not in retried]


def retries(results):
    """Down-ramps to run again from RETRY_FROM: those whose layer was not flowing when the
    ramp began."""
    out = []
    for r in results:
        s = r["study"]
        if s["kind"] == "ramp" and s["direction"] == "down" and not s.get("retry") and \
                not flowed_at_ramp_start(r):
            out.append(ramp_scene(tuple(s["material"]), s["cell"], "down", s["rate"], s["seed"],
                                  retry=True))
    return out


# A flowing episode shears at least this strain to count as flow: the criterion's I_w of 1e-5
# over W = 20 sqrt(m/P) is a strain of 2e-4, which a jammed packing's elastic give at the
# start of shear (about 5e-3) and its creep events (slips of a few 1e-4, either way) cross
# now and then: such flickers are Flowing for one window, then Jammed again.
GENUINE_STRAIN = 0.05


def episodes(r):
    """The Flowing periods of a run from its transitions, in shear time: (start, S/P then,
    end or None, S/P then, strain sheared, genuine)."""
    t0 = r["shear_start"]
    out, open_ = [], None
    for t in r["flow"]["transitions"]:
        if t["to"] == "flowing":
            open_ = (t["time"] - t0, t["stress_ratio"], t["strain"])
        elif open_ is not None:
            sheared = abs(t["strain"] - open_[2])
            out.append((open_[0], open_[1], t["time"] - t0, t["stress_ratio"], sheared,
                        sheared >= GENUINE_STRAIN))
            open_ = None
    if open_ is not None:
        sheared = abs(r["shear_strain"] - open_[2])
        out.append((open_[0], open_[1], None, None, sheared, sheared >= GENUINE_STRAIN))
    return out


def flowed_at_ramp_start(r):
    """Whether a genuine flowing episode covers the end of the hold (a down-ramp needs it)."""
    hold = r["protocol"]["hold"]
    return any(g and a <= hold and (b is None or b > hold) for a, _, b, _, _, g in episodes(r))


def flickers(r):
    return sum(not g for *_, g in episodes(r))


def threshold_of(r):
    """(value, censored) from the genuine episodes: mu_start of an up-ramp, the S/P at the start
    of its first genuine episode after the hold; mu_stop of a down-ramp, the S/P at the end of
    the genuine episode running at the ramp's start (None when the layer was not flowing then:
    its packing held the high S/P). Censored when the transition came only after the ramp had
    ended, so that the threshold lies beyond the ramp's range. (summary.json's mu_start and
    mu_stop follow the same rule since core/flow_condition.h's flow_episodes; the builds
    before took the first transition of either kind after the hold, flickers included.)"""
    p = r["protocol"]
    hold, end = p["hold"], p["end_time"]
    eps = [e for e in episodes(r) if e[5]]
    if r["study"]["direction"] == "up":
        after = [e for e in eps if e[0] >= hold]
        if not after:
            return None, True
        return after[0][1], after[0][0] > end + 1e-9
    running = [e for e in eps if e[0] <= hold and (e[2] is None or e[2] > hold)]
    if not running:
        return None, False
    e = running[0]
    if e[2] is None:
        return p["to"], True  # still flowing at the end: below the ramp's range
    return e[3], e[2] > end + 1e-9


def settings(results):
    out = []
    for m in MATERIALS:
        for cell in CELLS:
            rates = sorted({r["study"]["rate"] for r in results if r["study"]["kind"] == "ramp"
                            and tuple(r["study"]["material"]) == m and r["study"]["cell"] == cell},
                           reverse=True)
            if rates:
                out.append((m, cell, rates))
    return out


def threshold_rows(results):
    rows = []
    for m, cell, rates in settings(results):
        for rate in rates:
            up, down = ramp_runs(results, m, cell, rate, "up"), ramp_runs(results, m, cell, rate, "down")
            start = [threshold_of(r) for r in up]
            stop = [threshold_of(r) for r in down]
            by_seed_up = {r["study"]["seed"]: threshold_of(r)[0] for r in up}
            by_seed_down = {r["study"]["seed"]: threshold_of(r)[0] for r in down}
            hyst = [by_seed_up[s] - by_seed_down[s] for s in by_seed_up
                    if s in by_seed_down and by_seed_up[s] is not None and by_seed_down[s] is not None]
            res = next((r["protocol"]["resolution"] for r in up + down), float("nan"))
            creep = [r["flow"]["creep_inertial_number"] for r in down
                     if r["flow"]["condition"] == "jammed" and r["flow"]["creep_inertial_number"]]
            held = sum(not flowed_at_ramp_start(r) for r in down)
            flick = sum(flickers(r) for r in up + down)
            rows.append({"material": m, "cell": cell, "rate": rate, "held": held,
                         "flickers": flick,
                         "mu_start": mean_err([v for v, c in start]),
                         "summary_mu_start": mean_err([r["protocol"]["mu_start"] for r in up]),
                         "summary_mu_stop": mean_err([r["protocol"]["mu_stop"] for r in down]),
                         "start_censored": sum(c for v, c in start), "n_up": len(up),
                         "mu_stop": mean_err([v for v, c in stop]),
                         "stop_censored": sum(c for v, c in stop), "n_down": len(down),
                         "hysteresis": mean_err(hyst), "resolution": res,
                         "height": mean_err([r["height"] for r in up + down])[0],
                         "creep": (float(np.exp(np.mean(np.log(creep)))) if creep else None),
                         "start_values": [v for v, c in start], "stop_values": [v for v, c in stop]})
    return rows


def quasi_static(results, m, cell, key):
    """Straight line of the per-run thresholds against the rate, over the uncensored runs:
    the intercept (rate -> 0) and the slope, with errors."""
    direction = "up" if key == "mu_start" else "down"
    xs, ys = [], []
    rates = {r["study"]["rate"] for r in results if r["study"]["kind"] == "ramp"}
    for r in [x for rate in rates for x in ramp_runs(results, m, cell, rate, direction)]:
        s = r["study"]
        v, censored = threshold_of(r)
        if v is None or censored:
            continue
        xs.append(s["rate"]), ys.append(v)
    if len(set(xs)) < 2:
        return None
    x, y = np.array(xs), np.array(ys)
    A = np.vstack([np.ones_like(x), x]).T
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = max(1, len(x) - 2)
    s2 = float(np.sum((y - A @ coef) ** 2) / dof)
    cov = s2 * np.linalg.inv(A.T @ A)
    return {"intercept": float(coef[0]), "intercept_err": float(math.sqrt(cov[0, 0])),
            "slope": float(coef[1]), "slope_err": float(math.sqrt(cov[1, 1])), "runs": len(x),
            "rates": sorted(set(xs))}


def constant_rows(results, laws):
    rows = []
    for m in MATERIALS:
        ratios = sorted({r["study"]["ratio"] for r in results if r["study"]["kind"] == "constant"
                         and tuple(r["study"]["material"]) == m})
        law = laws.get((m, "small"))
        for ratio in ratios:
            rs = [r for r in results if r["study"]["kind"] == "constant" and
                  tuple(r["study"]["material"]) == m and r["study"]["ratio"] == ratio]
            means = [r["mean_inertial_number"][0] for r in rs]
            errs = [r["mean_inertial_number"][1] for r in rs]
            mi, se, n = mean_err(means)
            own = math.sqrt(sum(e * e for e in errs)) / len(errs) if errs else float("nan")
            err = max(x for x in (se, own) if math.isfinite(x)) if rs else float("nan")
            predicted = None
            if law and law[1]:
                a, b, ea, eb, _ = law[1]
                if ratio > a:
                    i = (ratio - a) / b
                    # Error of the prediction from the fit's intercept and slope.
                    predicted = (i, math.sqrt((ea / b) ** 2 + (i * eb / b) ** 2))
            rows.append({"material": m, "ratio": ratio, "runs": len(rs),
                         "jammed": sum(r["flow"]["condition"] == "jammed" for r in rs),
                         "I": (mi, err), "predicted": predicted,
                         "bulk_I": mean_err([r["bulk_inertial_number"]["value"] for r in rs
                                             if r.get("bulk_inertial_number")]),
                         "creep": [r["flow"]["creep_inertial_number"] for r in rs
                                   if r["flow"]["condition"] == "jammed"]})
    return rows


# ---------------------------------------------------------------------------------------
# Figures.

def figures(results, laws, rows, figdir):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(figdir, exist_ok=True)
    written = []
    colors = {1e-3: "tab:red", 3e-4: "tab:orange", 1e-4: "tab:blue", 3e-5: "tab:purple"}
    for m, cell, rates in settings(results):
        fig, ax = plt.subplots(figsize=(7, 4.6))
        for rate in rates:
            for direction, style in (("up", "-"), ("down", "--")):
                rs = [r for r in ramp_runs(results, m, cell, rate, direction)
                      if r["study"]["seed"] == 1]
                if not rs:
                    continue
                path = np.array(rs[0]["path"])
                hold = rs[0]["protocol"]["hold"]
                keep = path[:, 0] >= hold
                ax.plot(np.maximum(path[keep, 2], 1e-6), path[keep, 1], style,
                        color=colors.get(rate, "k"), lw=1,
                        label=f"{direction}, rate {rate:g}")
        law = laws.get((m, cell))
        if law and law[0]:
            pts = law[0]
            ax.errorbar([p["I_w"] for p in pts], [p["mu_w"] for p in pts],
                        yerr=[p["mu_w_err"] for p in pts], fmt="ko", ms=5,
                        label="velocity control: mu*_w at I_g")
            if law[1]:
                a, b = law[1][0], law[1][1]
                ii = np.logspace(-6, 0, 100)
                ax.plot(ii, a + b * ii, "k:", lw=1, label=f"mu*_min + b I = {a:.3f} + {b:.2f} I")
        ax.axvline(1e-5, color="grey", lw=0.8)
        ax.text(1e-5, 0.01, "jammed ← I_w = 1e-5 ", color="grey", fontsize=7, ha="right",
                va="bottom", transform=ax.get_xaxis_transform())
        ax.set_xscale("log")
        ax.set_xlim(1e-6, 1)
        top = max(max(RAMPS[m[0]][0]), max(RAMPS[m[0]][1]), RETRY_FROM[m[0]])
        ax.set_ylim(0, top + 0.05)
        ax.set_xlabel("wall inertial number I = (V/H) sqrt(m/P), 5 sqrt(m/P) or longer bins")
        ax.set_ylabel("applied S/P")
        grains, length = CELLS[cell]
        ax.set_title(f"mu = {m[0]:g}, e = {m[1]:g}, {grains} grains, L = {length} d (seed 1)")
        ax.legend(fontsize=7, loc="upper left")
        name = os.path.join(figdir, f"ramps_{material_tag(m)}_{cell}.png")
        fig.tight_layout()
        fig.savefig(name, dpi=110)
        plt.close(fig)
        written.append(name)
    # Thresholds against the rate.
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=False)
    for ax, mu in zip(axes, (0.4, 0.0)):
        for m, cell, rates in settings(results):
            if m[0] != mu:
                continue
            sel = [r for r in rows if r["material"] == m and r["cell"] == cell]
            mk = "o" if cell == "small" else "s"
            color = "tab:blue" if m[1] == 0.1 else "tab:green"
            lab = f"e = {m[1]:g}, {cell}"
            x = np.array([r["rate"] for r in sel])
            for key, fill in (("mu_start", color), ("mu_stop", "none")):
                y = np.array([r[key][0] for r in sel])
                e = np.array([r[key][1] if math.isfinite(r[key][1]) else 0 for r in sel])
                ax.errorbar(x, y, yerr=e, fmt=mk + ("-" if key == "mu_start" else "--"),
                            color=color, mfc=fill, ms=5, lw=0.8,
                            label=f"{key}, {lab}")
            law = laws.get((m, cell))
            if law and law[1]:
                ax.axhspan(law[1][0] - law[1][2], law[1][0] + law[1][2], color=color, alpha=0.15)
        ax.set_xscale("log")
        ax.set_xlabel("ramp rate d(S/P)/dt [1/sqrt(m/P)]")
        ax.set_ylabel("S/P at the transition")
        ax.set_title(f"mu = {mu:g} (bands: velocity-controlled mu*_min ± 1σ)")
        ax.legend(fontsize=6)
    fig.tight_layout()
    name = os.path.join(figdir, "thresholds_vs_rate.png")
    fig.savefig(name, dpi=110)
    plt.close(fig)
    written.append(name)
    return written


# ---------------------------------------------------------------------------------------
# The document.

def write_doc(path, document, figdir):
    results = document["results"]
    laws = {}
    for m in MATERIALS:
        for cell in CELLS:
            rows_v, fit, bulk_fit = velocity_law(results, m, cell)
            if rows_v:
                laws[(m, cell)] = (rows_v, fit, bulk_fit)
    rows = threshold_rows(results)
    written = figures(results, laws, rows, figdir)
    rel = os.path.relpath(figdir, os.path.dirname(path))
    cpu = sum(r["cpu_seconds"] for r in results)
    lines = ["# The flow threshold under stress control", "",
             "Generated by `validation/threshold.py` (`make threshold`). Grains of mu and e as "
             "stated, kappa = 1e4, polydispersity 0.2, Verlet at tau_c/25; cells of 300 grains "
             "at L = 15 d (*small*, H ≈ 22 d) and 1200 grains at L = 30 d (*large*, H ≈ 43 d). "
             "Every ramp starts from the dense preparation of its seed: an up-ramp holds S/P "
             f"low for {HOLD_UP:g} sqrt(m/P) (the packing jams) and raises it; the down-ramp of "
             "the same seed (the same packing) holds S/P high for "
             f"{HOLD_DOWN['small']:g} (small) or {HOLD_DOWN['large']:g} (large) sqrt(m/P), "
             "where the layer flows, and lowers it. mu_start and mu_stop are summary.json's "
             "(the applied S/P at the Jammed ↔ Flowing transition of run.flow: I_w, the wall's "
             "mean inertial number over W = 20 sqrt(m/P), below 1e-5 is jammed); *res.* is "
             "the resolution rate (W + 0.5): a transition is reported up to that much S/P late. "
             "Errors: the seed mean's, from the seeds' scatter (1σ).", ""]
    # Velocity-controlled law.
    lines += ["## The velocity-controlled friction law, measured by the same code", "",
              "Velocity-controlled runs of the same cells (dense preparation, 2 seeds) at "
              "I_g = " + ", ".join(f"{ig:g}" for ig, _ in VELOCITY) + ". What stress control "
              "balances is the wall's friction mu*_w = S_w/P_w against the wall's inertial "
              "number I = V/⟨H⟩ sqrt(m/P), so the law is fitted on those (*wall fit*, "
              "mu*_w = mu*_min + b I, weighted); the bulk fit is the paper's, mu* against the "
              "I of the central layer (profiles), for reference: both extrapolate to the same "
              "mu*_min as I → 0 where they agree.", "",
              "| mu | e | cell | I_g | I wall | mu*_w (mean ± e) | I bulk | mu* bulk | steady |",
              "|---|---|---|---|---|---|---|---|---|"]
    for (m, cell), (rv, fit, bfit) in laws.items():
        for r in rv:
            lines.append(f"| {m[0]:g} | {m[1]:g} | {cell} | {r['ig']:g} | {r['I_w']:.4f} | "
                         f"{fmt(r['mu_w'], r['mu_w_err'])} | {fmt(*r['bulk_I'][:2], digits=4)} | "
                         f"{fmt(*r['bulk_mu'][:2])} | {r['steady']}/{r['n']} |")
    lines += ["", "| mu | e | cell | wall fit mu*_min | b (wall I) | chi²/dof | bulk fit mu*_min | b (bulk I) |",
              "|---|---|---|---|---|---|---|---|"]
    for (m, cell), (rv, fit, bfit) in laws.items():
        if fit:
            b = (f"{fmt(bfit[0], bfit[2])} | {fmt(bfit[1], bfit[3], 2)}" if bfit else "- | -")
            lines.append(f"| {m[0]:g} | {m[1]:g} | {cell} | {fmt(fit[0], fit[2])} | "
                         f"{fmt(fit[1], fit[3], 2)} | {fit[4]:.1f} | {b} |")
    # Threshold table.
    lines += ["", "## mu_start and mu_stop against the ramp rate, the material and the size", "",
              "Per setting and rate: the seed means (runs in brackets; *cens.*: runs whose "
              "transition came only after the ramp had ended, so that the threshold lies "
              "beyond the ramp's range and its value is a bound), the hysteresis "
              "mu_start − mu_stop per seed, and mu*_min of the wall fit. The thresholds are "
              f"read from the flowing episodes that shear at least {GENUINE_STRAIN:g} strain "
              "(*flickers*: episodes of the criterion that shear less, a jammed packing's "
              "creep events crossing I_w = 1e-5 for one window; summary.json's mu_start and "
              "mu_stop take them too). *held*: down-ramps whose packing never flowed at the "
              "high S/P of the hold (its mu_start lies above); each was run again from S/P = "
              + ", ".join(f"{v:g} (mu = {k:g})" for k, v in RETRY_FROM.items()) +
              " from the same packing, and that run is the one counted (held then counts the "
              "retries that did not flow either).",
              "",
              "| mu | e | cell | H [d] | rate | res. | mu_start | cens. | mu_stop | cens. | held | "
              "flickers | mu_start − mu_stop | mu*_min (wall fit) | creep I after the stop | "
              "summary's mu_start, mu_stop |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        law = laws.get((r["material"], r["cell"]))
        mm = fmt(law[1][0], law[1][2]) if law and law[1] else "-"
        creep = f"{r['creep']:.1e}" if r["creep"] else "-"
        lines.append(
            f"| {r['material'][0]:g} | {r['material'][1]:g} | {r['cell']} | {r['height']:.1f} | "
            f"{r['rate']:g} | {r['resolution']:.4f} | {fmt(*r['mu_start'][:2])} ({r['mu_start'][2]}) | "
            f"{r['start_censored']}/{r['n_up']} | {fmt(*r['mu_stop'][:2])} ({r['mu_stop'][2]}) | "
            f"{r['stop_censored']}/{r['n_down']} | {r['held']} | {r['flickers']} | "
            f"{fmt(*r['hysteresis'][:2])} | {mm} | {creep} | "
            f"{fmt(*r['summary_mu_start'][:2])}, {fmt(*r['summary_mu_stop'][:2])} |")
    # Quasi-static extrapolation.
    lines += ["", "## As the ramp slows: straight lines in the rate", "",
              "A straight line through the uncensored runs' thresholds against the rate, "
              "per setting: its intercept is the threshold of an infinitely slow ramp, its slope "
              "the lag per unit rate (a time, in sqrt(m/P)).", "",
              "| mu | e | cell | rates | mu_start (rate → 0) | slope | mu_stop (rate → 0) | slope | "
              "hysteresis (rate → 0) | mu*_min (wall fit) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for m, cell, rates in settings(results):
        qs, qd = quasi_static(results, m, cell, "mu_start"), quasi_static(results, m, cell, "mu_stop")
        law = laws.get((m, cell))
        mm = fmt(law[1][0], law[1][2]) if law and law[1] else "-"
        def part(q):
            return ("- | -" if q is None else
                    f"{fmt(q['intercept'], q['intercept_err'])} | {q['slope']:.0f} ± {q['slope_err']:.0f}")
        h = (fmt(qs["intercept"] - qd["intercept"],
                 math.hypot(qs["intercept_err"], qd["intercept_err"])) if qs and qd else "-")
        lines.append(f"| {m[0]:g} | {m[1]:g} | {cell} | {', '.join(f'{x:g}' for x in rates)} | "
                     f"{part(qs)} | {part(qd)} | {h} | {mm} |")
    # Consistency.
    crow = constant_rows(results, laws)
    lines += ["", "## Consistency: constant S/P against the velocity-controlled law", "",
              f"Constant S/P on the small cell for {CONSTANT_TIME:g} sqrt(m/P), started flowing "
              "(loose preparation sheared at I = 0.05, the wall going on at its velocity). "
              "*I wall*: the wall's mean inertial number over the second half (error: the seed "
              "mean's, or 5 blocks' where larger); *law*: the I at which the wall fit gives "
              "mu*_w = S/P (error from the fit's); *jammed*: runs whose wall had stopped at "
              "the end; creep: their mean I_w since they jammed; *I bulk*: the central layer's "
              "time-averaged I (summary.json; over strain samples, so not given for a wall that "
              "stopped).", "",
              "| mu | e | S/P | runs | jammed | I wall | law's I | (I − law)/σ | I bulk | creep I |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in crow:
        pred = r["predicted"]
        p = fmt(pred[0], pred[1], 4) if pred else "(below mu*_min)"
        dev = "-"
        if pred and r["jammed"] == 0:
            dev = f"{(r['I'][0] - pred[0]) / math.hypot(r['I'][1], pred[1]):+.1f}"
        creep = ", ".join(f"{c:.1e}" for c in r["creep"] if c) or "-"
        lines.append(f"| {r['material'][0]:g} | {r['material'][1]:g} | {r['ratio']:.3f} | "
                     f"{r['runs']} | {r['jammed']} | {fmt(*r['I'], digits=4)} | {p} | {dev} | "
                     f"{'-' if r['jammed'] else fmt(*r['bulk_I'][:2], digits=4)} | {creep} |")
    lines += ["", "## Figures", ""]
    for w in written:
        lines.append(f"![{os.path.basename(w)}]({os.path.join(rel, os.path.basename(w))})")
        lines.append("")
    lines += ["Ramps: the applied S/P against the wall's inertial number along the ramps of "
              "seed 1 (solid: up, dashed: down; after the hold), jammed stretches drawn at "
              "I = 1e-6; the black points and dotted line are the velocity-controlled law of "
              "the same cell. Thresholds: mu_start (filled) and mu_stop (open) against the "
              "rate; a mu_stop drawn at the ramp's end value (0.10 for mu = 0.4, 0.02 for "
              "mu = 0) is a bound: the layer still flowed when the ramp ended.", ""]
    lines += runs.findings_section("threshold_findings.md")
    if document["failed"]:
        lines += ["Failed runs: " + ", ".join(document["failed"]), ""]
    lines += [f"Machine: {document['cpu']}, {document['jobs']} jobs, "
              f"{document['wall_seconds']:.0f} s wall, {cpu / 60:.1f} CPU minutes "
              f"({len(results)} runs).", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="validation/out/threshold")
    parser.add_argument("--cli", default="build/client/shearcell")
    parser.add_argument("--doc", default="docs/threshold.md")
    parser.add_argument("--figures", default=FIGURES)
    parser.add_argument("--analyze-only", action="store_true")
    parser.add_argument("--list", action="store_true", help="print the runs and their cost")
    parser.add_argument("--add", action="store_true",
                        help="keep the runs of OUT/results.json that are still in the study and "
                             "run only the others (and the retries they call for)")
    args = parser.parse_args()
    if args.list:
        pts = points(args.seeds)
        total = sum(cost(p) for p in pts)
        for p in sorted(pts, key=cost, reverse=True):
            print(f"{p['name']:>44} {cost(p):.3g}")
        print(f"{len(pts)} runs, {total:.3g} grain sqrt(m/P)")
        return 0
    os.makedirs(args.out, exist_ok=True)
    results_path = os.path.join(args.out, "results.json")
    if args.analyze_only:
        with open(results_path) as f:
            document = json.load(f)
    else:
        if not os.access(args.cli, os.X_OK):
            sys.exit(f"error: {args.cli} is not an executable; build first (make tools)")
        os.nice(10)  # the machine is shared: the runs (children) inherit it
        pts = points(args.seeds)
        kept, earlier_wall = [], 0.0
        if args.add:
            if os.path.exists(results_path):
                with open(results_path) as f:
                    earlier_wall = json.load(f)["wall_seconds"]
            names = {p["name"]: p for p in pts}
            # Every finished run of OUT whose scene is still one of the study's (or a retry),
            # read again from its directory, so that what extract() keeps can grow.
            for name in sorted(os.listdir(args.out)):
                directory = os.path.join(args.out, name)
                summary_path = os.path.join(directory, "summary.json")
                if not os.path.exists(summary_path):
                    continue
                p = names.get(name)
                if p is None and name.endswith("_hi"):
                    with open(os.path.join(directory, "scene.json")) as f:
                        sc = json.load(f)
                    seed, rate = sc["seed"], sc["run"]["protocol"]["rate"]
                    m = (sc["material"]["friction"], sc["material"]["restitution"])
                    cell = next(c for c, (n, L) in CELLS.items() if n == sc["grains"]["count"])
                    p = ramp_scene(m, cell, "down", rate, seed, retry=True)
                    if p["name"] != name:
                        p = None
                if p is None:
                    continue
                sc = {k: v for k, v in p.items() if k != "study"}
                with open(os.path.join(directory, "scene.json")) as f:
                    if json.load(f) != sc:
                        continue  # the scene changed: run it again
                with open(summary_path) as f:
                    kept.append(extract(p, directory, json.load(f)))
            print(f"keeping {len(kept)} runs of {args.out}", flush=True)
        done = {r["name"] for r in kept}
        document = run_all(args, [p for p in pts if p["name"] not in done])
        # The retries of down-ramps whose packing held the high S/P.
        more = [p for p in retries(kept + document["results"]) if p["name"] not in done]
        if more:
            print(f"retrying {len(more)} down-ramps from a higher S/P", flush=True)
            again = run_all(args, more)
            document["results"] += again["results"]
            document["failed"] += again["failed"]
            document["wall_seconds"] += again["wall_seconds"]
        document["results"] = kept + document["results"]
        document["wall_seconds"] += earlier_wall
        with open(results_path, "w") as f:
            json.dump(document, f)
    write_doc(args.doc, document, args.figures)
    print(open(args.doc).read())
    return 1 if document["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
