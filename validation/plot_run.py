#!/usr/bin/env python3
"""Draws one run's profiles and time series, from the files `shearcell simulate` writes:

  validation/plot_run.py RUN_DIR [--out DIR]

profiles.png: the paper's Fig. 2 panels for this run (nu(y); gammadot(y) with -2 omega(y);
P(y) with S(y)), plus I(y) and mu*(y). The central layer the bulk values average over
(observables.central_layer: wall_exclusion from each wall) is shaded, and each bulk value
is drawn across it with its standard error as a band. I(y) and mu*(y) are ratios that
blow up or scatter next to the walls (gammadot and P go to 0 in the wall grains' bins), and
-2 omega(y) jumps there: the rates', I's and mu*'s axes are fitted to the central layer,
drawn bold, with the rest of the profile faint (partly off the axis).

timeseries.png: H, the central mu* and nu, E_c and Z against shear strain. The part the
steady-state monitor called steady is shaded; the averaged value is drawn over the strains
it averages (observables.from_strain to to_strain) with its standard error as a band
(hatched when the average is provisional, a line alone when the error is not estimable);
every control change after the scene's own (summary.json control.history) is a vertical
line labelled with what changed and how (--set, PATCH, patch/v1).

Units as in proto/OUTPUTS.md: lengths in d, time in T, stresses in m/T^2. Reads summaries
written before control.history existed (no markers then). Needs python3-matplotlib
(/usr/bin/python3)."""
import argparse
import csv
import json
import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

BAND = "tab:orange"  # averaged value and its error
CHANGE = "tab:red"  # control changes
STEADY = "0.88"  # the steady part
CENTRAL = "0.93"  # the central layer

# Short names for the control keys (proto/README.md's control block).
CONTROL_NAMES = {"pressure": "P", "inertial_number": "I", "wall_velocity": "V",
                 "gravity": "g", "shear_rate": "gammadot"}
VIA = {"set": "--set", "rest": "PATCH", "zmq": "patch/v1", "scene": "scene",
       "checkpoint": "resumed"}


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


def finite(v):
    return isinstance(v, (int, float)) and math.isfinite(v)


def value_error(entry):
    """(value, error) of a summary value {"value", "error", ...}; None where missing."""
    if not isinstance(entry, dict):
        return None, None
    value, error = entry.get("value"), entry.get("error")
    return (value if finite(value) else None), (error if finite(error) else None)


def dig(summary, *keys):
    node = summary
    for key in keys:
        if not isinstance(node, dict):
            return None
        node = node.get(key)
    return node


def central_layer(summary):
    """[low, high] of the central layer in d, or None."""
    layer = dig(summary, "observables", "central_layer")
    if isinstance(layer, list) and len(layer) == 2 and all(finite(v) for v in layer):
        return layer
    exclusion = dig(summary, "scene", "observables", "wall_exclusion")
    height, _ = value_error(dig(summary, "observables", "height"))
    if finite(exclusion) and height is not None:
        return [exclusion, height - exclusion]
    return None


def number(v, error=None):
    """v to the precision its error has (two significant figures of the error)."""
    if error is None or error <= 0:
        return f"{v:.4g}"
    decimals = max(0, 1 - int(math.floor(math.log10(error))))
    return f"{v:.{decimals}f} ± {error:.{decimals}f}"


def control_changes(summary):
    """[(strain, label)] for every change after the scene's own, oldest first."""
    history = dig(summary, "control", "history")
    if not isinstance(history, list):
        return []
    changes = []
    for before, after in zip(history, history[1:]):
        old, new = before.get("control") or {}, after.get("control") or {}
        parts = [f"{CONTROL_NAMES.get(k, k)} {old.get(k)}→{new[k]}" for k in new
                 if old.get(k) != new[k]]
        via = (after.get("source") or {}).get("via")
        label = ", ".join(parts) or f"generation {after.get('generation')}"
        if via:
            label += f" ({VIA.get(via, via)})"
        if finite(after.get("strain")):
            changes.append((after["strain"], label))
    return changes


def plot_profiles(run, summary, out):
    p = read_csv(os.path.join(run, "profiles.csv"))
    y = p["y"]
    layer = central_layer(summary)
    inside = [layer is not None and layer[0] <= v <= layer[1] for v in y]
    bulk = dig(summary, "observables", "bulk") or {}
    fig, axes = plt.subplots(1, 5, figsize=(16, 5), sharey=True)
    # (x label, [(column, style, legend name, bulk key)], x axis fitted to the central
    # layer with this much room on either side (a fraction of its range) or None: the whole
    # profile). The rates' -2 omega, I and mu* scatter or blow up next to the walls.
    panels = [
        ("solid fraction ν", [("solid_fraction", "-", "ν", "solid_fraction")], None),
        ("rates [1/T]", [("shear_rate", "-", "γ̇", "shear_rate"),
                         ("rotation", "o", "−2ω", None)], 0.6),
        ("stress [m/T²]", [("pressure", "-", "P", "pressure"),
                           ("shear_stress", "o", "S", "shear_stress")], None),
        ("inertial number I", [("inertial_number", "-", "I", "inertial_number")], 0.15),
        ("friction μ* = S/P", [("friction", "-", "μ*", "friction")], 0.15),
    ]
    curve_colors, band_colors = ["C0", "C2"], [BAND, "tab:purple"]
    for ax, (label, curves, room) in zip(axes, panels):
        if layer is not None:
            ax.axhspan(layer[0], layer[1], color=CENTRAL, zorder=0)
        clipped = room is not None and layer is not None
        shown = []  # the values the x axis is fitted to
        for k, (column, style, name, bulk_key) in enumerate(curves):
            values = p[column]
            if column == "rotation":
                values = [-2 * v for v in values]
            color = curve_colors[k]
            marker = dict(ms=2.5, mfc="none") if style == "o" else dict(lw=1.2)
            if clipped:
                # The whole profile faint, the central layer's part bold.
                ax.plot(values, y, style, color=color, alpha=0.3, **marker)
                central = [v if ok else math.nan for v, ok in zip(values, inside)]
                ax.plot(central, y, style, color=color, label=name, **marker)
                shown += [v for v in central if finite(v)]
            else:
                ax.plot(values, y, style, color=color, label=name, **marker)
            value, error = value_error(bulk.get(bulk_key)) if bulk_key else (None, None)
            if value is not None and layer is not None:
                band = band_colors[k]
                if error is not None:
                    ax.fill_betweenx(layer, value - error, value + error, color=band,
                                     alpha=0.35, lw=0, zorder=3)
                ax.plot([value, value], layer, "--", color=band, lw=1.3, zorder=4,
                        label=f"bulk {name} {number(value, error)}")
                shown.append(value)
        if clipped and shown:
            low, high = min(shown), max(shown)
            pad = room * (high - low) or 0.1 * abs(high) or 0.1
            ax.set_xlim(low - pad, high + pad)
        ax.set_xlabel(label)
        ax.legend(fontsize=7.5, loc="best", framealpha=0.9)
    axes[0].set_ylabel("y [d]")
    axes[0].set_ylim(min(y) - 0.1, max(y) + 0.1)
    o = summary.get("observables") or {}
    span = (f"strain {o['from_strain']:.2f}-{o['to_strain']:.2f}"
            if finite(o.get("from_strain")) and finite(o.get("to_strain")) else "the run")
    note = ("grey: central layer y in [%.1f, %.1f] d; the rates', I's and μ*'s axes are fitted "
            "to it (faint: next to the walls, partly off the axis); dashed with band: bulk value "
            "± standard error" % tuple(layer)
            if layer is not None else "no central layer in summary.json")
    fig.suptitle(f"{dig(summary, 'scene', 'name')}: profiles averaged over {span} "
                 f"({o.get('averaged_over', '?')})\n{note}", fontsize=10)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "profiles.png"), dpi=130)
    plt.close(fig)


def band_over(ax, low, high, value, error, provisional, label):
    """The averaged value from strain low to high, its error as a band."""
    if error is not None:
        ax.fill_between([low, high], value - error, value + error, color=BAND,
                        alpha=0.2 if provisional else 0.35, lw=0, zorder=3,
                        hatch="//" if provisional else None)
    ax.plot([low, high], [value, value], "--" if error is None else "-", color=BAND, lw=1.3,
            zorder=4, label=label)


def fit_to_most(ax, values):
    """A few wild samples (mu* of a sample whose central P is near 0 in a small cell) would
    flatten the rest: when the whole range is over 3 times the 1st to 99th percentile's (with
    room), the y axis spans the latter and says how many samples lie off it."""
    data = np.array([v for v in values if finite(v)])
    if data.size < 20:
        return
    low, high = np.percentile(data, [1, 99])
    pad = 0.3 * (high - low) or 0.1 * abs(high) or 0.1
    low, high = low - pad, high + pad
    if data.max() - data.min() < 3 * (high - low):  # a transient, not wild samples: keep all
        return
    off = int(np.sum((data < low) | (data > high)))
    bottom, top = ax.get_ylim()  # keep the bands in view
    ax.set_ylim(max(bottom, low), min(top, high))
    ax.text(0.995, 0.03, f"{off} sample{'s' if off > 1 else ''} off the axis",
            transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color="0.4")


def plot_series(run, summary, out):
    s = read_csv(os.path.join(run, "timeseries.csv"))
    shear = [i for i, phase in enumerate(s["phase"]) if phase == "shear"]
    strain = [s["shear_strain"][i] for i in shear]
    o = summary.get("observables") or {}
    monitor = dig(summary, "steady_state", "series") or {}
    # (column, y label, the averaged value: (key path in summary.json) or a monitor series)
    panels = [("height", "H [d]", ("observables", "height")),
              ("bulk_friction", "μ* (central, contacts)", "friction"),
              ("bulk_solid_fraction", "ν (central)", ("observables", "bulk", "solid_fraction")),
              ("kinetic_energy", "E_c [m d²/T²]", ("observables", "kinetic_energy")),
              ("coordination", "Z (central)", ("observables", "network", "coordination"))]
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 11), sharex=True)
    steady = dig(summary, "steady_state", "verdict") == "steady"
    since = dig(summary, "steady_state", "steady_since")
    provisional = o.get("averaged_over") != "steady"
    low, high = o.get("from_strain"), o.get("to_strain")
    changes = control_changes(summary)
    end = strain[-1] if strain else 0
    for ax, (column, label, source) in zip(axes, panels):
        values = [s[column][i] for i in shear]
        ax.plot(strain, values, "-", lw=0.8, color="C0")
        if steady and finite(since):
            ax.axvspan(since, end, color=STEADY, zorder=0)
        if isinstance(source, str):
            # The curve is the contact part of mu*: its own mean, the monitor's, from the
            # series' start; the reported mu* = S/P (contact + kinetic) is in the label.
            series = monitor.get(source) or {}
            value, error = value_error({"value": series.get("mean"),
                                        "error": series.get("error")})
            start = series.get("start_strain")
            reported, reported_error = value_error(dig(summary, "observables", "bulk", "friction"))
            text = (f"{'provisional ' if not steady else ''}mean {number(value, error)}"
                    if value is not None else "")
            if reported is not None:
                text += f" (reported μ* = S/P {number(reported, reported_error)})"
            if value is not None and finite(start):
                band_over(ax, start, end, value, error, not steady, text)
            elif reported is not None and finite(low) and finite(high):  # no monitor mean yet
                band_over(ax, low, high, reported, reported_error, provisional,
                          f"{'provisional ' if provisional else ''}reported μ* = S/P "
                          f"{number(reported, reported_error)}")
        else:
            value, error = value_error(dig(summary, *source))
            if value is not None and finite(low) and finite(high):
                band_over(ax, low, high, value, error, provisional,
                          f"{'provisional ' if provisional else ''}mean {number(value, error)}"
                          + ("" if error is not None else " (error not estimable)"))
        fit_to_most(ax, values)
        for at, _ in changes:
            ax.axvline(at, color=CHANGE, ls=":", lw=1.2, zorder=5)
        ax.set_ylabel(label)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    for at, text in changes:
        axes[0].annotate(text, (at, 1), xycoords=("data", "axes fraction"),
                         xytext=(3, -3), textcoords="offset points", ha="left", va="top",
                         fontsize=8, color=CHANGE)
    axes[-1].set_xlabel("shear strain γ")
    verdict = dig(summary, "steady_state", "verdict")
    title = f"{dig(summary, 'scene', 'name')}: {verdict}"
    if steady and finite(since):
        title += f" since strain {since:.2f} (grey)"
    if changes:
        title += f"; {len(changes)} control change{'s' if len(changes) > 1 else ''} (red dotted)"
    fig.suptitle(title + "\nbands: averaged value ± standard error over the strains it averages",
                 fontsize=10)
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
    wrote = []
    if os.path.exists(os.path.join(args.run, "profiles.csv")):
        plot_profiles(args.run, summary, out)
        wrote.append("profiles.png")
    plot_series(args.run, summary, out)
    wrote.append("timeseries.png")
    print(f"wrote {out}/{{{','.join(wrote)}}}")


if __name__ == "__main__":
    main()
