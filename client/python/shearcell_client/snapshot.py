"""A run's grains as numpy arrays: :class:`Snapshot`.

Two sources (proto/DAEMON.md):

- the live snapshot (``GET /v1/runs/{id}/snapshot``, or ``get_snapshot/v1`` on the ZeroMQ
  snapshot socket): the flowing grains now, in the simulation's order, columns x, y (centres,
  d), vx, vy (d/T), omega (1/T), r (radius, d); no wall grains, no contacts.
- the file ``snapshot.vtu`` (VTK XML, written when the run ends, and until then the grains as
  they are now): every grain, the flowing ones first then the fixed wall's and the moving
  wall's (``kind`` 0, 1, 2), and the contact network: one (i, j) pair per contact with its
  normal and tangential force (m d/T^2; F_ij = N n_ij + T t_ij, the force on j) and whether it
  slides.
"""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

import numpy as np

#: Column names of the live snapshot, in frame order.
SNAPSHOT_COLUMNS = ("x", "y", "vx", "vy", "omega", "r")


@dataclass
class Snapshot:
    """The grains of a run at one instant. Units: lengths in d, velocities in d/T, angular
    velocities in 1/T, forces in m d/T^2 (d the mean grain diameter, T the scene's time
    unit, proto/OUTPUTS.md).

    Attributes:
        run: the run id.
        step: the time step of the snapshot (None when the source does not say).
        time: simulated time, T (None when the source does not say).
        strain: shear strain (from snapshot.vtu; None for the live snapshot).
        cell_length: the periodic length L of the cell along x, d.
        height: the height H between the walls' grain centres (fixed wall at y = 0), d.
        x, y: grain centres, d.
        vx, vy: grain velocities, d/T.
        omega: angular velocities, 1/T.
        radius: radii, d.
        kind: None for the live snapshot (flowing grains only); from snapshot.vtu, per grain
            0 (flowing), 1 (fixed wall) or 2 (moving wall), the flowing grains first.
        contacts: (M, 2) int array of grain indices into the arrays above, one row per
            contact (snapshot.vtu only, else None).
        normal_force, tangential_force: per contact, m d/T^2 (snapshot.vtu only).
        sliding: per contact, True where |T| = mu N (snapshot.vtu only).
    """

    run: str
    step: Optional[int]
    time: Optional[float]
    cell_length: float
    height: float
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    strain: Optional[float] = None
    kind: Optional[np.ndarray] = None
    contacts: Optional[np.ndarray] = None
    normal_force: Optional[np.ndarray] = None
    tangential_force: Optional[np.ndarray] = None
    sliding: Optional[np.ndarray] = None
    source: str = field(default="live")

    @property
    def count(self) -> int:
        """The number of grains in the arrays (flowing grains only for a live snapshot)."""
        return len(self.x)

    @property
    def flowing(self) -> np.ndarray:
        """A boolean mask of the flowing grains (every grain of a live snapshot)."""
        if self.kind is None:
            return np.ones(len(self.x), dtype=bool)
        return self.kind == 0

    @property
    def r(self) -> np.ndarray:
        """The radii (the live snapshot's column name), d."""
        return self.radius

    def __repr__(self) -> str:
        what = f"{self.count} grains"
        if self.contacts is not None:
            what += f", {len(self.contacts)} contacts"
        return f"Snapshot(run={self.run!r}, step={self.step}, {what}, H={self.height:.4g} d)"


def from_columns(run: str, body: Mapping[str, Any], columns: Mapping[str, Sequence[float]],
                 step: Optional[int], time: Optional[float]) -> Snapshot:
    """A live snapshot from snapshot/v1's body and its columns (arrays or sequences)."""
    cols = {name: np.asarray(columns[name], dtype=np.float64) for name in SNAPSHOT_COLUMNS}
    return Snapshot(run=run, step=step, time=time, cell_length=float(body["cell_length"]),
                    height=float(body["height"]), x=cols["x"], y=cols["y"], vx=cols["vx"],
                    vy=cols["vy"], omega=cols["omega"], radius=cols["r"])


def from_frames(run: str, header: Mapping[str, Any], body: Mapping[str, Any],
                frames: Sequence[bytes]) -> Snapshot:
    """A live snapshot from a ZeroMQ snapshot/v1 reply: header, body, six column frames."""
    names = list(body.get("columns", SNAPSHOT_COLUMNS))
    count = int(body["count"])
    if len(frames) != len(names):
        raise ValueError(f"snapshot/v1: {len(frames)} column frames for {len(names)} columns")
    columns = {}
    for name, frame in zip(names, frames):
        if len(frame) != 8 * count:
            raise ValueError(f"snapshot/v1: column {name} has {len(frame)} bytes, not 8 * {count}")
        columns[name] = np.frombuffer(frame, dtype="<f8").astype(np.float64)
    return from_columns(run, body, columns, header.get("step"), header.get("sim_time"))


def _array(element: Optional[ElementTree.Element], dtype, components: int = 1) -> np.ndarray:
    if element is None:
        return np.zeros(0, dtype=dtype)
    values = np.array((element.text or "").split(), dtype=np.float64)
    if components > 1:
        values = values.reshape(-1, components)
    return values.astype(dtype)


def from_vtu(run: str, text: str) -> Snapshot:
    """Every grain and the contact network from snapshot.vtu (proto/OUTPUTS.md)."""
    root = ElementTree.fromstring(text)
    fields = root.find("UnstructuredGrid/FieldData")
    field_data = {} if fields is None else {
        a.get("Name"): float((a.text or "nan").split()[0]) for a in fields.findall("DataArray")}
    piece = root.find("UnstructuredGrid/Piece")
    if piece is None:
        raise ValueError("snapshot.vtu: no Piece")
    n = int(piece.get("NumberOfPoints"))

    def named(section: str, name: str) -> Optional[ElementTree.Element]:
        for a in piece.findall(f"{section}/DataArray"):
            if a.get("Name") == name:
                return a
        return None

    points = _array(piece.find("Points/DataArray"), np.float64, 3)
    velocity = _array(named("PointData", "velocity"), np.float64, 3)
    radius = _array(named("PointData", "radius"), np.float64)
    omega = _array(named("PointData", "omega"), np.float64)
    kind = _array(named("PointData", "kind"), np.int64)
    connectivity = _array(named("Cells", "connectivity"), np.int64)
    offsets = _array(named("Cells", "offsets"), np.int64)
    types = _array(named("Cells", "types"), np.int64)
    normal = _array(named("CellData", "normal_force"), np.float64)
    tangential = _array(named("CellData", "tangential_force"), np.float64)
    sliding = _array(named("CellData", "sliding"), np.int64)

    # Cells: a vertex (type 1) per grain, then a line (type 3) per contact.
    starts = np.concatenate(([0], offsets[:-1])) if len(offsets) else offsets
    lines = types == 3
    pairs = np.stack([connectivity[starts[lines]], connectivity[starts[lines] + 1]], axis=1) \
        if lines.any() else np.zeros((0, 2), dtype=np.int64)
    if len(points) != n:
        raise ValueError(f"snapshot.vtu: {len(points)} points, NumberOfPoints {n}")
    return Snapshot(
        run=run, step=None, time=field_data.get("time"), strain=field_data.get("strain"),
        cell_length=field_data.get("length", float("nan")),
        height=field_data.get("height", float("nan")), x=points[:, 0].copy(),
        y=points[:, 1].copy(), vx=velocity[:, 0].copy() if len(velocity) else np.zeros(n),
        vy=velocity[:, 1].copy() if len(velocity) else np.zeros(n), omega=omega, radius=radius,
        kind=kind, contacts=pairs, normal_force=normal[lines] if len(normal) else None,
        tangential_force=tangential[lines] if len(tangential) else None,
        sliding=(sliding[lines] != 0) if len(sliding) else None, source="snapshot.vtu")
