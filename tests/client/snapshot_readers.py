#!/usr/bin/env python3
"""snapshot.vtu opens in meshio (Debian python3-meshio), which cannot read the legacy
POLYDATA of snapshot.vtk, and holds the same grains and contacts as snapshot.vtk: a run of
`shearcell simulate` is read both ways and compared value for value. Run by ctest with
Debian's interpreter:  snapshot_readers.py SHEARCELL_CLI SCRATCH_DIR"""
import json
import os
import subprocess
import sys

import meshio
import numpy as np


def legacy(path):
    """Points, radius and the contacts' (pair, normal force) of a legacy snapshot.vtk."""
    lines = open(path).read().split("\n")
    i = next(k for k, l in enumerate(lines) if l.startswith("POINTS "))
    n = int(lines[i].split()[1])
    points = np.array([[float(v) for v in lines[i + 1 + k].split()] for k in range(n)])
    pairs = []
    if any(l.startswith("LINES ") for l in lines):
        j = next(k for k, l in enumerate(lines) if l.startswith("LINES "))
        m = int(lines[j].split()[1])
        pairs = [[int(v) for v in lines[j + 1 + k].split()[1:]] for k in range(m)]
    r = next(k for k, l in enumerate(lines) if l.startswith("SCALARS radius"))
    radius = np.array([float(lines[r + 2 + k]) for k in range(n)])
    f = next(k for k, l in enumerate(lines) if l.startswith("SCALARS normal_force"))
    forces = np.array([float(lines[f + 2 + k]) for k in range(n + len(pairs))])[n:]
    return points, radius, np.array(pairs, dtype=int).reshape(-1, 2), forces


def main():
    cli, scratch = sys.argv[1], sys.argv[2]
    os.makedirs(scratch, exist_ok=True)
    scene = {"name": "readers", "seed": 2, "grains": {"count": 150}, "cell": {"length": 12},
             "preparation": {"window": 1.0},
             "run": {"shear_strain": 0.5, "sample_every_strain": 0.05}}
    path = os.path.join(scratch, "scene.json")
    json.dump(scene, open(path, "w"))
    out = os.path.join(scratch, "out")
    subprocess.run([cli, "simulate", path, "--out", out, "-q"], check=True)

    mesh = meshio.read(os.path.join(out, "snapshot.vtu"))
    points, radius, pairs, forces = legacy(os.path.join(out, "snapshot.vtk"))
    failures = []

    def check(ok, what):
        if not ok:
            failures.append(what)

    check(mesh.points.shape == (len(points), 3), f"points {mesh.points.shape}")
    check(np.array_equal(mesh.points, points), "point coordinates differ from snapshot.vtk")
    check(np.array_equal(mesh.point_data["radius"], radius), "radius differs")
    check(mesh.point_data["velocity"].shape == (len(points), 3), "velocity is not 3 components")
    check(set(np.unique(mesh.point_data["kind"])) <= {0, 1, 2}, "kind not in 0, 1, 2")
    blocks = {c.type: (k, c.data) for k, c in enumerate(mesh.cells)}
    check(len(blocks["vertex"][1]) == len(points), "one vertex cell per grain")
    check(np.array_equal(blocks["vertex"][1].ravel(), np.arange(len(points))), "vertex order")
    check(len(pairs) > 0, "a sheared packing has contacts")
    if "line" in blocks:
        k, lines = blocks["line"]
        check(np.array_equal(lines, pairs), "contact pairs differ from snapshot.vtk")
        check(np.array_equal(mesh.cell_data["normal_force"][k], forces), "normal forces differ")
        check(np.all(mesh.cell_data["normal_force"][blocks["vertex"][0]] == 0),
              "vertex cells carry no force")
    else:
        check(False, "no line cells")
    summary = json.load(open(os.path.join(out, "summary.json")))
    check(abs(float(np.ravel(mesh.field_data["strain"])[0]) - summary["shear_strain"]) < 1e-12,
          "field data strain")
    if failures:
        print("FAILED:\n  " + "\n  ".join(failures))
        return 1
    print(f"ok: {len(points)} grains, {len(pairs)} contacts read by meshio {meshio.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
