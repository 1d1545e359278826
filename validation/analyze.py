#!/usr/bin/env python3
"""Turns the results of validation/sweep.py into a report against da Cruz et al. 2005: the fits
of the paper's laws with their uncertainties, a measured-vs-paper table, a per-point table and
one figure per paper figure (Figs. 3, 4, 10, 11, 12, 14, 15, 16, 17).

  validation/analyze.py RESULTS.json --doc docs/validation.md --figures docs/figures/validation

Every x axis is the MEASURED inertial number of the central layer (observables.bulk.
inertial_number), not the wall-based target I_g, as in the paper.

Fits. Weights are 1/sigma^2 with sigma the "error" of the time average (correlation included;
null where the run was too short to estimate it, then the floor is used), floored (FLOOR
below) so that no point gets an absurd weight. Linear fits report the covariance scaled by the
reduced chi-square; a fit with as many points as parameters is exact and reports the time errors
propagated unscaled. The coordination law Z = Z_max - c I^gamma is fitted with gamma free when a
set has at least MIN_POINTS_FREE_GAMMA points (uncertainty from a bootstrap over points), with
gamma fixed to 1/2 (linear in Z_max, c) otherwise. Power laws are fitted as straight lines in
log-log. Needs numpy, scipy and matplotlib (Debian: python3-numpy python3-scipy
python3-matplotlib)."""
import argparse
import json
import math
import os
import sys

import numpy as np
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
from matplotlib import ticker  # noqa: E402
from scipy import optimize  # noqa: E402

# Smallest sigma a point may carry in a fit, per fitted quantity (same units as the quantity;
# "log" is a relative error for the log-log fits).
FLOOR = {"friction": 0.002, "solid_fraction": 0.002, "coordination": 0.01,
         "log": 0.01, "tangential_anisotropy": 0.002}
MIN_POINTS_FREE_GAMMA = 5
BOOTSTRAP_RESAMPLES = 1000
INTERMITTENCY_I0 = 0.003          # paper Sec. VII.A, I_0
SATURATION_I = 0.2                # paper Sec. V.B: mu* saturates above
# Below this measured I the standard cell (H ~ 26 d) reads mu* 0.008-0.018 below taller cells;
# from it on, within 0.0035 of H ~ 52 and 100 d (docs/finite-size.md, "At the same measured I").
# The full sweep runs its points there in a cell of H ~ 110 d (validation/sweep.py, "tall").
SIZE_FREE_I = 0.05
TALL_HEIGHT = 90.0  # d: a point in a cell this high carries no size bias beyond 0.005
FT_PREFACTOR = math.sqrt(2) / math.pi

# The paper's numbers (text and captions), by (mu, e). None: not stated.
PAPER_FRICTION = {(0.4, 0.1): (0.22, 1.0), (0.4, 0.9): (0.22, 1.0), (0.0, 0.1): (0.11, None)}
PAPER_DILATANCY = {(0.4, 0.1): (0.81, 0.3), (0.4, 0.9): (0.81, 0.3), (0.0, 0.1): (None, 0.38)}
PAPER_COORDINATION = {(0.4, 0.1): (2.84, 3.80, 0.48), (0.4, 0.9): (2.60, 5.48, 0.50),
                      (0.0, 0.1): (3.75, 7.11, 0.51), (0.0, 0.9): (3.00, 6.04, 0.41)}
PAPER_FLUCT = {"A": 1 / 3, "alpha": 0.5, "B": 1.0, "beta": 1 / 3}
PAPER_TANGENTIAL_SHARE = 0.15     # |mu*_T|/mu* for mu = 0.4, Sec. IX.B

FIGURE_DPI = 150


# ---------------------------------------------------------------------------------------------
# Data


def entry(group, key):
    """(value, dispersion, error) of an observable entry, NaN where missing or null."""
    item = (group or {}).get(key)
    if not isinstance(item, dict):
        return (float("nan"),) * 3
    return tuple(float("nan") if item.get(k) is None else float(item[k])
                 for k in ("value", "dispersion", "error"))


class Point:
    """One steady state of the sweep, with the observables the report uses."""

    def __init__(self, name, result):
        self.name = name
        scene = result["scene"]
        summary = result["summary"]
        self.mu = float(scene["material"]["friction"])
        self.e = float(scene["material"]["restitution"])
        self.inertial_target = float(scene["control"]["inertial_number"])
        self.grains = int(scene["grains"]["count"])
        self.time_step = float(scene.get("numerics", {}).get("time_step", 0.01))
        observables = summary["observables"]
        self.bulk = observables["bulk"]
        self.network = observables.get("network")
        self.wall = observables.get("wall")
        self.ke_fluctuation = observables.get("kinetic_energy_fluctuation")
        self.intermittent = bool(observables.get("intermittent"))
        self.height = entry(observables, "height")[0]
        self.averaged_over = observables.get("averaged_over")
        self.from_strain = observables.get("from_strain")
        self.to_strain = observables.get("to_strain")
        self.verdict = summary["steady_state"]["verdict"]
        self.stop_reason = summary.get("stop_reason", "")
        self.steady_since = summary["steady_state"].get("steady_since")
        self.strain = summary.get("shear_strain")
        self.cpu_seconds = summary.get("cpu_seconds") or 0.0
        self.status = summary.get("status")
        self.angular = result.get("angular")
        self.role = result.get("role")  # "main" or "check" (validation/sweep.py)
        self.I, self.I_disp, self.I_err = entry(self.bulk, "inertial_number")

    def get(self, group, key):
        return entry({"bulk": self.bulk, "network": self.network, "wall": self.wall}[group], key)

    @property
    def key(self):
        return (self.mu, self.e)


def load(path):
    with open(path) as f:
        document = json.load(f)
    points, skipped = [], [(name, "run failed") for name in document.get("failed", [])]
    for name, result in sorted(document["points"].items()):
        summary = result.get("summary") or {}
        bulk = (summary.get("observables") or {}).get("bulk")
        if summary.get("status") == "failed":
            skipped.append((name, "failed: " + str(summary.get("error", ""))))
            continue
        if not bulk:
            skipped.append((name, "bulk not measured (null)"))
            continue
        point = Point(name, result)
        if not (point.I > 0) or not np.isfinite(point.get("bulk", "friction")[0]):
            skipped.append((name, "bulk inertial number or friction null"))
            continue
        points.append(point)
    points.sort(key=lambda p: (-p.mu, p.e, p.I))
    return document, points, skipped


def series(points):
    """Points grouped by (mu, e), mu = 0.4 e = 0.1 first."""
    groups = {}
    for p in points:
        groups.setdefault(p.key, []).append(p)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0] != (0.4, 0.1), -kv[0][0], kv[0][1])))


def kept(points, group, key):
    """The points with a finite measured I and group.key: the rows of arrays(), in order."""
    return [p for p in points if np.isfinite(p.I) and np.isfinite(p.get(group, key)[0])]


def arrays(points, group, key):
    """x = measured I, then value, dispersion, error of group.key, finite values only."""
    rows = [(p.I,) + p.get(group, key) for p in kept(points, group, key)]
    if not rows:
        return (np.array([]),) * 4
    return tuple(np.array(c) for c in zip(*rows))


# ---------------------------------------------------------------------------------------------
# Fits


class Fit:
    """Parameters with 1-sigma uncertainties, or the reason there is no fit."""

    def __init__(self, names, values=None, sigmas=None, n=0, chi2=None, dof=0, method="",
                 reason=None, model=None):
        self.names, self.n, self.chi2, self.dof = names, n, chi2, dof
        self.values = dict(zip(names, values)) if values is not None else {}
        self.sigmas = dict(zip(names, sigmas)) if sigmas is not None else {}
        self.method, self.reason, self.model = method, reason, model

    @property
    def ok(self):
        return self.reason is None

    def note(self):
        if not self.ok:
            return self.reason
        text = f"{self.n} point{'' if self.n == 1 else 's'}, {self.method}"
        if self.dof > 0 and self.chi2 is not None:
            text += f", chi2/dof = {self.chi2 / self.dof:.2g}"
        return text

    def __call__(self, x):
        return self.model(np.asarray(x, float), *[self.values[k] for k in self.names])


def weighted_linear(design, y, sigma):
    """Least squares y ~ design @ p with weights 1/sigma^2: (p, cov, chi2, dof), cov scaled by
    chi2/dof when dof > 0."""
    w = 1.0 / sigma ** 2
    normal = design.T @ (design * w[:, None])
    cov = np.linalg.inv(normal)
    p = cov @ (design.T @ (w * y))
    chi2 = float(np.sum(w * (y - design @ p) ** 2))
    dof = len(y) - design.shape[1]
    if dof > 0:
        cov = cov * chi2 / dof
    return p, cov, chi2, dof


def floored(sigma, floor):
    sigma = np.where(np.isfinite(sigma), sigma, floor)
    return np.maximum(sigma, floor)


def fit_line(x, y, err, floor, names=("intercept", "slope"), sign=1.0):
    """y = p0 + sign * p1 x."""
    if len(x) < 2 or len(np.unique(x)) < 2:
        return Fit(list(names), n=len(x), reason=f"too few points ({len(x)}) for a fit")
    design = np.column_stack([np.ones_like(x), sign * x])
    p, cov, chi2, dof = weighted_linear(design, y, floored(err, floor))
    method = ("weighted linear, covariance scaled by chi2/dof" if dof > 0
              else "exact: sigma from the time errors only")
    return Fit(list(names), p, np.sqrt(np.diag(cov)), len(x), chi2, dof, method,
               model=lambda x, a, b: a + sign * b * x)


def fit_power(x, y, err, floor=FLOOR["log"], names=("prefactor", "exponent")):
    """y = A x^(-exponent), straight line in log-log, relative errors floored."""
    keep = (x > 0) & (y > 0)
    x, y, err = x[keep], y[keep], err[keep]
    if len(x) < 2 or len(np.unique(x)) < 2:
        return Fit(list(names), n=len(x), reason=f"too few points ({len(x)}) for a fit")
    design = np.column_stack([np.ones_like(x), -np.log(x)])
    p, cov, chi2, dof = weighted_linear(design, np.log(y), floored(err / y, floor))
    sig = np.sqrt(np.diag(cov))
    method = ("weighted log-log linear, covariance scaled by chi2/dof" if dof > 0
              else "exact: sigma from the time errors only")
    prefactor = math.exp(p[0])
    return Fit(list(names), [prefactor, p[1]], [prefactor * sig[0], sig[1]], len(x), chi2, dof,
               method, model=lambda x, a, k: a * x ** (-k))


def fit_coordination(x, y, err, free=None):
    """Z = Z_max - c I^gamma; gamma free when `free` (default: with enough points), else 1/2."""
    names = ["Z_max", "c", "gamma"]
    sigma = floored(err, FLOOR["coordination"])
    if len(x) < 2 or len(np.unique(x)) < 2:
        return Fit(names, n=len(x), reason=f"too few points ({len(x)}) for a fit")

    def model(x, zmax, c, gamma):
        return zmax - c * x ** gamma

    if free is None:
        free = len(x) >= MIN_POINTS_FREE_GAMMA
    if not free:
        design = np.column_stack([np.ones_like(x), -np.sqrt(x)])
        p, cov, chi2, dof = weighted_linear(design, y, sigma)
        method = ("gamma fixed to 1/2" + (f" (fewer than {MIN_POINTS_FREE_GAMMA} points)"
                                          if len(x) < MIN_POINTS_FREE_GAMMA else "") + ", linear"
                  + (", covariance scaled by chi2/dof" if dof > 0 else
                     ", exact: sigma from the time errors only"))
        sig = np.sqrt(np.diag(cov))
        return Fit(names, [p[0], p[1], 0.5], [sig[0], sig[1], float("nan")], len(x), chi2, dof,
                   method, model=model)

    def solve(xs, ys, ss):
        p, _ = optimize.curve_fit(model, xs, ys, p0=[ys.max() + 0.2, 4.0, 0.5], sigma=ss,
                                  bounds=([0, 0, 0.05], [10, 100, 2]), maxfev=20000)
        return p

    p = solve(x, y, sigma)
    chi2 = float(np.sum(((y - model(x, *p)) / sigma) ** 2))
    rng = np.random.default_rng(1)
    samples = []
    for _ in range(BOOTSTRAP_RESAMPLES):
        pick = rng.integers(0, len(x), len(x))
        if len(np.unique(x[pick])) < 4:
            continue
        try:
            samples.append(solve(x[pick], y[pick], sigma[pick]))
        except (RuntimeError, ValueError):
            continue
    sig = np.std(samples, axis=0) if len(samples) > 20 else np.full(3, float("nan"))
    return Fit(names, p, sig, len(x), chi2, len(x) - 3,
               f"gamma free, nonlinear, bootstrap over points ({len(samples)} resamples)",
               model=model)


def fit_inverse(x, y):
    """c of y = c/I: log c = mean of log(y I), uncertainty its standard error."""
    keep = (x > INTERMITTENCY_I0) & (y > 0)
    logs = np.log(y[keep] * x[keep])
    if len(logs) < 2:
        return Fit(["c"], n=len(logs),
                   reason=f"too few points ({len(logs)}) with I > {INTERMITTENCY_I0}")
    c = math.exp(logs.mean())
    scatter = logs.std(ddof=1)
    return Fit(["c"], [c], [c * scatter / math.sqrt(len(logs))], len(logs), None,
               len(logs) - 1,
               f"unweighted mean of log(I ΔE_c/E_c) over I > {INTERMITTENCY_I0} (no time error "
               f"for ΔE_c/E_c; rms scatter of the log {scatter:.2g})", model=lambda x, c: c / x)


def fit_proportional(x, y, err, floor):
    """y = k x."""
    if len(x) < 1:
        return Fit(["k"], n=0, reason="no points")
    sigma = floored(err, floor)
    p, cov, chi2, dof = weighted_linear(x[:, None], y, sigma)
    method = ("weighted, through the origin, covariance scaled by chi2/dof" if dof > 0
              else "exact (1 point)")
    return Fit(["k"], p, np.sqrt(np.diag(cov)), len(x), chi2, dof, method,
               model=lambda x, k: k * x)


def weighted_mean(y, err, floor):
    if len(y) < 1:
        return Fit(["mean"], n=0, reason="no points")
    sigma = floored(err, floor)
    w = 1 / sigma ** 2
    mean = float(np.sum(w * y) / np.sum(w))
    chi2 = float(np.sum(w * (y - mean) ** 2))
    dof = len(y) - 1
    var = 1 / np.sum(w) * (chi2 / dof if dof > 0 else 1.0)
    return Fit(["mean"], [mean], [math.sqrt(var)], len(y), chi2, dof,
               "weighted mean" + (", scaled by chi2/dof" if dof > 0 else ""))


# ---------------------------------------------------------------------------------------------
# Formatting


def fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}g}"


def fmt_pm(value, sigma):
    """value ± sigma with sigma to 2 significant digits and value to the same decimal place."""
    if value is None or not math.isfinite(value):
        return "—"
    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        return f"{value:.4g}"
    decimals = max(0, 1 - int(math.floor(math.log10(sigma))))
    return f"{value:.{decimals}f} ± {sigma:.{decimals}f}"


def set_label(key):
    return f"μ = {key[0]:g}, e = {key[1]:g}"


def agree(value, sigma, paper):
    if paper is None or value is None or not math.isfinite(value):
        return "n/a"
    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        return "n/a (no σ)"
    return "yes" if abs(value - paper) <= 2 * sigma else "no"


# ---------------------------------------------------------------------------------------------
# Figures

STYLES = {(0.4, 0.1): dict(color="black", marker="s", mfc="black", label="μ = 0.4, e = 0.1"),
          (0.4, 0.9): dict(color="tab:blue", marker="o", mfc="white", label="μ = 0.4, e = 0.9"),
          (0.0, 0.1): dict(color="tab:red", marker="^", mfc="tab:red", label="μ = 0, e = 0.1"),
          (0.0, 0.9): dict(color="tab:purple", marker="v", mfc="white", label="μ = 0, e = 0.9")}


def style(key):
    return STYLES.get(key, dict(color="tab:gray", marker="D", mfc="tab:gray",
                                label=set_label(key)))


def plot_points(ax, x, y, dispersion, error, key, label=True):
    """Data with the paper's error bar (dispersion inside the layer, thin with caps) and the time
    error (jackknife, thick without caps)."""
    s = style(key)
    if np.any(np.isfinite(dispersion)):
        ax.errorbar(x, y, yerr=np.nan_to_num(dispersion), fmt="none", ecolor=s["color"],
                    elinewidth=0.8, capsize=3, alpha=0.7)
    if np.any(np.isfinite(error)):
        ax.errorbar(x, y, yerr=np.nan_to_num(error), fmt="none", ecolor=s["color"],
                    elinewidth=3.0, capsize=0)
    ax.plot(x, y, linestyle="none", marker=s["marker"], color=s["color"],
            markerfacecolor=s["mfc"], markersize=6, label=s["label"] if label else None)


def fit_curve(ax, fit, x_range, key, label, log=False, **kwargs):
    if not fit.ok:
        return
    lo, hi = x_range
    xs = np.geomspace(lo, hi, 200) if log else np.linspace(lo, hi, 200)
    kwargs.setdefault("linestyle", "-")
    ax.plot(xs, fit(xs), color=style(key)["color"], linewidth=1.2, label=label, **kwargs)


def paper_curve(ax, f, x_range, label, log=False, color="gray"):
    lo, hi = x_range
    xs = np.geomspace(lo, hi, 200) if log else np.linspace(lo, hi, 200)
    ax.plot(xs, f(xs), linestyle="--", color=color, linewidth=1.2, label=label)


def x_range(points, pad_log=1.5):
    I = np.array([p.I for p in points if p.I > 0])
    return (I.min() / pad_log, I.max() * pad_log) if len(I) else (1e-3, 0.5)


def save(fig, directory, name):
    path = os.path.join(directory, name)
    fig.savefig(path, dpi=FIGURE_DPI, bbox_inches="tight")
    plt.close(fig)
    return path


BAR_NOTE = ("Thin bars with caps: dispersion over 1 d slabs of the central layer (the paper's "
            "error bar); thick bars: time (jackknife) error, often hidden by the marker")


def figure_law(groups, fits, paper, group, key, ylabel, title, sign):
    """Figs. 3 and 4: (a) linear and (b) logarithmic scale in I."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    allp = [p for ps in groups.values() for p in ps]
    lo, hi_log = x_range(allp)
    hi_lin = x_range(allp, pad_log=1.1)[1]
    for panel, (ax, log) in enumerate(zip(axes, (False, True))):
        hi = hi_log if log else hi_lin
        for k, ps in groups.items():
            x, y, d, e = arrays(ps, group, key)
            plot_points(ax, x, y, d, e, k, label=(panel == 0))
            fit = fits.get(k)
            if fit is not None:
                fit_curve(ax, fit, (0 if not log else lo, hi), k,
                          f"fit {set_label(k)}" if panel == 0 and fit.ok else None, log=log)
        for k, (p0, p1) in paper.items():
            if k not in groups or p0 is None or p1 is None or k == (0.4, 0.9):
                continue
            paper_curve(ax, lambda I, p0=p0, p1=p1: p0 + sign * p1 * I,
                        (0 if not log else lo, hi),
                        f"paper {p0:g} {'+' if sign > 0 else '−'} {p1:g} I" if panel == 0 else None,
                        log=log, color=style(k)["color"])
        ax.set_xlabel("I (measured, central layer)")
        ax.set_ylabel(ylabel)
        if log:
            ax.set_xscale("log")
            ax.set_xlim(lo, hi)
        else:
            ax.set_xlim(0, hi)
        ax.set_title(("(a) linear scale", "(b) logarithmic scale")[panel], fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    return fig, axes


def figure_dilatancy(groups, fits, directory):
    fig, axes = figure_law(groups, fits, PAPER_DILATANCY, "bulk", "solid_fraction", "ν",
                           "Dilatancy law ν(I) (paper Fig. 3)", -1)
    axes[0].legend(fontsize=7, loc="lower left")
    return save(fig, directory, "fig03_dilatancy.png")


def figure_friction(groups, fits, fits_low, directory):
    fig, axes = figure_law(groups, fits, PAPER_FRICTION, "bulk", "friction", "μ* = S/P",
                           "Friction law μ*(I) (paper Figs. 4 and 7)", +1)
    allp = [p for ps in groups.values() for p in ps]
    lo = x_range(allp)[0]
    low = fits_low.get((0.4, 0.1))
    for ax, log in zip(axes, (False, True)):
        if low is not None and low.ok:
            fit_curve(ax, low, (lo if log else 0, SATURATION_I), (0.4, 0.1),
                      f"fit μ = 0.4, e = 0.1, I ≤ {SATURATION_I:g}" if not log else None,
                      log=log, linestyle=":")
        if (0.0, 0.1) in groups:
            ax.plot([lo if log else 0.0], [PAPER_FRICTION[(0.0, 0.1)][0]], marker="*",
                    markersize=11, color="tab:red", linestyle="none",
                    label="paper μ*_min ≈ 0.11, μ = 0" if not log else None)
    axes[0].legend(fontsize=7, loc="upper left")
    return save(fig, directory, "fig04_friction.png")


def figure_fluctuations(points, fits, directory):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    lo, hi = x_range(points)
    groups = series(points)
    for ax, key, fit, paper, ylabel, title, which in (
            (axes[0], "velocity_fluctuation_ratio", fits["v"],
             (PAPER_FLUCT["A"], PAPER_FLUCT["alpha"], "paper (1/3) I^(−1/2)"), "δv / (γ̇ d)",
             "(a) translation", "all points"),
            (axes[1], "rotation_fluctuation_ratio", fits["w"],
             (PAPER_FLUCT["B"], PAPER_FLUCT["beta"], "paper I^(−1/3)"), "δω / γ̇",
             "(b) rotation (μ > 0; frictionless grains do not rotate)", "μ > 0")):
        for k, ps in groups.items():
            if key == "rotation_fluctuation_ratio" and k[0] == 0:
                continue
            x, y, d, e = arrays(ps, "bulk", key)
            plot_points(ax, x, y, d, e, k)
        if fit.ok:
            xs = np.geomspace(lo, hi, 100)
            ax.plot(xs, fit(xs), color="black", linewidth=1.2,
                    label=f"fit {fit.values[fit.names[0]]:.3g} I^(−{fit.values[fit.names[1]]:.3g})"
                          f" ({which})")
        paper_curve(ax, lambda I, a=paper[0], k=paper[1]: a * I ** (-k), (lo, hi), paper[2],
                    log=True)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(lo, hi)
        ax.set_xlabel("I (measured)")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Velocity fluctuations in the central layer (paper Fig. 11, eq. fluct)",
                 fontsize=11)
    return save(fig, directory, "fig11_fluctuations.png")


def figure_energy(points, fit, directory):
    fig, ax = plt.subplots(figsize=(6, 4.5))
    lo, hi = x_range(points)
    lo = min(lo, INTERMITTENCY_I0 / 1.5)
    for k, ps in series(points).items():
        x = np.array([p.I for p in ps])
        y = np.array([p.ke_fluctuation if p.ke_fluctuation is not None else np.nan for p in ps])
        s = style(k)
        ax.plot(x, y, linestyle="none", marker=s["marker"], color=s["color"],
                markerfacecolor=s["mfc"], label=s["label"])
        flagged = np.array([p.intermittent for p in ps])
        if flagged.any():
            ax.plot(x[flagged], y[flagged], linestyle="none", marker="o", markersize=13,
                    markerfacecolor="none", markeredgecolor="tab:orange")
    ax.plot([], [], linestyle="none", marker="o", markersize=11, markerfacecolor="none",
            markeredgecolor="tab:orange", label="intermittent (ΔE_c/E_c > 0.1)")
    if fit.ok:
        xs = np.geomspace(INTERMITTENCY_I0, hi, 100)
        ax.plot(xs, fit(xs), color="black", label=f"fit c/I, c = {fit.values['c']:.3g}")
    xs = np.geomspace(INTERMITTENCY_I0, hi, 100)
    ax.plot(xs, INTERMITTENCY_I0 / xs, linestyle=":", color="gray",
            label="I_0/I (paper: ≈ 1 at I_0; order of magnitude)")
    ax.axvline(INTERMITTENCY_I0, color="gray", linewidth=0.8, linestyle="--")
    ax.text(INTERMITTENCY_I0 * 1.05, 0.03, "I_0 = 0.003", transform=ax.get_xaxis_transform(),
            fontsize=8, color="gray", va="bottom")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_xlabel("I (measured)")
    ax.set_ylabel("ΔE_c / ⟨E_c⟩")
    ax.set_title("Kinetic energy fluctuations (paper Fig. 10, eq. Ec)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return save(fig, directory, "fig10_energy_fluctuations.png")


def figure_coordination(groups, fits, fits_half, directory):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    allp = [p for ps in groups.values() for p in ps]
    _, hi = x_range(allp, pad_log=1.1)
    for ax, mu, title in ((axes[0], 0.0, "(a) μ = 0"), (axes[1], 0.4, "(b) μ = 0.4")):
        for k, ps in groups.items():
            if k[0] != mu:
                continue
            x, y, d, e = arrays(ps, "network", "coordination")
            plot_points(ax, x, y, d, e, k)
            fit = fits.get(k)
            if fit is not None and fit.ok:
                v = fit.values
                fit_curve(ax, fit, (0, hi), k,
                          f"fit {v['Z_max']:.2f} − {v['c']:.2f} I^{v['gamma']:.2f}")
                half = fits_half.get(k)
                if math.isfinite(fit.sigmas.get("gamma", float("nan"))) and half.ok:
                    v = half.values
                    fit_curve(ax, half, (0, hi), k,
                              f"fit γ = 1/2: {v['Z_max']:.2f} − {v['c']:.2f} I^0.5",
                              linestyle="-.", alpha=0.6)
        for k, (zmax, c, gamma) in PAPER_COORDINATION.items():
            if k[0] != mu:
                continue
            paper_curve(ax, lambda I, a=zmax, b=c, g=gamma: a - b * I ** g, (0, hi),
                        f"paper e = {k[1]:g}: {zmax} − {c} I^{gamma}",
                        color=style(k)["color"])
        ax.set_xlim(0, hi)
        ax.set_ylim(0, 4.2)
        ax.set_xlabel("I (measured)")
        ax.set_ylabel("Z")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Coordination number (paper Fig. 12, eq. z(I)); bars: time error",
                 fontsize=11)
    return save(fig, directory, "fig12_coordination.png")


def figure_mobilization(groups, fits, directory):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    allp = [p for k, ps in groups.items() if k[0] > 0 for p in ps]
    if not allp:
        plt.close(fig)
        return None
    lo, hi = x_range(allp)
    for ax, key, ylabel, title in ((axes[0], "sliding_coordination", "Z_s", "(a) Z_s"),
                                   (axes[1], "mobilization", "M = Z_s / Z", "(b) M")):
        for k, ps in groups.items():
            if k[0] == 0:
                continue
            x, y, d, e = arrays(ps, "network", key)
            plot_points(ax, x, y, d, e, k)
        fit = fits.get((0.4, 0.1))
        if key == "mobilization" and fit is not None and fit.ok:
            fit_curve(ax, fit, (lo, hi), (0.4, 0.1),
                      f"fit M = {fit.values['M_0']:.3f} + {fit.values['m']:.3f} log10 I", log=True)
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        ax.set_xlabel("I (measured)")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Mobilization of friction (paper Fig. 14; no fit given there, "
                 "M ≈ logarithmic in I); bars: time error", fontsize=11)
    return save(fig, directory, "fig14_mobilization.png")


def angular_points(points, mu):
    """The lowest- and highest-I points of friction mu with angular data (e = 0.1 preferred)."""
    candidates = [p for p in points if p.mu == mu and p.angular]
    preferred = [p for p in candidates if p.e == 0.1] or candidates
    if not preferred:
        return []
    preferred.sort(key=lambda p: p.I)
    return [preferred[0]] + ([preferred[-1]] if len(preferred) > 1 else [])


def half_disc(ax, r_max, ticks=3):
    """Polar grid of a half disc (phi in [0, pi], counterclockwise from x) on cartesian axes, so
    that the figure keeps no empty lower half."""
    radii = ticker.MaxNLocator(ticks).tick_values(0, r_max)
    radii = radii[(radii > 0) & (radii <= r_max * 1.001)]
    outer = radii.max() if len(radii) else r_max
    outer = max(outer, r_max)
    arc = np.linspace(0, np.pi, 181)
    for r in radii:
        ax.plot(r * np.cos(arc), r * np.sin(arc), color="0.85", linewidth=0.6, zorder=0)
        ax.text(r, -0.03 * outer, f"{r:g}", ha="center", va="top", fontsize=7, color="0.4")
    ax.plot(outer * np.cos(arc), outer * np.sin(arc), color="black", linewidth=0.8, zorder=0)
    for deg in range(0, 181, 30):
        a = math.radians(deg)
        ax.plot([0, outer * math.cos(a)], [0, outer * math.sin(a)], color="0.85", linewidth=0.6,
                zorder=0)
        ax.text(1.08 * outer * math.cos(a), 1.08 * outer * math.sin(a), f"{deg}°", fontsize=7,
                ha="center", va="center", color="0.3")
    ax.set_aspect("equal")
    ax.set_xlim(-1.18 * outer, 1.18 * outer)
    ax.set_ylim(-0.1 * outer, 1.15 * outer)
    ax.axis("off")


def polar_line(ax, phi, r, **kwargs):
    ax.plot(r * np.cos(phi), r * np.sin(phi), **kwargs)


def figure_angular(points, directory):
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    panels = (("(a) ζ_N(φ), μ = 0.4", 0.4, "zeta_n"), ("(b) ζ_N(φ), μ = 0", 0.0, "zeta_n"),
              ("(c) |ζ_T(φ)|, μ = 0.4: open ζ_T ≥ 0, filled ζ_T < 0", 0.4, "zeta_t"))
    markers = ("s", "o")
    colors = ("tab:blue", "tab:red")
    for ax, (title, mu, column) in zip(axes, panels):
        chosen = angular_points(points, mu)
        r_max = max([np.nanmax(np.abs(p.angular[column])) for p in chosen] or [1 / np.pi])
        half_disc(ax, r_max)
        for j, p in enumerate(chosen):
            phi = np.array(p.angular["phi"])
            z = np.array(p.angular[column])
            label = f"I = {p.I:.3g} (e = {p.e:g})"
            # The distributions are pi-periodic: close the curve at phi = 0 and pi.
            edge = 0.5 * (z[0] + z[-1])
            line_phi = np.concatenate([[0.0], phi, [np.pi]])
            line_z = np.abs(np.concatenate([[edge], z, [edge]]))
            polar_line(ax, line_phi, line_z, color=colors[j], linewidth=0.8)
            pos = z >= 0
            polar_line(ax, phi[pos], np.abs(z[pos]), linestyle="none", marker=markers[j],
                       color=colors[j], markerfacecolor="white", markersize=4, label=label)
            if column == "zeta_t":
                polar_line(ax, phi[~pos], np.abs(z[~pos]), linestyle="none", marker=markers[j],
                           color=colors[j], markerfacecolor=colors[j], markersize=4)
        if column == "zeta_n":
            ring = np.linspace(0, np.pi, 100)
            polar_line(ax, ring, np.full_like(ring, 1 / np.pi), color="gray", linestyle=":",
                       linewidth=0.8, label="isotropic 1/π")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3,
                  frameon=False)
        if not chosen:
            ax.text(0, 0.5 * r_max, "no data", ha="center")
    fig.suptitle("Angular distributions of the contact forces (paper Fig. 15), polar in "
                 "φ ∈ [0, π]", fontsize=11)
    return save(fig, directory, "fig15_angular.png")


def figure_tangential(groups, fit, directory):
    frictional = [p for k, ps in groups.items() if k[0] > 0 for p in ps]
    if not frictional:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    # (a) zeta_T / zeta_N and f_T cos 2phi at the point nearest the paper's I = 0.13.
    with_angular = [p for p in frictional if p.angular and p.mu == 0.4] or \
        [p for p in frictional if p.angular]
    ax = axes[0]
    if with_angular:
        p = min(with_angular, key=lambda q: abs(math.log(q.I / 0.13)))
        phi = np.array(p.angular["phi"])
        zn, zt = np.array(p.angular["zeta_n"]), np.array(p.angular["zeta_t"])
        ratio = np.where(zn > 0, zt / np.where(zn > 0, zn, 1), np.nan)
        ax.plot(phi, ratio, linestyle="none", marker="o", color="black", markerfacecolor="white",
                label=f"ζ_T/ζ_N, μ = {p.mu:g}, e = {p.e:g}, I = {p.I:.3g}")
        f_t = p.get("network", "tangential_anisotropy")[0]
        xs = np.linspace(0, np.pi, 200)
        ax.plot(xs, f_t * np.cos(2 * xs), color="black", label=f"f_T cos 2φ, f_T = {f_t:.3f}")
        paper = FT_PREFACTOR * p.mu * p.I ** (1 / 3) * np.cos(2 * xs)
        ax.plot(xs, paper, linestyle="--", color="gray", label="paper (√2/π) μ I^(1/3) cos 2φ")
        if f_t < 0:
            ax.plot(xs, -paper, linestyle=":", color="gray",
                    label="the same, sign flipped to our convention of T")
        ax.axhline(0, color="gray", linewidth=0.5)
    ax.set_xlim(0, np.pi)
    ax.set_xlabel("φ (rad)")
    ax.set_ylabel("ζ_T / ζ_N")
    ax.set_title("(a) angular dependence", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    # (b) f_T / mu versus I.
    ax = axes[1]
    hi = x_range(frictional, pad_log=1.1)[1]
    for k, ps in groups.items():
        if k[0] == 0:
            continue
        x, y, d, e = arrays(ps, "network", "tangential_anisotropy")
        plot_points(ax, x, np.abs(y) / k[0], d / k[0], e / k[0], k)
    xs = np.linspace(0, hi, 200)
    if fit.ok:
        ax.plot(xs, fit.values["k"] * xs ** (1 / 3), color="black",
                label=f"fit k I^(1/3), k = {fit.values['k']:.3f}")
    ax.plot(xs, FT_PREFACTOR * xs ** (1 / 3), linestyle="--", color="gray",
            label="paper (√2/π) I^(1/3)")
    ax.set_xlim(0, hi)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("I (measured)")
    ax.set_ylabel("|f_T| / μ")
    ax.set_title("(b) tangential anisotropy", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle("Tangential forces ζ_T = f_T ζ_N cos 2φ (paper Fig. 16, eq. zetaT(I)); "
                 "bars: time error", fontsize=11)
    return save(fig, directory, "fig16_tangential.png")


def figure_fabric(groups, directory):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    allp = [p for ps in groups.values() for p in ps]
    lo, hi = x_range(allp, pad_log=1.1)
    ax = axes[0]
    for k, ps in groups.items():
        s = style(k)
        x, y, d, e = arrays(ps, "bulk", "friction")
        ax.errorbar(x, y, yerr=np.nan_to_num(e), fmt=s["marker"], color=s["color"],
                    markerfacecolor="white", markersize=7, capsize=0, elinewidth=2,
                    label=f"measured S/P, {s['label']}")
        x, y, d, e = arrays(ps, "network", "fabric_friction")
        ax.errorbar(x, y, yerr=np.nan_to_num(e), fmt=s["marker"], color=s["color"],
                    markerfacecolor=s["color"], markersize=4, capsize=0, elinewidth=1,
                    label=f"eq. prediction-μ*, {s['label']}")
    ax.set_xlim(0, hi)
    ax.set_xlabel("I (measured)")
    ax.set_ylabel("μ*")
    ax.set_title("(a) fabric prediction (small filled) vs measured (large open)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    ax = axes[1]
    for k, ps in groups.items():
        if k[0] == 0:
            continue
        x, share, share_err = tangential_share(ps)
        s = style(k)
        ax.errorbar(x, share, yerr=share_err, fmt=s["marker"], color=s["color"],
                    markerfacecolor=s["mfc"], capsize=0, elinewidth=2, label=s["label"])
    ax.axhline(PAPER_TANGENTIAL_SHARE, linestyle="--", color="gray",
               label="paper ≈ 15 % (μ = 0.4)")
    ax.set_xlim(0, hi)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("I (measured)")
    ax.set_ylabel("|μ*_T| / μ*")
    ax.set_title("(b) tangential contribution", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle("Friction and anisotropy (paper Fig. 17, eq. prediction-μ*); bars: time error",
                 fontsize=11)
    return save(fig, directory, "fig17_fabric.png")


def tangential_share(points):
    """I, |mu*_T| / mu* (mu* the fabric prediction, as the paper's complete calculation) and its
    error."""
    rows = []
    for p in points:
        t, _, te = p.get("network", "fabric_friction_tangential")
        m, _, me = p.get("network", "fabric_friction")
        if np.isfinite(t) and np.isfinite(m) and m > 0:
            share = abs(t) / m
            err = (share * math.hypot(te / t if t else 0.0, me / m) if np.isfinite(te + me)
                   else np.nan)
            rows.append((p.I, share, err))
    if not rows:
        return np.array([]), np.array([]), np.array([])
    return tuple(np.array(c) for c in zip(*rows))


# ---------------------------------------------------------------------------------------------
# Analysis and report


def analyze(points):
    groups = series(points)
    result = {"groups": groups, "friction": {}, "friction_low": {}, "dilatancy": {},
              "coordination": {}, "coordination_half": {}, "mobilization": {}}
    for k, ps in groups.items():
        x, y, d, e = arrays(ps, "bulk", "friction")
        result["friction"][k] = fit_line(x, y, e, FLOOR["friction"], ("mu_min", "b"), +1)
        low = x <= SATURATION_I
        result["friction_low"][k] = fit_line(x[low], y[low], e[low], FLOOR["friction"],
                                             ("mu_min", "b"), +1)
        tall = np.array([p.height >= TALL_HEIGHT for p in kept(ps, "bulk", "friction")],
                        dtype=bool)
        sized = low & ((x >= SIZE_FREE_I) | tall)
        result.setdefault("friction_size_free", {})[k] = fit_line(
            x[sized], y[sized], e[sized], FLOOR["friction"], ("mu_min", "b"), +1)
        x, y, d, e = arrays(ps, "bulk", "solid_fraction")
        result["dilatancy"][k] = fit_line(x, y, e, FLOOR["solid_fraction"], ("nu_max", "a"), -1)
        x, y, d, e = arrays(ps, "network", "coordination")
        result["coordination"][k] = fit_coordination(x, y, e)
        result["coordination_half"][k] = fit_coordination(x, y, e, free=False)
        if k[0] > 0:
            x, y, d, e = arrays(ps, "network", "mobilization")
            keep = x > 0
            result["mobilization"][k] = fit_line(np.log10(x[keep]), y[keep], e[keep], 0.002,
                                                 ("M_0", "m"), +1)
            if result["mobilization"][k].ok:
                result["mobilization"][k].model = (
                    lambda x, a, b: a + b * np.log10(np.asarray(x, float)))
    x, y, d, e = arrays(points, "bulk", "velocity_fluctuation_ratio")
    result["fluct_v"] = fit_power(x, y, e, names=("A", "alpha"))
    # Frictionless grains feel no torque: their rotation is frozen, delta omega ~ 0.
    x, y, d, e = arrays([p for p in points if p.mu > 0], "bulk", "rotation_fluctuation_ratio")
    result["fluct_w"] = fit_power(x, y, e, names=("B", "beta"))
    x = np.array([p.I for p in points if p.ke_fluctuation is not None])
    y = np.array([p.ke_fluctuation for p in points if p.ke_fluctuation is not None])
    result["energy"] = fit_inverse(x, y)
    frictional = [p for p in points if p.mu == 0.4]
    x, y, d, e = arrays(frictional, "network", "tangential_anisotropy")
    result["ft_sign"] = float(np.sign(np.median(y))) if len(y) else 0.0
    keep = x <= SATURATION_I
    result["ft"] = fit_proportional(x[keep] ** (1 / 3), np.abs(y[keep]) / 0.4,
                                    e[keep] / 0.4, FLOOR["tangential_anisotropy"] / 0.4)
    _, share, share_err = tangential_share(frictional)
    result["share"] = weighted_mean(share, share_err, 0.002)
    result["share_sign"] = float(np.sign(np.median(
        [p.get("network", "fabric_friction_tangential")[0] for p in frictional]))) \
        if frictional else 0.0
    for mu in (0.4, 0.0):
        ps = [p for p in points if p.mu == mu]
        ratio, err = [], []
        for p in ps:
            f, _, fe = p.get("network", "fabric_friction")
            m, _, me = p.get("bulk", "friction")
            if np.isfinite(f) and np.isfinite(m) and m > 0:
                ratio.append(f / m)
                err.append(f / m * math.hypot(fe / f if f else 0, me / m))
        result[f"fabric_ratio_{mu:g}"] = weighted_mean(np.array(ratio), np.array(err), 0.002)
    return result


def summary_rows(r):
    """Rows of the measured-vs-paper table: (quantity, set, value, sigma, paper, note)."""
    rows = []

    def add(quantity, set_name, fit, name, paper, paper_text=None):
        if fit.ok:
            rows.append((quantity, set_name, fit.values[name], fit.sigmas.get(name), paper,
                         paper_text, fit.note()))
        else:
            rows.append((quantity, set_name, None, None, paper, paper_text, fit.reason))

    for k, fit in r["friction"].items():
        paper = PAPER_FRICTION.get(k, (None, None))
        add("μ*_min", set_label(k), fit, "mu_min", paper[0])
        add("b", set_label(k), fit, "b", paper[1],
            "not given (sub-linear)" if k[0] == 0 else None)
        if k == (0.4, 0.1):
            low = r["friction_low"][k]
            add(f"μ*_min (I ≤ {SATURATION_I:g})", set_label(k), low, "mu_min", paper[0])
            add(f"b (I ≤ {SATURATION_I:g})", set_label(k), low, "b", paper[1])
            # The standard cell's size bias below SIZE_FREE_I is larger than the errors: the
            # same law from the points of tall cells and those where the standard cell reads as
            # taller ones do (the same points as above when the sweep ran tall cells there).
            sized = r["friction_size_free"][k]
            if not (sized.ok and low.ok and sized.n == low.n):
                label = f"I ≤ {SATURATION_I:g} and I ≥ {SIZE_FREE_I:g} or H ≥ {TALL_HEIGHT:g} d"
                add(f"μ*_min ({label})", set_label(k), sized, "mu_min", paper[0])
                add(f"b ({label})", set_label(k), sized, "b", paper[1])
    for k, fit in r["dilatancy"].items():
        paper = PAPER_DILATANCY.get(k, (None, None))
        add("ν_max", set_label(k), fit, "nu_max", paper[0],
            "not in the text (Fig. 6a)" if k[0] == 0 else None)
        add("a", set_label(k), fit, "a", paper[1], "0.38 (text, Sec. V.D)" if k[0] == 0 else None)
    for k, fit in r["coordination"].items():
        paper = PAPER_COORDINATION.get(k, (None, None, None))
        free = fit.ok and math.isfinite(fit.sigmas.get("gamma", float("nan")))
        add("Z_max", set_label(k), fit, "Z_max", paper[0])
        add("c (Z law)", set_label(k), fit, "c", paper[1])
        if free:
            add("γ (Z law)", set_label(k), fit, "gamma", paper[2])
            half = r["coordination_half"][k]
            add("Z_max (γ = 1/2)", set_label(k), half, "Z_max", paper[0])
            add("c (γ = 1/2)", set_label(k), half, "c", paper[1])
        elif fit.ok:
            rows.append(("γ (Z law)", set_label(k), 0.5, None, paper[2], None, "fixed"))
    add("α (δv law)", "all points", r["fluct_v"], "alpha", PAPER_FLUCT["alpha"])
    add("A (δv law)", "all points", r["fluct_v"], "A", PAPER_FLUCT["A"], "1/3")
    add("β (δω law)", "all points with μ > 0", r["fluct_w"], "beta", PAPER_FLUCT["beta"], "1/3")
    add("B (δω law)", "all points with μ > 0", r["fluct_w"], "B", PAPER_FLUCT["B"])
    add("c of ΔE_c/E_c = c/I", f"all points, I > {INTERMITTENCY_I0}", r["energy"], "c", None,
        "not given (≈ I_0 = 0.003 if ΔE_c/E_c ≈ 1 at I_0; depends on H)")
    sign_note = ""
    if r["ft_sign"] < 0:
        sign_note = "; our f_T < 0 (opposite sign convention to the paper's), |f_T| fitted"
    fit = r["ft"]
    if fit.ok:
        rows.append(("f_T prefactor k (f_T/μ = k I^(1/3))", f"μ = 0.4, I ≤ {SATURATION_I:g}",
                     fit.values["k"], fit.sigmas["k"], FT_PREFACTOR, "√2/π = 0.450",
                     fit.note() + sign_note))
    else:
        rows.append(("f_T prefactor k", "μ = 0.4", None, None, FT_PREFACTOR, "√2/π = 0.450",
                     fit.reason))
    fit = r["share"]
    note = fit.note() if fit.ok else fit.reason
    if r["share_sign"] > 0:
        note += "; our μ*_T > 0 (paper: < 0)"
    rows.append(("|μ*_T| / μ*", "μ = 0.4", fit.values.get("mean"), fit.sigmas.get("mean"),
                 PAPER_TANGENTIAL_SHARE, "≈ 0.15", note))
    for mu, paper, paper_text in ((0.4, None, "15 % deviation (sign not stated)"),
                                  (0.0, 1.0, "≈ 1 (very good agreement)")):
        fit = r[f"fabric_ratio_{mu:g}"]
        if fit.n:
            rows.append(("fabric μ* / measured μ*", f"μ = {mu:g}", fit.values["mean"],
                         fit.sigmas["mean"], paper, paper_text, fit.note()))
    return rows


def cell(text):
    """A markdown table cell: pipes escaped."""
    return str(text).replace("|", "\\|")


def table_text(rows):
    header = ["quantity", "set", "measured", "paper", "agrees within 2σ?", "fit"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for quantity, set_name, value, sigma, paper, paper_text, note in rows:
        measured = fmt_pm(value, sigma) if value is not None else "—"
        paper_cell = paper_text or (fmt(paper) if paper is not None else "not given")
        agreement = "fixed" if note == "fixed" else agree(value, sigma, paper)
        lines.append("| " + " | ".join(cell(c) for c in (quantity, set_name, measured, paper_cell,
                                                          agreement, note)) + " |")
    return "\n".join(lines)


def point_table(points):
    header = ["μ", "e", "I_g", "n", "I ± err", "μ* ± err (disp.)", "ν ± err (disp.)", "Z", "M",
              "δv/(γ̇d)", "δω/γ̇", "ω/γ̇", "Σxx/Σyy", "μ*_w", "fabric μ*", "ΔE_c/E_c",
              "steady (since)", "strain run (averaged)", "CPU s"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for p in points:
        mu, mud, mue = p.get("bulk", "friction")
        nu, nud, nue = p.get("bulk", "solid_fraction")
        since = "" if p.steady_since is None else f" ({p.steady_since:.2f})"
        averaged = ""
        if p.from_strain is not None and p.to_strain is not None:
            averaged = f" ({p.from_strain:.1f}–{p.to_strain:.1f}" + \
                (", provisional" if p.averaged_over in ("provisional", "last_window") else "") + ")"
        ke = fmt(p.ke_fluctuation, 3) + (" (intermittent)" if p.intermittent else "")
        cells = [f"{p.mu:g}", f"{p.e:g}", f"{p.inertial_target:g}", f"{p.grains}",
                 fmt_pm(p.I, p.I_err),
                 f"{fmt_pm(mu, mue)} ({fmt(mud, 2)})", f"{fmt_pm(nu, nue)} ({fmt(nud, 2)})",
                 fmt(p.get('network', 'coordination')[0], 4),
                 fmt(p.get('network', 'mobilization')[0], 3),
                 fmt(p.get('bulk', 'velocity_fluctuation_ratio')[0], 3),
                 fmt(p.get('bulk', 'rotation_fluctuation_ratio')[0], 3),
                 fmt(p.get('bulk', 'rotation_ratio')[0], 3),
                 fmt(p.get('bulk', 'normal_stress_ratio')[0], 3),
                 fmt(p.get('wall', 'friction')[0], 4),
                 fmt(p.get('network', 'fabric_friction')[0], 4), ke,
                 p.verdict + since,
                 (f"{p.strain:.2f}" if p.strain is not None else "—") + averaged,
                 f"{p.cpu_seconds:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def duration(seconds):
    seconds = float(seconds or 0)
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    if seconds >= 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds:.0f} s"


FIGURE_CAPTIONS = {
    "fig03_dilatancy.png": "Dilatancy law ν(I), (a) linear, (b) logarithmic scale in I. "
                           "Solid: our fits ν_max − a I per set; dashed: paper 0.81 − 0.3 I "
                           "(μ = 0.4). " + BAR_NOTE + ".",
    "fig04_friction.png": "Friction law μ*(I), (a) linear, (b) logarithmic scale. Solid: our "
                          "fits μ*_min + b I per set; dotted: the μ = 0.4, e = 0.1 fit over "
                          f"I ≤ {SATURATION_I:g}; dashed: paper 0.22 + I (μ ≠ 0); star: paper "
                          "μ*_min ≈ 0.11 for μ = 0. " + BAR_NOTE + ".",
    "fig10_energy_fluctuations.png": "Relative fluctuations of the kinetic energy (standard "
                                     "deviation over mean of the samples). Solid: our c/I "
                                     f"fit over I > {INTERMITTENCY_I0}; dotted: I_0/I, the "
                                     "order of magnitude the paper implies (no value of c is "
                                     "given; it depends on H); ringed: intermittent points.",
    "fig11_fluctuations.png": "δv/(γ̇d) and δω/γ̇ in the central layer, log-log, all sets "
                              "(δω: μ > 0 only, frictionless grains feel no torque). "
                              "Solid: our power-law fit over those points; dashed: paper "
                              "(1/3) I^(−1/2) and I^(−1/3). " + BAR_NOTE + ".",
    "fig12_coordination.png": "Coordination number; solid: our fits Z_max − c I^γ (γ free "
                              f"with ≥ {MIN_POINTS_FREE_GAMMA} points, else 1/2), dash-dot: "
                              "the same set with γ = 1/2; dashed: the paper's Fig. 12 fits "
                              "(same colour as the set: e = 0.1 black/red, e = 0.9 "
                              "blue/purple). Bars: "
                              "time error (no dispersion is measured for network values).",
    "fig14_mobilization.png": "(a) Z_s and (b) M = Z_s/Z for μ = 0.4; solid: our fit "
                              "M_0 + m log10 I (e = 0.1). The paper gives no fit. "
                              "Bars: time error.",
    "fig15_angular.png": "ζ_N(φ) for the lowest and the highest measured I at μ = 0.4 (a) and "
                         "μ = 0 (b), and |ζ_T(φ)| at μ = 0.4 (c), polar in φ ∈ [0, π] "
                         "(counterclockwise from x); in (c) open markers: ζ_T ≥ 0, filled: "
                         "ζ_T < 0, as in the paper. Dotted: isotropic 1/π.",
    "fig16_tangential.png": "(a) ζ_T/ζ_N at the point nearest the paper's I = 0.13 with "
                            "f_T cos 2φ (solid, our f_T) and the paper's (√2/π) μ I^(1/3) "
                            "cos 2φ (dashed; dotted: the same with the sign flipped, where our "
                            "f_T < 0); (b) |f_T|/μ with our fit k I^(1/3) over "
                            f"I ≤ {SATURATION_I:g} (solid) and the paper's (√2/π) I^(1/3) "
                            "(dashed). Bars: time error.",
    "fig17_fabric.png": "(a) eq. prediction-μ* (small filled) against the measured S/P (large "
                        "open); (b) |μ*_T|/μ* for μ = 0.4 (μ* the fabric prediction) with the "
                        "paper's ≈ 15 % (dashed). Bars: time error.",
}


def cell_text(settings, points):
    """The cells of the main series: the plan's, and the tall one below its boundary."""
    def height(grains):
        heights = [p.height for p in points if p.grains == grains and np.isfinite(p.height)]
        return f", H ≈ {np.mean(heights):.1f} d" if heights else ""
    grains, tall = settings.get("grains", "?"), settings.get("tall")
    text = f"- Grains: {grains}{height(grains)}, cell length L = {settings.get('length', '?')} d"
    if tall:
        text += (f"; below I_g = {tall['below']:g}, {tall['grains']} grains"
                 f"{height(tall['grains'])}: there the {grains}-grain cell reads μ* low by "
                 "more than its errors (docs/finite-size.md, and the checks below)")
    return text


def write_doc(path, document, source, points, skipped, rows, figures, r):
    plan = document.get("plan", "?")
    settings = document.get("settings", {})
    command = "make validation" if plan == "full" else "make validation-quick"
    cpu = sum(p.cpu_seconds for p in points)
    not_steady = [p for p in points if p.verdict != "steady"]
    not_steady_text = (f", {len(not_steady)} not steady (averaged from the monitor's best start, provisionally)"
                       if not_steady else "")
    lines = [
        f"# Validation against da Cruz et al. 2005 ({plan} sweep)",
        "",
        f"Generated by `validation/analyze.py` from `{source}`; reproduce with `{command}` "
        f"(runs `validation/sweep.py{'' if plan == 'full' else ' --quick'}`, then this script).",
        "",
        cell_text(settings, points),
        ("- Each point runs until its steady part gives "
         + ", ".join(f"{k} to ±{v:g}" for k, v in settings["target_error"].items())
         + f" (at most strain {settings.get('max_strain', '?')}); "
         f"{sum(p.stop_reason == 'target_error' for p in points)} of {len(points)} points "
         "reached their targets"
         if settings.get("target_error") else
         "- Each point runs until steady over a shear strain of "
         f"{settings.get('steady_strain', '?')} (at most {settings.get('max_strain', '?')})"),
        f"- Points: {len(points)} analysed, {len(skipped)} skipped"
        + not_steady_text,
        f"- Total CPU time {duration(cpu)} (sum over points), wall time "
        f"{duration(document.get('wall_seconds'))}",
        "- x axes: the measured inertial number I of the central layer (not the target I_g)",
        "",
    ]
    if skipped:
        lines += ["Skipped points:", ""] + [f"- `{name}`: {why}" for name, why in skipped] + [""]
    lines += [
        "## Measured vs paper",
        "",
        "Uncertainties are 1σ: fit covariance scaled by the reduced chi-square (linear fits, "
        "weights from the time errors floored at "
        f"{FLOOR['friction']} for μ* and ν, {FLOOR['coordination']} for Z, "
        f"{FLOOR['log'] * 100:g} % in the log-log fits), or a bootstrap over points for the "
        "nonlinear Z fit. An exact fit (as many points as parameters) carries only the time "
        "errors and is optimistic.",
        "",
        table_text(rows),
        "",
    ]
    if r["ft_sign"] < 0 or r["share_sign"] > 0:
        lines += [
            "Sign of the tangential forces: here f_T < 0 and μ*_T > 0, the opposite of the "
            "paper's signs (f_T > 0, μ*_T < 0). shearcell's T is the component along t = n "
            "rotated by +90° of the same contact force whose normal part enters the stress "
            "tensor; with it, eq. (prediction-μ*) reproduces the measured S/P (rows \"fabric μ* / "
            "measured μ*\"). The tables and Figs. 16(b), 17(b) use |f_T| and |μ*_T|; Figs. 15(c) "
            "and 16(a) show the sign as measured.",
            "",
        ]
    lines += [
        "## Per point",
        "",
        "μ*, ν: value ± time (jackknife) error, with the dispersion over 1 d slabs of the "
        "central layer in parentheses. Steady: the monitor's verdict and the strain the steady "
        "part began at; strain run: total, and the range averaged.",
        "",
        point_table(points),
        "",
        "## Figures",
        "",
    ]
    doc_dir = os.path.dirname(os.path.abspath(path))
    for figure in figures:
        if figure is None:
            continue
        name = os.path.basename(figure)
        rel = os.path.relpath(os.path.abspath(figure), doc_dir)
        lines += [f"![{name}]({rel})", "", FIGURE_CAPTIONS.get(name, ""), ""]
    if r.get("checks"):
        lines += [r["checks"], ""]
    # The findings are written by people from these numbers; they live next to the script
    # so that regenerating the report keeps them.
    findings = os.path.join(os.path.dirname(os.path.abspath(__file__)), "findings.md")
    if os.path.exists(findings):
        with open(findings) as f:
            lines += [f.read().rstrip(), ""]
    else:
        lines += ["## Findings", "", "(none written yet: validation/findings.md)", ""]
    os.makedirs(doc_dir, exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines))


def neighbours(points, I, group, key):
    """The main series' value at I, linear between the two points that bracket I, and its
    error from theirs (None where one has no time error); None outside the series."""
    rows = sorted((p.I,) + p.get(group, key)[::2] for p in points)
    for (x0, y0, e0), (x1, y1, e1) in zip(rows, rows[1:]):
        if x0 <= I <= x1 and x1 > x0:
            w = (I - x0) / (x1 - x0)
            error = (math.hypot((1 - w) * e0, w * e1)
                     if np.isfinite(e0) and np.isfinite(e1) else None)
            return (1 - w) * y0 + w * y1, error
    return None


def checks_section(checks, r):
    """Each check point against the main series at its own measured I: the two bracketing
    points of the same mu and e, and the straight-line fit."""
    if not checks:
        return ""
    lines = ["## Checks of system size and time step", "",
             "Each point below differs from the main series in one setting. It is compared at "
             "its own measured I with the main series (same μ and e): *local* is the linear "
             "interpolation between the two main-series points that bracket that I, and Δ is "
             "the point minus local, in units of their combined time errors in parentheses; "
             "*fit* is the straight-line law (μ* = μ*_min + b I, ν = ν_max − a I), which the "
             "main series itself misses by more than its errors (chi2/dof above), so Δ "
             "against the fit overstates a difference.", "",
             "| point | n | dt/τ_c | H [d] | I | μ* ± time error | local μ* | Δμ* (σ) | "
             "fit μ* | ν ± time error | local ν | Δν (σ) | fit ν |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in checks:
        f, d = r["friction"].get(p.key), r["dilatancy"].get(p.key)
        main = r["groups"].get(p.key, [])
        cells = []
        for group_fit, key in ((f, "friction"), (d, "solid_fraction")):
            value, _, error = p.get("bulk", key)
            fit = group_fit(p.I) if group_fit is not None and group_fit.ok else float("nan")
            local = neighbours(main, p.I, "bulk", key)
            if local is None:
                local_text, delta_text = "-", "-"
            else:
                delta = value - local[0]
                sigma = (math.hypot(error, local[1])
                         if local[1] is not None and np.isfinite(error) else None)
                local_text = f"{local[0]:.4f}"
                delta_text = f"{delta:+.4f}" + ("" if sigma is None else f" ({delta / sigma:+.1f})")
            cells.append(f"{value:.4f} ± {error:.4f} | {local_text} | {delta_text} | {fit:.4f}")
        lines.append(f"| {p.name} | {p.grains} | {p.time_step:g} | {p.height:.1f} | {p.I:.4f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", help="results.json written by validation/sweep.py")
    parser.add_argument("--doc", required=True, help="markdown report to write")
    parser.add_argument("--figures", required=True, help="directory for the PNG figures")
    args = parser.parse_args()
    document, points, skipped = load(args.results)
    for name, why in skipped:
        print(f"skipped {name}: {why}", file=sys.stderr)
    if not points:
        sys.exit("error: no usable point in " + args.results)
    os.makedirs(args.figures, exist_ok=True)
    # The fits use the main series only; the other points check size and time step. Sweeps
    # before the tall low-I cell carried no role: their checks were the points off the plan's.
    grains = document.get("settings", {}).get("grains")
    checks = [p for p in points
              if p.role == "check" or (p.role is None and ((grains and p.grains != grains)
                                                           or p.time_step != 0.01))]
    points = [p for p in points if p not in checks]
    r = analyze(points)
    r["checks"] = checks_section(checks, r)
    groups = r["groups"]
    figures = [
        figure_dilatancy(groups, r["dilatancy"], args.figures),
        figure_friction(groups, r["friction"], r["friction_low"], args.figures),
        figure_energy(points, r["energy"], args.figures),
        figure_fluctuations(points, {"v": r["fluct_v"], "w": r["fluct_w"]}, args.figures),
        figure_coordination(groups, r["coordination"], r["coordination_half"], args.figures),
        figure_mobilization(groups, r["mobilization"], args.figures),
        figure_angular(points, args.figures),
        figure_tangential(groups, r["ft"], args.figures),
        figure_fabric(groups, args.figures),
    ]
    rows = summary_rows(r)
    write_doc(args.doc, document, args.results, points, skipped, rows, figures, r)
    print(table_text(rows))
    print(f"wrote {args.doc} and {sum(f is not None for f in figures)} figures in {args.figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
