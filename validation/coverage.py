#!/usr/bin/env python3
"""Measures whether shearcell's error bars are honest: replicas of one small scene, run with
`shearcell simulate` in parallel, at I_g = 0.01, 0.1 and 0.3. The replicas share the seed (so
the grain sizes and the deposit) and differ in their time step by a relative 1e-6 r: nothing
measurable for the physics (dt's bias goes as dt^2), but the dynamics being chaotic, their
trajectories are independent after a few strain. So their scatter is the error of a time
average, which is what summary.json's errors state. --seeds gives each replica its own seed
instead: then the replicas also differ in their grain sizes, a sample-to-sample scatter that
no time average of one sample can see (docs/coverage.md, Findings). For
mu*, nu and I (summary.json observables.bulk) it counts how often a replica's value lies within
one and within two of its own reported errors of the replicas' mean. For honest Gaussian errors
those fractions are 0.683 and 0.954 (the replica mean's own scatter, 1/sqrt(n) of one replica's,
raises them slightly: the deviation from the mean of n has variance (1 - 1/n) sigma^2).

Pass (the issue's bounds): within one error 0.60-0.76 and within two at least 0.90, for every
observable and I_g. Replicas whose error is null (too short to estimate) are counted apart and
fail the check when they are more than a tenth. Writes OUT/results.json and docs/coverage.md.

  /usr/bin/python3 validation/coverage.py [--replicas 30] [--jobs N] [--out DIR] [--cli PATH]
                                          [--analyze-only]

Standard library only."""
import argparse
import concurrent.futures
import json
import math
import os
import random
import statistics
import sys
import time

import runs

INERTIAL_NUMBERS = [0.01, 0.1, 0.3]
OBSERVABLES = [("friction", "mu*"), ("solid_fraction", "nu"), ("inertial_number", "I")]
# Not judged, shown as a diagnostic: the layer height, whose replicas differ by more than its
# time-average error because the seed also draws the grain sizes (total grain area).
DIAGNOSTICS = [("height", "H")]
# Strain per replica: the errors need about 50 correlation times of steady data (statistics.h)
# and the verdict 10 effective samples of every series: H decorrelates over about 0.3 strain at
# I_g = 0.1 but 2 strain at I_g = 0.3 in this cell. A strain costs 10 times the steps at
# I_g = 0.01 than at 0.1.
SHEAR_STRAIN = {0.01: 30.0, 0.1: 60.0, 0.3: 120.0}


def scene(inertial_number, replica, seeds, strain=None):
    """400 grains, L = 20 d (H ~ 21 d), mu = 0.4, e = 0.1, kappa = 1e4, the fast preset's
    integrator (Verlet, dt = tau_c / 25): what is measured is the error bar, not dt's bias."""
    return {
        "schema": "shearcell/scene/v1",
        "name": f"coverage_I{inertial_number:g}_{'s' if seeds else 'r'}{replica}",
        "seed": replica if seeds else 1,
        "grains": {"count": 400, "polydispersity": 0.2},
        "cell": {"length": 20},
        "material": {"friction": 0.4, "restitution": 0.1, "kappa": 1e4},
        "control": {"pressure": 1, "inertial_number": inertial_number},
        "preparation": {"kind": "loose"},
        "numerics": {"integrator": "velocity_verlet",
                     "time_step": 0.04 if seeds else 0.04 * (1 + 1e-6 * replica)},
        "observables": {"network": False},
        "run": {"shear_strain": strain or SHEAR_STRAIN[inertial_number], "sample_every_strain": 0.05},
    }


def coverage(values, errors):
    """Fractions of the replicas that print an error lying within 1 and 2 of it of their mean.
    What is judged is the claim "value +- error": a replica that prints no error (its steady
    part too short to tell it) claims nothing, and its value, averaged over whatever part it
    had, is left out of the mean and the scatter too (it is counted, and a cell with more than
    a tenth of such replicas fails). The scatter of all replicas is kept beside it."""
    pairs = [(v, e) for v, e in zip(values, errors) if e is not None]
    if len(pairs) < 2:
        return None
    mean = statistics.fmean(v for v, _ in pairs)
    one = sum(abs(v - mean) <= e for v, e in pairs) / len(pairs)
    two = sum(abs(v - mean) <= 2 * e for v, e in pairs) / len(pairs)
    scatter = statistics.stdev(v for v, _ in pairs)
    median_error = statistics.median(e for _, e in pairs)
    return {"within_one": one, "within_two": two, "scatter": scatter,
            "scatter_all": statistics.stdev(values),
            "median_error": median_error, "ratio": median_error / scatter if scatter else None,
            "mean": mean, "with_error": len(pairs), "replicas": len(values)}


COMBINED_K = 4  # replicas per combined claim (docs/coverage.md, "Replicas combined")


def t_cdf_3(t):
    """Student's t distribution's CDF with 3 degrees of freedom (closed form)."""
    x = t / math.sqrt(3)
    return 0.5 + (x / (1 + x * x) + math.atan(x)) / math.pi


def t_quantile_3(p):
    lo, hi = 0.0, 100.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if t_cdf_3(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


def combined_coverage(values, k=COMBINED_K):
    """How often the claim a sweep with "replicas": k prints (mean +- s / sqrt(k), k - 1 degrees
    of freedom; client/sweep.cc, stats::combine_replicas) covers the truth, over every k-subset
    of the replicas: the truth is the mean of the other n - k, whose own error widens the
    interval by sqrt(1 + k / (n - k)). Fractions within the 68.3% and 95.4% t intervals; the
    subsets overlap; on sets of 30 Gaussian values the fractions average 0.685 and 0.959 and
    scatter by 0.018 from set to set. Beyond 30000 subsets, 30000 drawn at random (seed 1)."""
    import itertools
    assert k == 4, "t quantiles are those of 3 degrees of freedom"
    n = len(values)
    if n < 2 * k:
        return None
    t1, t2 = t_quantile_3(0.5 + 0.6827 / 2), t_quantile_3(0.5 + 0.9545 / 2)
    total = sum(values)
    one = two = count = 0
    errors = []
    if math.comb(n, k) <= 30000:
        groups = itertools.combinations(range(n), k)
    else:
        rng = random.Random(1)
        groups = (rng.sample(range(n), k) for _ in range(30000))
    for group in groups:
        g = [values[i] for i in group]
        mean = sum(g) / k
        error = statistics.stdev(g) / math.sqrt(k)
        others = (total - sum(g)) / (n - k)
        width = error * math.sqrt(1 + k / (n - k))
        one += abs(mean - others) <= t1 * width
        two += abs(mean - others) <= t2 * width
        count += 1
        errors.append(error)
    return {"within_one": one / count, "within_two": two / count, "groups": count,
            "median_error": statistics.median(errors), "k": k, "replicas": n}


def analyze(results):
    table = {}
    for ig in INERTIAL_NUMBERS:
        summaries = [r for r in results if r["scene"]["control"]["inertial_number"] == ig]
        row = {"replicas": len(summaries),
               "steady": sum(s["summary"]["steady_state"]["verdict"] == "steady" for s in summaries),
               "cpu_seconds": sum(s["summary"]["cpu_seconds"] for s in summaries)}
        for key, _ in OBSERVABLES + DIAGNOSTICS:
            values, errors = [], []
            for s in summaries:
                observed = s["summary"]["observables"]
                bulk = ((observed.get("bulk") or {}).get(key) if key != "height"
                        else observed.get("height")) or {}
                if bulk.get("value") is None:
                    continue
                values.append(bulk["value"])
                errors.append(bulk.get("error"))
            row[key] = coverage(values, errors) if len(values) >= 2 else None
            row["combined_" + key] = combined_coverage(values)
        table[ig] = row
    return table


def passes(cell):
    return (cell is not None and cell["with_error"] >= 0.9 * cell["replicas"]
            and 0.60 <= cell["within_one"] <= 0.76 and cell["within_two"] >= 0.90)


def write_doc(path, table, document):
    lines = [
        "# Are the error bars honest? Replica coverage",
        "",
        "Generated by `validation/coverage.py` (`make coverage`); the numbers below are from "
        f"{document['replicas']} replicas per I_g of a 400-grain scene (L = 20 d, mu = 0.4, "
        "e = 0.1, kappa = 1e4, Verlet at tau_c/25), "
        + ("each with its own seed (grain sizes differ too), "
           if document.get("seeds") else
           "with one seed (the same grains) and time steps that differ by a relative 1e-6 r "
           "(independent trajectories of one sample), ")
        + "each sheared "
        "to a fixed strain ("
        + (f"{document['shear_strain']:g}" if document.get("shear_strain") else
           "30, 60 and 120 at I_g = 0.01, 0.1, 0.3")
        + ") and averaged over the steady part its monitor found.",
        "",
        "What is judged is the claim *value ± error* of the replicas that print an error: one "
        "counts as covered when it lies within its own reported error (twice its error) of "
        "their mean. A replica that prints no error (`± ?`: its steady part too short to tell "
        "it) claims nothing and is left out of the mean and the scatter; a cell where more than "
        "a tenth of the replicas print none fails. Honest Gaussian errors cover 68.3% (95.4%); "
        "the issue's bounds are 0.60-0.76 within one error and at least 0.90 within two. "
        "*ratio* is the median reported error over the standard deviation of those replicas "
        "(1 for honest errors; the standard deviation of 30 replicas is itself uncertain by "
        "about 13%). *all* is the standard deviation of every replica's value, errors or not.",
        "",
        "| I_g | observable | replicas with an error | within 1 error | within 2 errors | "
        "median error | scatter | all | ratio | pass |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    all_pass = True
    for ig in INERTIAL_NUMBERS:
        row = table[ig]
        for key, label in OBSERVABLES + DIAGNOSTICS:
            c = row[key]
            judged = (key, label) in OBSERVABLES
            ok = passes(c)
            all_pass = all_pass and (ok or not judged)
            if c is None:
                lines.append(f"| {ig:g} | {label} | - | - | - | - | - | - | - | no |")
                continue
            lines.append(
                f"| {ig:g} | {label} | {c['with_error']}/{c['replicas']} | {c['within_one']:.2f} | "
                f"{c['within_two']:.2f} | {c['median_error']:.2g} | {c['scatter']:.2g} | "
                f"{c['scatter_all']:.2g} | "
                f"{c['ratio']:.2f} | {('yes' if ok else 'no') if judged else '(diagnostic)'} |")
    lines += ["", "### Replicas combined", "",
              f"What a sweep with `\"replicas\": {COMBINED_K}` prints for a point (results.md "
              "\"Replicas combined\", replicas.csv): the mean of its replicas ± their standard "
              f"deviation over sqrt({COMBINED_K}), read with Student's t at "
              f"{COMBINED_K - 1} degrees of freedom. Judged here over every group of "
              f"{COMBINED_K} of the replicas above (every replica with a value, errors or not): "
              "covered when the t interval of 68.3% (95.4%) holds the mean of the other "
              "replicas, the interval widened by sqrt(1 + k / (n - k)) for that mean's own "
              "error. For Gaussian replicas this gives 0.685 and 0.959, scattering by 0.018 "
              "between sets of 30 (measured on synthetic sets). *median error*: of the "
              "groups' combined errors, against the single runs' median error above.",
              "", "| I_g | observable | groups | within the 68.3% interval | "
              "within the 95.4% interval | median combined error |", "|---|---|---|---|---|---|"]
    for ig in INERTIAL_NUMBERS:
        for key, label in OBSERVABLES:
            c = table[ig].get("combined_" + key)
            if c is None:
                lines.append(f"| {ig:g} | {label} | - | - | - | - |")
                continue
            lines.append(f"| {ig:g} | {label} | {c['groups']} of {c['replicas']} replicas | "
                         f"{c['within_one']:.2f} | {c['within_two']:.2f} | "
                         f"{c['median_error']:.2g} |")
    lines += ["", "| I_g | steady replicas | CPU s (all replicas) |", "|---|---|---|"]
    for ig in INERTIAL_NUMBERS:
        row = table[ig]
        lines.append(f"| {ig:g} | {row['steady']}/{row['replicas']} | {row['cpu_seconds']:.0f} |")
    lines += ["", f"Overall: {'all cells pass' if all_pass else 'some cells fail (see above)'}.",
              "", f"Machine: {document['cpu']}, {document['jobs']} jobs, "
              f"{document['wall_seconds']:.0f} s wall.", ""]
    lines += runs.findings_section("coverage_findings.md")
    with open(path, "w") as f:
        f.write("\n".join(lines))
    return all_pass


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--replicas", type=int, default=30)
    parser.add_argument("--seeds", action="store_true",
                        help="one seed per replica (grain sizes differ too)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default="validation/out/coverage")
    parser.add_argument("--cli", default="build/client/shearcell")
    parser.add_argument("--doc", default="docs/coverage.md")
    parser.add_argument("--inertial-numbers", type=float, nargs="+", default=INERTIAL_NUMBERS,
                        help="run only these I_g (of %s)" % INERTIAL_NUMBERS)
    parser.add_argument("--shear-strain", type=float,
                        help="every replica to this strain (default: %s by I_g)" % SHEAR_STRAIN)
    parser.add_argument("--analyze-only", action="store_true",
                        help="rewrite the report from OUT/results.json")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    results_path = os.path.join(args.out, "results.json")
    if args.analyze_only:
        with open(results_path) as f:
            document = json.load(f)
    else:
        if not os.access(args.cli, os.X_OK):
            sys.exit(f"error: {args.cli} is not an executable; build first (make build)")
        points = [scene(ig, r, args.seeds, args.shear_strain) for ig in args.inertial_numbers
                  for r in range(1, args.replicas + 1)]
        points.sort(key=lambda p: p["control"]["inertial_number"])  # the costly ones first
        started = time.time()
        results, failed = [], []
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for point, (_, summary, log) in zip(
                    points, pool.map(lambda p: runs.simulate(args.cli, args.out, p), points)):
                if summary is None:
                    failed.append(point["name"])
                    print(f"FAILED {point['name']}:\n{log}", file=sys.stderr)
                    continue
                results.append({"scene": point, "summary": summary})
                bulk = summary["observables"].get("bulk") or {}
                mu = bulk.get("friction") or {}
                print(f"{point['name']:>24}: {summary['steady_state']['verdict']:>9} "
                      f"since {summary['steady_state']['steady_since']} mu* = {mu.get('value')} "
                      f"+- {mu.get('error')}  {summary['cpu_seconds']:.0f} s CPU", flush=True)
        document = {"replicas": args.replicas, "seeds": args.seeds, "jobs": args.jobs,
                    "shear_strain": args.shear_strain, "cpu": runs.cpu_model(),
                    "wall_seconds": time.time() - started, "results": results, "failed": failed}
        with open(results_path, "w") as f:
            json.dump(document, f, indent=1)
    table = analyze(document["results"])
    ok = write_doc(args.doc, table, document)
    print(open(args.doc).read())
    return 0 if ok and not document["failed"] else 1


if __name__ == "__main__":
    sys.exit(main())
