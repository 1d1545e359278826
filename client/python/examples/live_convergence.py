#!/usr/bin/env python3
# %% [markdown]
# # A run's convergence, live
#
# Submits `examples/standard.json` to shearcelld, follows it with `Client.watch`, and redraws
# the friction coefficient mu* = S/P and the solid fraction nu of the central layer against
# the shear strain:
#
# - the samples as they come (obs/v1, one every `run.sample_every_strain`),
# - the time average so far with its error bar (the run's `status.observables`: jackknife
#   standard error, null until it can be estimated), one point per redraw, so that the
#   estimate and its error bar can be seen settling,
# - the steady-state verdict (the SteadyState condition): the steady part shaded from
#   `since_strain` once the monitor says steady.
#
# As a script (Debian's interpreter has numpy and matplotlib):
#
#     /usr/bin/python3 client/python/examples/live_convergence.py --url http://127.0.0.1:7600
#     ... --headless convergence.png        # no window: the final figure as a PNG
#     ... --set run.shear_strain=10          # scene overrides, as `shearcell submit --set`
#     ... --run r-0123456789ab              # follow a run already submitted
#
# In Jupyter or VS Code, run the cells (`# %%`) one by one: the figure redraws in place.

# %%
import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
sys.path.insert(0, str(HERE.parent))  # shearcell_client without installing it
REPO = HERE.parent.parent.parent      # client/python/examples -> the repository


def in_notebook() -> bool:
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and "IPKernelApp" in shell.config


parser = argparse.ArgumentParser(description="Plot a run's convergence live.")
parser.add_argument("--url", default=os.environ.get("SHEARCELL_URL", "http://127.0.0.1:7600"))
parser.add_argument("--token", default=os.environ.get("SHEARCELL_TOKEN"))
parser.add_argument("--scene", default=str(REPO / "examples" / "standard.json"))
parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="scene override (the value as JSON, else a string); repeatable")
parser.add_argument("--run", help="follow this run instead of submitting one")
parser.add_argument("--headless", metavar="PNG", help="draw off screen and save the final figure")
args = parser.parse_args([] if in_notebook() else None)

import matplotlib  # noqa: E402

if args.headless:
    matplotlib.use("Agg")
elif not in_notebook() and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    args.headless = "live_convergence.png"
    print(f"no display: drawing off screen into {args.headless}", file=sys.stderr)
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shearcell_client import Client, steady_condition  # noqa: E402

# %% Submit (or pick up) the run
client = Client(args.url, token=args.token)
if args.run:
    run_id = args.run
else:
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        try:
            overrides[key] = json.loads(value)
        except ValueError:
            overrides[key] = value
    run = client.submit(args.scene, labels={"example": "live-convergence"}, overrides=overrides)
    run_id = run["metadata"]["id"]
print(f"following {run_id} on {client.url}", file=sys.stderr)

# %% The figure and what it shows
fig, (ax_mu, ax_nu) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
samples = {"strain": [], "friction": [], "solid_fraction": []}
averages = {"strain": [], "friction": [], "friction_error": [], "solid_fraction": [],
            "solid_fraction_error": []}
latest = {"run": client.get(run_id)}


def value_and_error(observables, key):
    """(value, error) of bulk.<key> in a status.observables document; NaN where absent."""
    entry = ((observables or {}).get("bulk") or {}).get(key) or {}
    value, error = entry.get("value"), entry.get("error")
    return (np.nan if value is None else value), (np.nan if error is None else error)


def record_average(run):
    observables = run["status"].get("observables")
    if not observables:
        return
    strain = observables.get("to_strain")
    if strain is None or (averages["strain"] and strain <= averages["strain"][-1]):
        return
    averages["strain"].append(strain)
    for key in ("friction", "solid_fraction"):
        value, error = value_and_error(observables, key)
        averages[key].append(value)
        averages[key + "_error"].append(error)


def draw():
    run = latest["run"]
    status = run["status"]
    condition = steady_condition(run) or {}
    steady = condition.get("status") == "True"
    since = condition.get("since_strain")
    for ax, key, label in ((ax_mu, "friction", "mu* = S/P"),
                           (ax_nu, "solid_fraction", "nu")):
        ax.clear()
        ax.plot(samples["strain"], samples[key], color="0.7", lw=0.8, label="samples (obs/v1)")
        if averages["strain"]:
            error = np.array(averages[key + "_error"])
            shown = np.isfinite(error)
            ax.plot(averages["strain"], averages[key], "o-", color="C0", ms=3, lw=1,
                    label="average so far")
            if shown.any():
                ax.errorbar(np.array(averages["strain"])[shown],
                            np.array(averages[key])[shown], yerr=error[shown], fmt="none",
                            ecolor="C0", capsize=2, label="± standard error")
        if steady and since is not None:
            ax.axvspan(since, max(samples["strain"] or [since]), color="C2", alpha=0.12,
                       label=f"steady since strain {since:.3g}")
        # A small layer's central-layer samples can spike (S/P with P near 0): the limits
        # follow the bulk of the samples and the averages, not the spikes.
        values = np.array(samples[key] + averages[key], dtype=float)
        values = values[np.isfinite(values)]
        if len(values) > 4:
            low, high = np.percentile(values, [1, 99])
            pad = 0.1 * (high - low) or 0.01
            ax.set_ylim(low - pad, high + pad)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax_mu.legend(loc="upper right", fontsize=8)
    ax_nu.set_xlabel("shear strain")
    mu, mu_error = value_and_error(status.get("observables"), "friction")
    nu, nu_error = value_and_error(status.get("observables"), "solid_fraction")
    verdict = {"True": "steady", "False": "transient"}.get(condition.get("status"), "unknown")

    def shown(value, error):
        if not np.isfinite(value):
            return "n/a"
        return f"{value:.4g} ± {error:.2g}" if np.isfinite(error) else f"{value:.4g} (error n/a)"

    fig.suptitle(f"{run_id}  {status['state']}  strain {status.get('strain', 0):.3g}  "
                 f"verdict {verdict}\nmu* = {shown(mu, mu_error)}, nu = {shown(nu, nu_error)}",
                 fontsize=10)
    fig.tight_layout()


def show():
    """Redraws in place: in a notebook, in a window, or not at all off screen."""
    if in_notebook():
        from IPython.display import clear_output, display
        clear_output(wait=True)
        display(fig)
    elif not args.headless:
        fig.canvas.draw_idle()
        plt.pause(0.001)


if not args.headless and not in_notebook():
    plt.ion()
    plt.show(block=False)

# %% Follow it to the end, redrawing about twice a second
past = client.observables(run_id)  # what came before we started following
for key in samples:
    samples[key].extend(past[key].tolist())
last_draw = 0.0
for event in client.watch(run_id, kinds=("obs", "state")):
    if event["kind"] == "obs":
        if samples["strain"] and event["strain"] <= samples["strain"][-1]:
            continue  # already had it from observables()
        for key in samples:
            samples[key].append(np.nan if event[key] is None else event[key])
    if time.monotonic() - last_draw > 0.5:
        latest["run"] = client.get(run_id)
        record_average(latest["run"])
        if not args.headless:
            draw()
            show()
        last_draw = time.monotonic()

latest["run"] = client.get(run_id)
record_average(latest["run"])
draw()
show()
status = latest["run"]["status"]
print(f"{run_id} {status['state']} at strain {status.get('strain', 0):.4g}", file=sys.stderr)

# %% Keep the figure
if args.headless:
    fig.savefig(args.headless, dpi=110)
    print(f"wrote {args.headless}", file=sys.stderr)
elif not in_notebook():
    plt.ioff()
    plt.show()
