#!/usr/bin/env python3
"""validation/plot_run.py on a real run (issue 16): a tiny scene sheared to strain 1, resumed
with `--set control.inertial_number=0.2` to strain 2, so that summary.json's control.history
has a change at strain 1. plot_run.py must exit 0, write profiles.png and timeseries.png
(non-empty PNGs), and find that change with its label (its control_changes()).

  plot_run_test.py SHEARCELL WORKDIR"""
import importlib.util
import json
import os
import shutil
import subprocess
import sys

cli, work = sys.argv[1], sys.argv[2]
here = os.path.dirname(os.path.abspath(__file__))
script = os.path.join(here, "..", "..", "validation", "plot_run.py")
shutil.rmtree(work, ignore_errors=True)
os.makedirs(work)
scene = os.path.join(work, "scene.json")
with open(scene, "w") as f:
    json.dump({"name": "plot-test", "grains": {"count": 100}, "cell": {"length": 10},
               "preparation": {"window": 1}, "run": {"shear_strain": 1}}, f)
run = os.path.join(work, "run")
subprocess.run([cli, "simulate", scene, "--out", run, "-q"], check=True)
subprocess.run([cli, "simulate", scene, "--out", run, "--resume", "--set", "run.shear_strain=2",
                "--set", "control.inertial_number=0.2", "-q"], check=True)
out = os.path.join(work, "plots")
subprocess.run([sys.executable, script, run, "--out", out], check=True)
for name in ("profiles.png", "timeseries.png"):
    path = os.path.join(out, name)
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n", f"{name} is not a PNG"
    assert os.path.getsize(path) > 20000, f"{name}: {os.path.getsize(path)} bytes"
spec = importlib.util.spec_from_file_location("plot_run", script)
plot_run = importlib.util.module_from_spec(spec)
spec.loader.exec_module(plot_run)
with open(os.path.join(run, "summary.json")) as f:
    changes = plot_run.control_changes(json.load(f))
assert len(changes) == 1, changes
strain, label = changes[0]
assert abs(strain - 1.0) < 0.01, changes
assert "0.1→0.2" in label and "--set" in label, label
print(f"PASS: both plots written; control change {label!r} at strain {strain:.3f}")
shutil.rmtree(work)
