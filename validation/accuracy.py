#!/usr/bin/env python3
"""The speed/accuracy map of the standard scene: CPU seconds to a trusted answer (mu* known to
+-0.005 by an honest error) against the deviation of mu* and nu from the most accurate
setting, for the time step, the integrator, kappa, the system size, the averaging strain and
the diagnostics.

  validation/accuracy.py [--jobs N] [--out DIR] [--cli PATH] [--analyze-only]

Every point is the standard scene (mu = 0.4, e = 0.1, polydispersity 0.2, loose preparation)
run with `shearcell simulate` until mu* is known to TARGET_ERROR on the steady part
(run.target_error; the reference to REFERENCE_TARGET_ERROR), or to the strain cap. The
reference of each I_g is gear3 at dt = tau_c/200 with kappa = 1e4 and H ~ 26 d; each other
point changes one setting. The averaging strain is read off the reference runs' time series
(means over shorter steady windows against the whole steady mean), so it costs no run.
Writes OUT/<point>/ (the runner's files), docs/accuracy-results.json, docs/accuracy.md and
docs/figures/accuracy.png. Standard library, plus matplotlib for the figure when present.
"""
import argparse
import concurrent.futures
import json
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sweep import run_point  # noqa: E402  (the sweep's runner: one scene, its summary)

REFERENCE = {"integrator": "gear3", "time_step": 0.005, "kappa": 1e4, "grains": 1000,
             "length": 40, "diagnostics": True, "preset": None, "seed": 1}
# (I_g, what changes). The reference of each I_g is listed first.
PLAN = [
    (0.1, {}),
    (0.1, {"time_step": 0.01}),
    (0.1, {"time_step": 0.02}),
    (0.1, {"time_step": 0.05}),
    # gear3 at dt = 0.1 tau_c blew up in the map of docs/accuracy.md; the scene reader now
    # refuses it (above 1.25 times gear3's measured limit at e = 0.1: physical_limits.h).
    (0.1, {"integrator": "velocity_verlet", "time_step": 0.01}),
    (0.1, {"integrator": "velocity_verlet", "time_step": 0.05}),
    (0.1, {"kappa": 1e2, "time_step": 0.01}),
    (0.1, {"kappa": 1e3, "time_step": 0.01}),
    (0.1, {"kappa": 1e5, "time_step": 0.01}),
    (0.1, {"grains": 160, "length": 16, "time_step": 0.01}),   # H ~ 10 d
    (0.1, {"grains": 4000, "length": 80, "time_step": 0.01}),  # H ~ 52 d
    (0.1, {"diagnostics": False, "time_step": 0.01}),
    (0.3, {}),
    (0.3, {"time_step": 0.01}),
    (0.3, {"time_step": 0.05}),
    (0.01, {}),
    (0.01, {"time_step": 0.05}),
] + [
    # The other settings at the other I_g too, and the thickest layer (H ~ 78 d).
    (0.01, {"integrator": "velocity_verlet", "time_step": 0.01}),
    (0.01, {"kappa": 1e3, "time_step": 0.01}),
    (0.3, {"integrator": "velocity_verlet", "time_step": 0.01}),
    (0.3, {"kappa": 1e3, "time_step": 0.01}),
    (0.3, {"kappa": 1e5, "time_step": 0.01}),
    (0.3, {"grains": 160, "length": 16, "time_step": 0.01}),
    (0.3, {"grains": 4000, "length": 80, "time_step": 0.01}),
    (0.1, {"grains": 9000, "length": 120, "time_step": 0.01}),  # H ~ 78 d
] + [
    # Every setting at every I_g: kappa 1e2 to 1e5, diagnostics off, H ~ 10, 52 and 78 d, and
    # the largest stable time step of velocity Verlet (docs/stability.md: 0.0875 tau_c).
    (0.01, {"kappa": 1e2, "time_step": 0.01}),
    (0.01, {"kappa": 1e5, "time_step": 0.01}),
    (0.3, {"kappa": 1e2, "time_step": 0.01}),
    (0.01, {"time_step": 0.01}),
    (0.01, {"diagnostics": False, "time_step": 0.01}),
    (0.3, {"diagnostics": False, "time_step": 0.01}),
    (0.01, {"grains": 160, "length": 16, "time_step": 0.01}),
    (0.01, {"grains": 4000, "length": 80, "time_step": 0.01}),
    (0.01, {"grains": 9000, "length": 120, "time_step": 0.01}),
    (0.3, {"grains": 9000, "length": 120, "time_step": 0.01}),
] + [(i, {"integrator": "velocity_verlet", "time_step": 0.08}) for i in (0.01, 0.1, 0.3)] + [
    (i, {"preset": p}) for p in ("fast", "balanced", "paper") for i in (0.01, 0.1, 0.3)] + [
    # Other seeds of the same settings: the run-to-run scatter that a deviation must exceed
    # to mean anything (the jackknife errors miss the slow excursions of a 26 d layer).
    (i, {"seed": k, **c}) for k in (2, 3) for i, c in ((0.01, {}), (0.1, {}),
                                                        (0.1, {"time_step": 0.01}), (0.3, {}))]
# The time to a trusted answer (issue 17): until mu* is known to +-0.005, the reference of
# each I_g to +-0.0025 so that a deviation is mostly the setting's. The caps: a strain costs
# 10 times the steps at I_g = 0.01 (gear3 at tau_c/200: about 15 CPU s a strain there).
TARGET_ERROR = 0.005
REFERENCE_TARGET_ERROR = 0.0025
MAX_STRAIN = {0.01: 15, 0.1: 60, 0.3: 60}
REFERENCE_MAX_STRAIN = {0.01: 30, 0.1: 120, 0.3: 120}
WINDOWS = [1, 2.5, 5]  # averaging strains read off the reference runs


def setting(changes):
    s = dict(REFERENCE)
    s.update(changes)
    return s


def point_name(inertial_number, s):
    seed = "" if s["seed"] == 1 else f"_seed{s['seed']}"
    if s["preset"]:
        return f"I{inertial_number:g}_preset_{s['preset']}{seed}"
    parts = [f"I{inertial_number:g}", s["integrator"], f"dt{s['time_step']:g}",
             f"k{s['kappa']:g}", f"n{s['grains']}"]
    if not s["diagnostics"]:
        parts.append("nodiag")
    return "_".join(parts) + seed


def scene(inertial_number, s, base_seed):
    point = {
        "schema": "shearcell/scene/v1",
        "name": point_name(inertial_number, s),
        "seed": base_seed + s["seed"] - 1,
        "grains": {"count": s["grains"], "polydispersity": 0.2},
        "cell": {"length": s["length"]},
        "material": {"friction": 0.4, "restitution": 0.1, "kappa": s["kappa"]},
        "control": {"pressure": 1, "inertial_number": inertial_number},
        "preparation": {"kind": "loose"},
        "run": {"shear_strain": MAX_STRAIN[inertial_number], "sample_every_strain": 0.05},
    }
    if s["preset"]:  # the preset alone decides the numerics, the averaging and diagnostics
        point["accuracy"] = s["preset"]
        return point
    point["numerics"] = {"integrator": s["integrator"], "time_step": s["time_step"]}
    reference = s == REFERENCE
    point["run"]["target_error"] = {"friction": REFERENCE_TARGET_ERROR if reference
                                    else TARGET_ERROR}
    if reference:
        point["run"]["shear_strain"] = REFERENCE_MAX_STRAIN[inertial_number]
    if not s["diagnostics"]:  # no profiles, no bulk mu*: the walls' is all there is
        point["run"]["steady_strain"] = 10
        del point["run"]["target_error"]
    point["observables"] = {"profiles": s["diagnostics"], "network": s["diagnostics"]}
    return point


def bulk(summary, key, wall=False):
    """The central layer's value and error; with `wall`, the wall's (friction only)."""
    o = summary.get("observables") or {}
    v = ((o.get("wall") if wall else o.get("bulk")) or {}).get(key) or {}
    return v.get("value"), v.get("error")


def window_errors(directory):
    """Deviation of mu* and nu averaged over shorter steady windows from the steady mean:
    the rms over all disjoint windows of each length, from the time series' instantaneous
    central-layer values."""
    path = os.path.join(directory, "timeseries.csv")
    with open(path) as f:
        header = f.readline().strip().split(",")
        rows = [line.strip().split(",") for line in f]
    col = {name.split("[")[0]: k for k, name in enumerate(header)}
    steady = [r for r in rows if r[col["phase"]] == "shear" and r[col["steady"]] == "steady"]
    if len(steady) < 20:
        return {}
    strain = [float(r[col["shear_strain"]]) for r in steady]
    out = {}
    for key, column in (("friction", "bulk_friction"), ("solid_fraction", "bulk_solid_fraction")):
        values = [float(r[col[column]]) for r in steady]
        whole = statistics.fmean(values)
        for w in WINDOWS:
            means, start, chunk = [], strain[0], []
            for s, v in zip(strain, values):
                if s - start >= w and chunk:
                    means.append(statistics.fmean(chunk))
                    start, chunk = s, []
                chunk.append(v)
            if len(means) >= 2:
                rms = math.sqrt(statistics.fmean([(m - whole) ** 2 for m in means]))
                out.setdefault(str(w), {})[key] = {"rms_deviation": rms, "windows": len(means)}
    return out


def analyze(points, wall_seconds):
    by_i = {}
    for name, p in points.items():
        by_i.setdefault(p["inertial_number"], []).append(p)
    rows = []
    for inertial_number, group in sorted(by_i.items()):
        ref = next((p for p in group if p["setting"] == REFERENCE), None)
        if ref is None:
            continue
        nu_ref, nu_ref_err = bulk(ref["summary"], "solid_fraction")
        for p in sorted(group, key=lambda q: -q["summary"]["cpu_seconds"]):
            mu, mu_err = bulk(p["summary"], "friction")
            nu, nu_err = bulk(p["summary"], "solid_fraction")
            if mu is None:  # no profiles, no bulk: compare the walls' friction instead
                mu, mu_err = bulk(p["summary"], "friction", wall=True)
                mu_ref, mu_ref_err = bulk(ref["summary"], "friction", wall=True)
            else:
                mu_ref, mu_ref_err = bulk(ref["summary"], "friction")
            row = {"inertial_number": inertial_number, "name": p["name"],
                   "setting": p["setting"], "reference": p is ref,
                   "cpu_seconds": p["summary"]["cpu_seconds"],
                   "verdict": p["summary"]["steady_state"]["verdict"],
                   "stop_reason": p["summary"].get("stop_reason"),
                   "strain": p["summary"]["shear_strain"],
                   "friction": mu, "friction_error": mu_err,
                   "solid_fraction": nu, "solid_fraction_error": nu_err}
            if p is not ref and None not in (mu, mu_ref):
                row["friction_deviation"] = mu - mu_ref
                row["friction_deviation_error"] = (math.hypot(mu_err, mu_ref_err) if None not in
                                                   (mu_err, mu_ref_err) else None)
            if p is not ref and None not in (nu, nu_ref):
                row["solid_fraction_deviation"] = nu - nu_ref
                row["solid_fraction_deviation_error"] = (math.hypot(nu_err, nu_ref_err) if None not
                                                         in (nu_err, nu_ref_err) else None)
            rows.append(row)
        ref["windows"] = window_errors(ref["directory"])
    windows = {str(i): p["windows"] for i, group in by_i.items() for p in group if "windows" in p}
    return rows, windows


def changed(s):
    diff = {k: v for k, v in s.items() if REFERENCE.get(k) != v}
    if not diff:
        return "reference"
    text = []
    for k, v in diff.items():
        if k == "time_step":
            text.append(f"dt = {v:g} tau_c")
        elif k == "kappa":
            text.append(f"kappa = {v:g}")
        elif k == "grains":
            text.append(f"n = {v}")
        elif k == "diagnostics":
            text.append("no diagnostics (wall mu* only)")
        elif k == "preset":
            text.append(f"**accuracy: {v}**")
        elif k == "seed":
            text.append(f"seed {v}")
        elif k != "length":
            text.append(str(v))
    return ", ".join(text)


def write_doc(rows, windows, wall_seconds, figure, failures):
    def fmt(x, e, digits=4):
        if x is None:
            return "n/a"
        return f"{x:.{digits}f} ± {e:.{digits}f}" if e is not None else f"{x:.{digits}f} ± ?"

    lines = ["# Speed and accuracy", "",
             "What each numerical setting costs and what it does to the bulk friction mu* and "
             "solid fraction nu of the standard scene (mu = 0.4, e = 0.1, polydispersity 0.2, "
             "P = 1, loose preparation). Each point ran with `shearcell simulate` until its mu* "
             f"was known to ±{TARGET_ERROR:g} on the steady part (`run.target_error`; the "
             f"reference to ±{REFERENCE_TARGET_ERROR:g}), or to the strain cap "
             f"({MAX_STRAIN[0.01]} at I_g = 0.01, {MAX_STRAIN[0.1]} above; *cap* after the "
             "strain: the target was not reached); the presets with their own criteria, and "
             "the points without diagnostics steady over 10 strain (their wall mu* has no "
             "target). The cost is the run's CPU seconds from the random deposit to that answer "
             "(preparation included): the time to a trusted answer. The deviation is from the "
             "reference of the same I_g (gear3, dt = tau_c/200, kappa = 1e4, H ~ 26 d, 1000 "
             "grains), with the errors of both combined. The errors are the steady part's "
             "statistical inefficiency (core/statistics.h); `± ?` where the run is too short "
             "to estimate one. The errors of nu can be too small by up to a third where slow "
             "modes are longer than the run (docs/coverage.md, Slow modes): the seed scatter "
             "below is the check.", "",
             "Regenerate: `make accuracy` (validation/accuracy.py; "
             f"this run took {wall_seconds / 60:.0f} min wall time on a shared 2-core machine, "
             "where CPU seconds are the robust measure).", ""]
    if figure:
        lines += [f"![cost against deviation]({figure})", ""]
    lines += ["| I_g | setting | CPU s | strain | mu* | dev. mu* | nu | dev. nu |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dev_mu = fmt(r.get("friction_deviation"), r.get("friction_deviation_error"))
        dev_nu = fmt(r.get("solid_fraction_deviation"), r.get("solid_fraction_deviation_error"))
        if r["reference"]:
            dev_mu = dev_nu = "—"
        lines.append(f"| {r['inertial_number']:g} | {changed(r['setting'])} | "
                     f"{r['cpu_seconds']:.0f} | {r['strain']:.1f}"
                     f"{'' if r['verdict'] == 'steady' else ' (' + r['verdict'] + ')'}"
                     f"{' cap' if r.get('stop_reason') == 'shear_strain' else ''} | "
                     f"{fmt(r['friction'], r['friction_error'])} | {dev_mu} | "
                     f"{fmt(r['solid_fraction'], r['solid_fraction_error'])} | {dev_nu} |")
    for f in failures:
        lines.append(f"| {f['inertial_number']:g} | {changed(f['setting'])} | — | — | "
                     f"failed: {f['message'].split('. Likely cause')[0]} (the guard) | | | |")
    # Seed scatter: the same setting from other random deposits.
    groups = {}
    for r in rows:
        key = (r["inertial_number"], json.dumps({k: v for k, v in r["setting"].items()
                                                 if k != "seed"}, sort_keys=True))
        groups.setdefault(key, []).append(r)
    scatter = [(k, g) for k, g in groups.items() if len(g) >= 3]
    if scatter:
        lines += ["", "## Seed scatter", "",
                  "The same setting from three random deposits (seeds 1-3): the spread a "
                  "deviation above must exceed to mean anything, and the check of one run's "
                  "error: it includes the sample-to-sample scatter, which no time average of "
                  "one sample can see.",
                  "", "| I_g | setting | mu* (three seeds) | sd mu* | nu | sd nu |",
                  "|---|---|---|---|---|---|"]
        for (i, _), g in sorted(scatter):
            mus = [r["friction"] for r in g if r["friction"] is not None]
            nus = [r["solid_fraction"] for r in g if r["solid_fraction"] is not None]
            setting_text = changed(dict(g[0]["setting"], seed=1))
            lines.append(f"| {i:g} | {setting_text} | {', '.join(f'{m:.4f}' for m in mus)} | "
                         f"{statistics.stdev(mus):.4f} | {statistics.fmean(nus):.4f} | "
                         f"{statistics.stdev(nus):.4f} |")
    findings = os.path.join(os.path.dirname(os.path.abspath(__file__)), "accuracy_findings.md")
    if os.path.exists(findings):
        with open(findings) as f:
            lines += ["", f.read().rstrip()]
    lines += ["", "## Averaging strain", "",
              "The rms deviation of means over shorter steady windows from the reference run's "
              "whole steady mean (disjoint windows of the time series' instantaneous central-layer "
              "values): what averaging over less strain costs in accuracy, at no extra run.", "",
              "| I_g | window strain | rms dev. mu* | rms dev. nu | windows |", "|---|---|---|---|---|"]
    for i, by_w in sorted(windows.items(), key=lambda kv: float(kv[0])):
        for w, v in sorted(by_w.items(), key=lambda kv: float(kv[0])):
            mu, nu = v.get("friction", {}), v.get("solid_fraction", {})
            lines.append(f"| {float(i):g} | {w} | {mu.get('rms_deviation', float('nan')):.4f} | "
                         f"{nu.get('rms_deviation', float('nan')):.4f} | {mu.get('windows', 0)} |")
    return "\n".join(lines) + "\n"


def plot(rows, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in ((axes[0], "friction", "|mu* - mu*_ref|"),
                           (axes[1], "solid_fraction", "|nu - nu_ref|")):
        for r in rows:
            if r["reference"] or f"{key}_deviation" not in r:
                continue
            ax.errorbar(r["cpu_seconds"], abs(r[f"{key}_deviation"]),
                        yerr=r[f"{key}_deviation_error"] or 0, fmt="o",
                        color={0.01: "C0", 0.1: "C1", 0.3: "C2"}.get(r["inertial_number"], "k"))
            ax.annotate(changed(r["setting"]), (r["cpu_seconds"], abs(r[f"{key}_deviation"])),
                        fontsize=6, xytext=(3, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel("CPU seconds to mu* +- 0.005")
        ax.set_ylabel(label)
    axes[0].set_title("I_g = 0.01 (blue), 0.1 (orange), 0.3 (green)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    return True


def load_point(out, inertial_number, s, sc, points, failures):
    """A finished point of OUT into points (or failures, for a run the guard stopped);
    False when OUT has none."""
    directory = os.path.join(out, sc["name"])
    try:
        with open(os.path.join(directory, "summary.json")) as f:
            summary = json.load(f)
    except OSError:
        return False
    if summary.get("status") == "failed":
        failures.append({"name": sc["name"], "inertial_number": inertial_number, "setting": s,
                         "message": "error: " + summary.get("error", "failed")})
    else:
        points[sc["name"]] = {"name": sc["name"], "inertial_number": inertial_number,
                              "setting": s, "summary": summary, "directory": directory}
    return True


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default="validation/out/accuracy")
    parser.add_argument("--cli", default="build/client/shearcell")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--analyze-only", action="store_true",
                        help="re-read OUT's finished points instead of running them")
    parser.add_argument("--resume", action="store_true",
                        help="run only the points OUT has no summary.json of yet (same binary!)")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    todo = []
    for inertial_number, changes in PLAN:
        s = setting(changes)
        todo.append((inertial_number, s, scene(inertial_number, s, args.seed)))
    points, failures = {}, []
    started = time.time()
    if args.analyze_only:
        for inertial_number, s, sc in todo:
            if not load_point(args.out, inertial_number, s, sc, points, failures):
                failures.append({"name": sc["name"], "inertial_number": inertial_number,
                                 "setting": s, "message": "no summary.json"})
    else:
        if not os.access(args.cli, os.X_OK):
            sys.exit(f"error: {args.cli} is not an executable; build first (make build)")
        if args.resume:
            todo = [t for t in todo if not load_point(args.out, *t, points, failures)]
        # Costly points first, so the pool stays busy to the end.
        todo.sort(key=lambda t: -t[1]["grains"] * math.sqrt(t[1]["kappa"])
                  / t[0] / t[1]["time_step"])
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            futures = {pool.submit(run_point, args.cli, args.out, sc): (i, s, sc)
                       for i, s, sc in todo}
            for future in concurrent.futures.as_completed(futures):
                inertial_number, s, sc = futures[future]
                name, result, log = future.result()
                if result is None:  # the blow-up guard, or a crash: said in the table
                    message = (log.strip().splitlines() or ["no output"])[-1]
                    failures.append({"name": name, "inertial_number": inertial_number,
                                     "setting": s, "message": message})
                    print(f"FAILED {name}: {message}", file=sys.stderr)
                    continue
                summary = result["summary"]
                points[name] = {"name": name, "inertial_number": inertial_number, "setting": s,
                                "summary": summary,
                                "directory": os.path.join(args.out, name)}
                mu, _ = bulk(summary, "friction")
                print(f"{name:>40}: {summary['steady_state']['verdict']:>9} "
                      f"strain {summary['shear_strain']:5.1f}  mu* = {mu}  "
                      f"{summary['cpu_seconds']:.0f} s CPU", flush=True)
    wall = 0 if args.analyze_only else time.time() - started
    if args.analyze_only or args.resume:  # the runs kept from before took their time too
        try:
            with open("docs/accuracy-results.json") as f:
                wall += json.load(f).get("wall_seconds", 0)
        except (OSError, ValueError):
            pass
    rows, windows = analyze(points, wall)
    os.makedirs("docs/figures", exist_ok=True)
    figure = "figures/accuracy.png" if plot(rows, "docs/figures/accuracy.png") else None
    with open("docs/accuracy-results.json", "w") as f:
        json.dump({"reference": REFERENCE, "rows": rows, "windows": windows,
                   "failed": failures, "wall_seconds": wall}, f, indent=1)
    with open("docs/accuracy.md", "w") as f:
        f.write(write_doc(rows, windows, wall, figure, failures))
    print(f"wrote docs/accuracy.md ({len(rows)} points, {len(failures)} failed)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
