#!/usr/bin/env python3
"""How much of a time average's true error a single run can see: a few very long runs of the
coverage scene (validation/coverage.py) give the ground truth. Cut into segments of T strain,
their segment means scatter as the means of independent runs of length T would (once T is
past the correlations); beside that scatter, the errors that estimators of one segment give
(Geyer's initial monotone sequence, as core/statistics.cc; Sokal's automatic window; batch
means of 8 and 16 batches; Jonsson's automated blocking, with whether its blocking levelled off)
show what no single run of that length can know. The blocking
curve (var of block means times the block strain, which levels off at 2 tau var for a
correlation time tau) shows the time scales themselves.

  /usr/bin/python3 validation/slow_modes.py [--replicas 6] [--shear-strain 2000]
      [--inertial-number 0.3] [--grains 400] [--jobs 2] [--out DIR] [--cli PATH]
      [--analyze-only]

Needs numpy and scipy (Debian python3-numpy, python3-scipy). Prints markdown tables (docs/coverage.md, "Slow modes")."""
import argparse
import concurrent.futures
import csv
import glob
import os
import sys
import time

import numpy as np

import coverage
import runs

SERIES = [("bulk_friction", "mu*"), ("bulk_solid_fraction", "nu"),
          ("bulk_inertial_number", "I"), ("height", "H"), ("kinetic_energy", "E_k"),
          ("partition", "I / I_wall")]
# The share of the wall's shear that the central layer takes: its I over the wall's
# V / H sqrt(m / P) d, I_wall (1 for a linear velocity profile).
PARTITION = ("bulk_inertial_number", "wall_inertial_number")
SLOW_BLOCK = 50.0  # strain of the blocks whose means show the slow part
BLOCK = 0.5      # strain of the finest blocks (as the recorder's first blocks)
WARM_UP = 50.0   # strain left out at the start (steady from about 40 at I_g = 0.3)


def autocovariance(d):
    n = len(d)
    f = np.fft.rfft(d, 2 * n)
    return np.fft.irfft(f * np.conj(f))[:n] / n


def geyer_error(x):
    """core/statistics.cc's estimate: Geyer's initial monotone sequence, Wolff's factor."""
    n = len(x)
    c = autocovariance(x - x.mean())
    c0 = c[0]
    previous = c0 + c[1]
    total, last, m = max(previous, 0.0), 1, 1
    cut = previous <= 0
    while not cut and 2 * m + 1 <= n // 2:
        gamma = c[2 * m] + c[2 * m + 1]
        if gamma <= 0:
            break
        gamma = min(gamma, previous)
        total += gamma
        previous, last, m = gamma, 2 * m + 1, m + 1
    g = max((2 * total - c0) / c0 * (1 + (2 * last + 1) / n), 1 / n)
    return np.sqrt(c0 * g / n)


def sokal_error(x, c=6.0):
    n = len(x)
    a = autocovariance(x - x.mean())
    tau, window = 0.5, 1
    for window in range(1, n // 2):
        tau = 0.5 + a[1:window + 1].sum() / a[0]
        if window >= c * tau:
            break
    return np.sqrt(a[0] * max(2 * tau, 1 / n) * (1 + (2 * window + 1) / n) / n)


def batch_error(x, batches):
    b = len(x) // batches
    y = x[:batches * b].reshape(batches, b).mean(axis=1)
    return y.std(ddof=1) / np.sqrt(batches)


def automated_blocking(x, quantile=0.99):
    """Jonsson, Phys. Rev. E 98, 043304 (2018): blocking levels j (means of 2^j samples) up to
    the last with 2 blocks; the first level from which on the lag-one autocorrelations of the
    blocked series are all consistent with zero (M_j = sum_k n_k (gamma_k / s_k)^2 below the
    chi2 quantile with as many degrees of freedom as levels summed) gives the error. Returns
    (error, plateau): plateau is False when only the last level passes, i.e. the blocking
    never levelled off within the series."""
    d = int(np.floor(np.log2(len(x))))
    y = np.asarray(x[len(x) - 2 ** d:], dtype=float)
    mean = y.mean()
    variance, statistic, blocks = np.zeros(d), np.zeros(d), np.zeros(d)
    for level in range(d):
        n = len(y)
        blocks[level] = n
        variance[level] = y.var()
        gamma = np.sum((y[:-1] - mean) * (y[1:] - mean)) / n
        statistic[level] = n * (gamma / variance[level]) ** 2 if variance[level] > 0 else 0
        y = 0.5 * (y[0::2] + y[1::2])
    tail = np.cumsum(statistic[::-1])[::-1]
    level = next((j for j in range(d) if tail[j] < chi2_quantile(quantile, d - j)), d - 1)
    return np.sqrt(variance[level] / blocks[level]), level < d - 1


def chi2_quantile(p, dof):
    from scipy.stats import chi2
    return chi2.ppf(p, dof)


ESTIMATORS = [("Geyer (shearcell)", geyer_error), ("Sokal c=6", sokal_error),
              ("batch means 16", lambda x: batch_error(x, 16)),
              ("batch means 8", lambda x: batch_error(x, 8)),
              ("automated blocking", lambda x: automated_blocking(x)[0])]


def load(out):
    data = []
    for path in sorted(glob.glob(os.path.join(out, "*", "timeseries.csv"))):
        with open(path) as f:
            rows = list(csv.reader(f))
        column = {h.split(" ")[0].split("[")[0]: i for i, h in enumerate(rows[0])}  # "height[d]"
        body = [r for r in rows[1:] if r[column["phase"]] == "shear"
                and float(r[column["shear_strain"]]) >= WARM_UP]
        strain = np.array([float(r[column["shear_strain"]]) for r in body])
        blocks = np.floor((strain - strain[0]) / BLOCK).astype(int)
        means = {}
        for name, _ in SERIES:
            if name == "partition":
                x = np.array([float(r[column[PARTITION[0]]]) / float(r[column[PARTITION[1]]])
                              for r in body])
            else:
                x = np.array([float(r[column[name]]) for r in body])
            count = np.bincount(blocks)
            means[name] = (np.bincount(blocks, weights=x) / np.maximum(count, 1))[:-1]
        data.append(means)
    return data


def analyze(data, lengths):
    lines = ["| observable | T (strain) | segments | true error | " +
             " | ".join(f"{name} / true" for name, _ in ESTIMATORS) +
             " | blocking levelled off |",
             "|---|---|---|---|" + "---|" * (len(ESTIMATORS) + 1)]
    curve = ["| observable | " + " | ".join(f"{b:g}" for b in (0.5, 2, 8, 32, 128)) + " |",
             "|---|" + "---|" * 5]
    for name, label in SERIES:
        row = []
        for b in (0.5, 2, 8, 32, 128):
            k = int(round(b / BLOCK))
            values = []
            for means in data:
                x = means[name]
                m = len(x) // k
                values.append(x[:m * k].reshape(m, k).mean(axis=1).var(ddof=1) * b)
            row.append(float(np.mean(values)))
        curve.append(f"| {label} | " + " | ".join(f"{v / row[0]:.2g}" for v in row) + " |")
        for length in lengths:
            per = int(round(length / BLOCK))
            segments = [means[name][j * per:(j + 1) * per]
                        for means in data for j in range(len(means[name]) // per)]
            if len(segments) < 4:
                continue
            true = np.std([s.mean() for s in segments], ddof=1)
            ratios = [np.median([f(s) for s in segments]) / true for _, f in ESTIMATORS]
            plateau = np.mean([automated_blocking(s)[1] for s in segments])
            lines.append(f"| {label} | {length:g} | {len(segments)} | {true:.3g} | " +
                         " | ".join(f"{r:.2f}" for r in ratios) + f" | {plateau:.2f} |")
    whole = ["| observable | runs | sd of the run means | median own error (Geyer) | own / sd |",
             "|---|---|---|---|---|"]
    for name, label in SERIES:
        means = [m[name].mean() for m in data]
        own = float(np.median([geyer_error(m[name]) for m in data]))
        spread = float(np.std(means, ddof=1)) if len(means) > 1 else float("nan")
        whole.append(f"| {label} | {len(means)} | {spread:.3g} | {own:.3g} | {own / spread:.2f} |")
    return curve, lines, whole


def slow_part(data):
    """What moves slowly together: the means of SLOW_BLOCK-strain blocks of each run, less the
    run's mean, pooled; their standard deviation and their correlation with the partition."""
    k = int(round(SLOW_BLOCK / BLOCK))
    pooled = {name: [] for name, _ in SERIES}
    for means in data:
        for name, _ in SERIES:
            x = means[name]
            m = len(x) // k
            if m < 2:
                continue
            y = x[:m * k].reshape(m, k).mean(axis=1)
            pooled[name].extend(y - y.mean())
    lines = [f"| observable | blocks | sd of {SLOW_BLOCK:g}-strain means | "
             "correlation with I / I_wall |", "|---|---|---|---|"]
    partition = np.array(pooled["partition"])
    for name, label in SERIES:
        y = np.array(pooled[name])
        if len(y) < 3:
            continue
        r = np.corrcoef(y, partition)[0, 1]
        lines.append(f"| {label} | {len(y)} | {y.std(ddof=1):.3g} | {r:+.2f} |")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--replicas", type=int, default=6)
    parser.add_argument("--shear-strain", type=float, default=2000)
    parser.add_argument("--inertial-number", type=float, default=0.3)
    parser.add_argument("--grains", type=int, default=None,
                        help="grains of the cell at L = 20 d (default: the coverage scene's 400)")
    parser.add_argument("--lengths", default="60,120,600")
    parser.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2)))
    parser.add_argument("--out", default=None,
                        help="default: validation/out/slow_modes/I<I_g>[_n<grains>]")
    parser.add_argument("--cli", default="build/client/shearcell")
    parser.add_argument("--analyze-only", action="store_true")
    args = parser.parse_args()
    if args.out is None:
        args.out = os.path.join("validation/out/slow_modes", f"I{args.inertial_number:g}" +
                                (f"_n{args.grains}" if args.grains else ""))
    start = time.time()
    if not args.analyze_only:
        if not os.access(args.cli, os.X_OK):
            sys.exit(f"error: {args.cli} is not an executable; build first (make tools)")
        scenes = []
        for r in range(1, args.replicas + 1):
            s = coverage.scene(args.inertial_number, r, False, strain=args.shear_strain)
            s["name"] = f"slow_I{args.inertial_number:g}_r{r}"
            if args.grains:
                s["grains"]["count"] = args.grains
                s["name"] += f"_n{args.grains}"
            scenes.append(s)
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            for directory, summary, output in pool.map(
                    lambda s: runs.simulate(args.cli, args.out, s), scenes):
                if summary is None:
                    sys.exit(f"error: {directory}: {output}")
    data = load(args.out)
    if not data:
        sys.exit(f"error: no timeseries.csv under {args.out}")
    curve, table, whole = analyze(data, [float(x) for x in args.lengths.split(",")])
    # The runs' own length (a run of --analyze-only may not be of the default strain).
    strain = WARM_UP + BLOCK * max(len(m[SERIES[0][0]]) for m in data)
    print(f"{len(data)} runs of I_g = {args.inertial_number:g} to strain {strain:.0f} "
          f"(the coverage scene{f', {args.grains} grains' if args.grains else ''}), "
          f"from strain {WARM_UP:g}; {runs.cpu_model()}, "
          f"{time.time() - start:.0f} s wall\n")
    print("Blocking curve: var(block means) x block strain, relative to blocks of 0.5 strain "
          "(a plateau at 2 tau var once the block outlasts the correlations):\n")
    print("\n".join(curve))
    print("\nSingle-run estimators against the true error of a T-strain mean (their median "
          "over the segments):\n")
    print("\n".join(table))
    print("\nWhole runs: the scatter of the runs' means (each over its whole length) against the "
          f"error each run gives itself ({len(data)} runs: the sd is uncertain by about "
          f"{100 / np.sqrt(2 * (len(data) - 1)):.0f}%):\n")
    print("\n".join(whole))
    print(f"\nThe slow part: {SLOW_BLOCK:g}-strain block means less their run's mean, pooled over "
          "the runs, and their correlation with the central layer's share of the shear "
          "(I / I_wall):\n")
    print("\n".join(slow_part(data)))


if __name__ == "__main__":
    main()
