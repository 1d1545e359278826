#!/usr/bin/env python3
"""Draws one run's profiles and time series, from the files `shearcell simulate` writes:

  validation/plot_run.py RUN_DIR [--out DIR]

profiles.png: the paper's Fig. 2 panels for this run (nu(y); gammadot(y) with -2 omega(y);
P(y) with S(y)), plus I(y) and mu*(y), with the central layer the bulk values average over
shaded. timeseries.png: H, the central mu* and nu, E_c and Z against shear strain, with the
part the steady-state monitor called steady shaded. Needs python3-matplotlib."""
import argparse
import csv
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    header = [h.split("[")[0] for h in rows[0]]
    columns = {h: [] for h in header}
    for row in rows[1:]:
        for h, v in zip(header, row):
            try:
                columns[h].append(float(v))
            except ValueError:
                columns[h].append(v)
    return columns


def shade_central(ax, summary):
    layer = summary["observables"].get("central_layer") or [None, None]
    if None not in layer:
        ax.axhspan(layer[0], layer[1], color="0.92", zorder=0)


def plot_profiles(run, summary, out):
    p = read_csv(os.path.join(run, "profiles.csv"))
    y = p["y"]
    fig, axes = plt.subplots(1, 5, figsize=(15, 4.5), sharey=True)
    panels = [
        ("solid fraction nu", [("solid_fraction", "-", None)]),
        ("rates [1/T]", [("shear_rate", "-", "gammadot"), ("rotation", "o", "-2 omega")]),
        ("stress [m/T^2]", [("pressure", "-", "P"), ("shear_stress", "o", "S")]),
        ("inertial number I", [("inertial_number", "-", None)]),
        ("friction mu* = S/P", [("friction", "-", None)]),
    ]
    for ax, (label, curves) in zip(axes, panels):
        shade_central(ax, summary)
        for column, style, name in curves:
            values = p[column]
            if column == "rotation":
                values = [-2 * v for v in values]
            if style == "o":
                ax.plot(values, y, "o", ms=2.5, mfc="none", label=name)
            else:
                ax.plot(values, y, "-", lw=1, label=name)
        ax.set_xlabel(label)
        if any(name for _, _, name in curves):
            ax.legend(fontsize=8)
    axes[3].set_xlim(0, 3 * max(1e-9, summary["observables"]["bulk"]["inertial_number"]["value"] or 1))
    axes[4].set_xlim(0, 1)
    axes[0].set_ylabel("y [d]")
    fig.suptitle(f"{summary['scene']['name']}: profiles over strain "
                 f"{summary['observables']['from_strain']:.2f}-{summary['observables']['to_strain']:.2f}"
                 " (grey: central layer)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "profiles.png"), dpi=130)
    plt.close(fig)


def plot_series(run, summary, out):
    s = read_csv(os.path.join(run, "timeseries.csv"))
    shear = [i for i, phase in enumerate(s["phase"]) if phase == "shear"]
    strain = [s["shear_strain"][i] for i in shear]
    panels = [("height", "H [d]"), ("bulk_friction", "mu* (central, contacts)"),
              ("bulk_solid_fraction", "nu (central)"), ("kinetic_energy", "E_c"),
              ("coordination", "Z (central)")]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 10), sharex=True)
    since = summary["steady_state"].get("steady_since")
    for ax, (column, label) in zip(axes, panels):
        values = [s[column][i] for i in shear]
        ax.plot(strain, values, "-", lw=0.8)
        if since is not None:
            ax.axvspan(since, strain[-1], color="0.9", zorder=0)
        ax.set_ylabel(label)
    axes[-1].set_xlabel("shear strain")
    verdict = summary["steady_state"]["verdict"]
    fig.suptitle(f"{summary['scene']['name']}: {verdict}"
                 + (f" since strain {since:.2f} (shaded)" if since is not None else ""))
    fig.tight_layout()
    fig.savefig(os.path.join(out, "timeseries.png"), dpi=130)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    out = args.out or args.run
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(args.run, "summary.json")) as f:
        summary = json.load(f)
    if os.path.exists(os.path.join(args.run, "profiles.csv")):
        plot_profiles(args.run, summary, out)
    plot_series(args.run, summary, out)
    print(f"wrote {out}/profiles.png and {out}/timeseries.png")


if __name__ == "__main__":
    main()
