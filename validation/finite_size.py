#!/usr/bin/env python3
"""Finite-size effects on mu* and nu: the cell length L at fixed height (H ~ 26 d, 25 L
grains) and the height at fixed L = 40 d, each at I_g = 0.01, 0.1 and 0.3 with several seeds,
run with `shearcell simulate` in parallel. Per cell it reports the seed mean of mu* and nu, the
scatter of the seeds (sample to sample, grain sizes included) and the median time-average
error, and the difference from the largest cell of its series. Writes OUT/results.json and
docs/finite-size.md.

  /usr/bin/python3 validation/finite_size.py [--seeds 3] [--jobs N] [--out DIR] [--cli PATH]
                                             [--analyze-only] [--add]

Numerics: the fast preset's Verlet at dt = tau_c / 25 (docs/accuracy.md: mu* about 0.01-0.02
below gear3 at tau_c / 100 at every size); what is measured is the difference between cells.
Standard library only."""
import argparse
import concurrent.futures
import json
import os
import re
import statistics
import sys
import time

import runs

INERTIAL_NUMBERS = [0.01, 0.1, 0.3]
LENGTHS = [20, 40, 80, 160]        # at 25 L grains: H ~ 26 d
HEIGHTS = [12.5, 50]               # grains per unit length at L = 40 (H ~ 13 and 52 d)
SHEAR_STRAIN = {0.01: 20.0, 0.1: 30.0, 0.3: 40.0}
# The law mu*(I) is stated against the I measured in the central layer, and a taller cell
# shears its centre faster at the same wall speed (I / I_g = 0.74 at H = 26 d, 0.84 at 52 d
# for I_g = 0.1). These cells take I_g so that their central I matches the H = 26 d cell's at
# I_g = 0.01, 0.1 and 0.3 (ratios read from a first run of the series above and from the
# sweep's H = 100 d point); the small remaining mismatch is corrected with the local slope.
MATCHED = {2000: {0.01: 0.0119, 0.1: 0.0886, 0.3: 0.2545},
           4000: {0.01: 0.0116, 0.1: 0.0828, 0.3: 0.241}}
REFERENCE_GRAINS = 1000             # the H ~ 26 d cell at L = 40 d whose I the others match


def cells():
    out = [{"series": "L", "length": L, "grains": 25 * L} for L in LENGTHS]
    out += [{"series": "H", "length": 40, "grains": int(g * 40)} for g in HEIGHTS]
    return out


def matched_points(seeds):
    """(grains, nominal I_g it stands for, I_g it runs at, seed) of the matched-I series."""
    return [(grains, nominal, ig, seed) for grains, by_ig in MATCHED.items()
            for nominal, ig in by_ig.items() for seed in range(1, seeds + 1)]


def scene(cell, inertial_number, seed, nominal=None):
    nominal = inertial_number if nominal is None else nominal
    tag = "" if nominal == inertial_number else "_matched"
    return {
        "schema": "shearcell/scene/v1",
        "name": f"fs_L{cell['length']}_n{cell['grains']}_I{inertial_number:g}{tag}_s{seed}",
        "seed": seed,
        "grains": {"count": cell["grains"], "polydispersity": 0.2},
        "cell": {"length": cell["length"]},
        "material": {"friction": 0.4, "restitution": 0.1, "kappa": 1e4},
        "control": {"pressure": 1, "inertial_number": inertial_number},
        "preparation": {"kind": "loose"},
        "numerics": {"integrator": "velocity_verlet", "time_step": 0.04},
        "observables": {"network": False},
        "run": {"shear_strain": SHEAR_STRAIN[nominal], "sample_every_strain": 0.05},
    }


def cell_stats(results, grains, length, ig):
    rows = [r for r in results if r["scene"]["grains"]["count"] == grains
            and r["scene"]["cell"]["length"] == length
            and r["scene"]["control"]["inertial_number"] == ig]
    out = {"runs": len(rows),
           "steady": sum(r["summary"]["steady_state"]["verdict"] == "steady" for r in rows),
           "height": statistics.fmean(r["summary"]["observables"]["height"]["value"] for r in rows)
           if rows else float("nan")}
    for key in ("friction", "solid_fraction", "inertial_number"):
        values = [r["summary"]["observables"]["bulk"][key]["value"] for r in rows]
        errors = [r["summary"]["observables"]["bulk"][key]["error"] for r in rows
                  if r["summary"]["observables"]["bulk"][key]["error"] is not None]
        out[key] = {
            "mean": statistics.fmean(values) if values else float("nan"),
            "scatter": statistics.stdev(values) if len(values) > 1 else float("nan"),
            # The error of the seed mean: the seeds' own scatter over sqrt(n).
            "error_of_mean": (statistics.stdev(values) / len(values) ** 0.5
                              if len(values) > 1 else float("nan")),
            "median_time_error": statistics.median(errors) if errors else None,
        }
    return out


def quadratic(xs, ys):
    """The parabola through three points, as a function and its derivative (Lagrange form)."""
    def value(x):
        total = 0.0
        for i in range(3):
            term = ys[i]
            for j in range(3):
                if j != i:
                    term *= (x - xs[j]) / (xs[i] - xs[j])
            total += term
        return total

    def slope(x, h=1e-6):
        return (value(x + h) - value(x - h)) / (2 * h)
    return value, slope


def curve(results, grains, key):
    """mu*(I) or nu(I) of one L = 40 d cell from its seed means at I_g = 0.01, 0.1, 0.3."""
    stats = [cell_stats(results, grains, 40, ig) for ig in INERTIAL_NUMBERS]
    if any(not s["runs"] for s in stats):
        return None
    return quadratic([s["inertial_number"]["mean"] for s in stats],
                     [s[key]["mean"] for s in stats])


def same_inertial_number_rows(results):
    """Per nominal I_g, mu* and nu of each height at the reference cell's measured I: the
    matched cells directly (their small I mismatch corrected with the reference curve's slope),
    the others from the parabola through their own three points."""
    rows = []
    for nominal in INERTIAL_NUMBERS:
        ref = cell_stats(results, REFERENCE_GRAINS, 40, nominal)
        if not ref["runs"]:
            continue
        i_ref = ref["inertial_number"]["mean"]
        candidates = [(g, "parabola", nominal) for g in (500, 2000)]
        candidates += [(g, "matched", by_ig[nominal]) for g, by_ig in MATCHED.items()
                       if nominal in by_ig]
        candidates.append((REFERENCE_GRAINS, "reference", nominal))
        for grains, how, ig in candidates:
            s = cell_stats(results, grains, 40, ig)
            if not s["runs"]:
                continue
            row = {"nominal": nominal, "grains": grains, "how": how, "ig": ig,
                   "height": s["height"], "runs": s["runs"], "steady": s["steady"],
                   "I": s["inertial_number"]}
            for key in ("friction", "solid_fraction"):
                if how == "parabola":
                    own = curve(results, grains, key)
                    if own is None:
                        break
                    row[key] = {"at_ref": own[0](i_ref), "error": None}
                    own_i = [cell_stats(results, grains, 40, g)["inertial_number"]["mean"]
                             for g in INERTIAL_NUMBERS]
                    if not min(own_i) <= i_ref <= max(own_i):
                        row["how"] = "parabola, extrapolated"
                else:
                    ref_curve = curve(results, REFERENCE_GRAINS, key)
                    correction = 0.0 if how == "reference" or ref_curve is None else \
                        ref_curve[1](i_ref) * (i_ref - s["inertial_number"]["mean"])
                    row[key] = {"at_ref": s[key]["mean"] + correction,
                                "error": s[key]["error_of_mean"], "correction": correction}
            else:
                rows.append(row)
    for row in rows:
        ref = next(r for r in rows if r["nominal"] == row["nominal"] and r["how"] == "reference")
        for key in ("friction", "solid_fraction"):
            row[key]["delta"] = row[key]["at_ref"] - ref[key]["at_ref"]
    return rows


def same_inertial_number_table(results):
    rows = same_inertial_number_rows(results)
    if not rows:
        return []
    lines = ["## At the same measured I", "",
             "The friction and dilatancy laws are stated against the I measured in the central "
             "layer (as in the paper and docs/validation.md), and the cells above differ in "
             "that I at the same I_g. Here each height is read at the measured I of the "
             f"H ≈ 26 d cell ({REFERENCE_GRAINS} grains, L = 40 d): *matched* cells ran at an "
             "I_g chosen to give that I, their remaining mismatch corrected with the reference "
             "cell's local slope (the column *corr.*); *parabola* rows are read from the "
             "parabola through that cell's own three points (no error given). Δ: minus the "
             "reference.", "",
             "| I_g (ref.) | H [d] | grains | how | I_g run | steady | I (mean ± e) | "
             "mu* at ref. I | corr. | Δ mu* | nu at ref. I | Δ nu |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def at(key, digits=4):
            v = r[key]
            text = f"{v['at_ref']:.{digits}f}"
            return text if v["error"] is None else f"{text} ± {v['error']:.{digits}f}"
        corr = r["friction"].get("correction")
        lines.append(
            f"| {r['nominal']:g} | {r['height']:.1f} | {r['grains']} | {r['how']} | "
            f"{r['ig']:g} | {r['steady']}/{r['runs']} | "
            f"{r['I']['mean']:.4f} ± {r['I']['error_of_mean']:.4f} | {at('friction')} | "
            f"{'-' if corr is None else f'{corr:+.4f}'} | {r['friction']['delta']:+.4f} | "
            f"{at('solid_fraction')} | {r['solid_fraction']['delta']:+.4f} |")
    return lines + [""]


def write_doc(path, results, document):
    lines = ["# Finite size: mu* and nu against the cell", "",
             "Generated by `validation/finite_size.py` (`make finite-size`) from "
             f"{document['seeds']} seeds per cell and I_g; 400 grains per 16 d² of cell, "
             "mu = 0.4, e = 0.1, kappa = 1e4, Verlet at tau_c/25, sheared to strain 20, 30 "
             "and 40 at I_g = 0.01, 0.1, 0.3 and averaged over the steady part its monitor "
             "found (or provisionally where it found none). *mean ± e*: the seed mean and its "
             "error from the seeds' scatter (sample to sample, grain sizes included); "
             "*time error*: the median error a single run prints; *Δ*: the mean minus the "
             "largest cell's of the same series.", ""]
    for series, label in (("L", "cell length L at H ≈ 26 d"), ("H", "height at L = 40 d")):
        lines += [f"## Against the {label}", "",
                  "| I_g | L [d] | grains | H [d] | steady | mu* (mean ± e) | Δ mu* | "
                  "time error mu* | nu (mean ± e) | Δ nu | time error nu |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        group = [c for c in cells() if c["series"] == series or (series == "H" and
                                                                 c["length"] == 40 and
                                                                 c["grains"] == 1000)]
        group.sort(key=lambda c: (c["length"], c["grains"]))
        largest = group[-1]
        for ig in INERTIAL_NUMBERS:
            ref = cell_stats(results, largest["grains"], largest["length"], ig)
            for c in group:
                s = cell_stats(results, c["grains"], c["length"], ig)
                if not s["runs"]:
                    continue
                mu, nu = s["friction"], s["solid_fraction"]
                fmt = lambda v, d=4: "-" if v is None else f"{v:.{d}f}"
                lines.append(
                    f"| {ig:g} | {c['length']} | {c['grains']} | {s['height']:.1f} | "
                    f"{s['steady']}/{s['runs']} | {mu['mean']:.4f} ± {mu['error_of_mean']:.4f} | "
                    f"{mu['mean'] - ref['friction']['mean']:+.4f} | {fmt(mu['median_time_error'])} | "
                    f"{nu['mean']:.4f} ± {nu['error_of_mean']:.4f} | "
                    f"{nu['mean'] - ref['solid_fraction']['mean']:+.4f} | "
                    f"{fmt(nu['median_time_error'])} |")
        lines.append("")
    lines += same_inertial_number_table(results)
    lines += runs.findings_section("finite_size_findings.md")
    lines += [f"Machine: {document['cpu']}, {document['jobs']} jobs, "
              f"{document['wall_seconds']:.0f} s wall, "
              f"{sum(r['summary']['cpu_seconds'] for r in results) / 60:.1f} CPU minutes.", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default="validation/out/finite_size")
    parser.add_argument("--cli", default="build/client/shearcell")
    parser.add_argument("--doc", default="docs/finite-size.md")
    parser.add_argument("--analyze-only", action="store_true")
    parser.add_argument("--only", metavar="REGEX",
                        help="run only the scenes whose name matches (with --out elsewhere, "
                             "a part of the study; the doc is then not written)")
    parser.add_argument("--add", action="store_true",
                        help="keep the runs of OUT/results.json whose scene is unchanged and "
                             "run only the others")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    results_path = os.path.join(args.out, "results.json")
    if args.analyze_only:
        with open(results_path) as f:
            document = json.load(f)
    else:
        if not os.access(args.cli, os.X_OK):
            sys.exit(f"error: {args.cli} is not an executable; build first (make build)")
        points = [scene(c, ig, s) for c in cells() for ig in INERTIAL_NUMBERS
                  for s in range(1, args.seeds + 1)]
        points += [scene({"length": 40, "grains": grains}, ig, seed, nominal)
                   for grains, nominal, ig, seed in matched_points(args.seeds)]
        if args.only:
            points = [p for p in points if re.search(args.only, p["name"])]
        kept, earlier_wall = [], 0.0
        if args.add and os.path.exists(results_path):
            with open(results_path) as f:
                earlier = json.load(f)
            kept = [r for r in earlier["results"] if r["scene"] in points]
            earlier_wall = earlier["wall_seconds"]
            done = [r["scene"]["name"] for r in kept]
            points = [p for p in points if p["name"] not in done]
            print(f"keeping {len(kept)} runs from {results_path}, running {len(points)}")
        # The costly ones first (grains times steps), so the pool stays busy to the end.
        points.sort(key=lambda p: -p["grains"]["count"] * p["run"]["shear_strain"]
                    / p["control"]["inertial_number"])
        started = time.time()
        results, failed = list(kept), []
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            futures = {pool.submit(runs.simulate, args.cli, args.out, p): p for p in points}
            for future in concurrent.futures.as_completed(futures):
                point = futures[future]
                _, summary, log = future.result()
                if summary is None:
                    failed.append(point["name"])
                    print(f"FAILED {point['name']}:\n{log}", file=sys.stderr)
                    continue
                results.append({"scene": point, "summary": summary})
                bulk = summary["observables"]["bulk"]
                print(f"{point['name']:>28}: {summary['steady_state']['verdict']:>9} "
                      f"mu* = {bulk['friction']['value']:.4f} nu = "
                      f"{bulk['solid_fraction']['value']:.4f} {summary['cpu_seconds']:.0f} s CPU",
                      flush=True)
        document = {"seeds": args.seeds, "jobs": args.jobs, "cpu": runs.cpu_model(),
                    "wall_seconds": earlier_wall + time.time() - started, "results": results, "failed": failed}
        with open(results_path, "w") as f:
            json.dump(document, f, indent=1)
    if args.only:
        print(f"--only: {len(document['results'])} runs in {results_path}; {args.doc} not written")
        return
    write_doc(args.doc, document["results"], document)
    print(open(args.doc).read())
    return 1 if document["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
