"""Tables of columns as numpy arrays: timeseries.csv, profiles.csv, angular.csv, the
observables page and profile/v1, read into a :class:`Table`.

Column names are those of proto/OUTPUTS.md without their unit suffix (``height[d]`` is
``height``); the units are in ``Table.units`` (``""`` for a dimensionless column). Numeric
columns are float64 (``nan`` where the file writes ``nan`` or the JSON writes null), the step
and contact counts int64, the words (``phase``, ``steady``, ``averaged_over``) numpy strings.
"""

from __future__ import annotations

import csv
import io
import re
from typing import Any, Dict, Iterable, List, Mapping, Optional

import numpy as np

_UNIT = re.compile(r"^(?P<name>[^\[]+)\[(?P<unit>[^\]]*)\]$")

#: Word columns of the run files: kept as strings.
WORD_COLUMNS = frozenset({"phase", "steady", "flow", "averaged_over"})
#: Count columns: int64.
COUNT_COLUMNS = frozenset({"step", "contacts"})

#: Units of the observables page columns (obs/v1, messages/obs.schema.json).
OBSERVABLE_UNITS = {
    "step": "steps", "time": "T", "strain": "", "height": "d", "kinetic_energy": "m*d^2/T^2",
    "solid_fraction": "", "friction": "", "inertial_number": "",
    "coordination": "contacts per grain", "wall_pressure": "m/T^2", "wall_shear_stress": "m/T^2",
    "steady": "", "wall_velocity": "d/T", "stress_ratio": "", "wall_inertial_number": "",
    "flow": "",
}

#: Units of the profile/v1 arrays: those of profiles.csv (proto/OUTPUTS.md).
PROFILE_UNITS = {
    "y": "d", "solid_fraction": "", "velocity_x": "d/T", "velocity_y": "d/T",
    "shear_rate": "1/T", "rotation": "1/T", "velocity_fluctuation": "d/T",
    "rotation_fluctuation": "1/T", "contact_xx": "m/T^2", "contact_xy": "m/T^2",
    "contact_yx": "m/T^2", "contact_yy": "m/T^2", "kinetic_xx": "m/T^2", "kinetic_xy": "m/T^2",
    "kinetic_yy": "m/T^2", "sigma_xx": "m/T^2", "sigma_yy": "m/T^2", "sigma_xy": "m/T^2",
    "pressure": "m/T^2", "shear_stress": "m/T^2", "inertial_number": "", "friction": "",
}


class Table(dict):
    """A dict of equal-length numpy arrays, one per column, in file order.

    Attributes:
        units: column name -> unit (``"d"``, ``"T"``, ``"m/T^2"``, ``""`` for none).
        meta: what came with the columns (for a profile: ``from_strain``, ``to_strain``,
            ``samples``, ``averaged_over``; for an observables page: ``run``,
            ``next_since_step``).
    """

    def __init__(self, columns: Mapping[str, np.ndarray] = (),
                 units: Optional[Mapping[str, str]] = None,
                 meta: Optional[Mapping[str, Any]] = None):
        super().__init__(columns)
        self.units: Dict[str, str] = dict(units or {})
        self.meta: Dict[str, Any] = dict(meta or {})

    @property
    def rows(self) -> int:
        """The number of rows (0 for a table without columns)."""
        for column in self.values():
            return len(column)
        return 0

    def where(self, mask: np.ndarray) -> "Table":
        """The rows where ``mask`` holds, e.g. ``t.where(t["phase"] == "shear")``."""
        return Table({k: v[mask] for k, v in self.items()}, self.units, self.meta)

    def __repr__(self) -> str:
        return f"Table({self.rows} rows: {', '.join(self)})"


def _column(name: str, cells: List[str]) -> np.ndarray:
    if name in WORD_COLUMNS:
        return np.array(cells, dtype=str)
    if name in COUNT_COLUMNS:
        try:
            return np.array([int(c) for c in cells], dtype=np.int64)
        except ValueError:
            pass
    return np.array([float(c) if c != "" else np.nan for c in cells], dtype=np.float64)


def parse_csv(text: str) -> Table:
    """A CSV of the run files (a header of ``name[unit]`` cells, one row per line)."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        return Table()
    names, units = [], {}
    for cell in header:
        m = _UNIT.match(cell)
        name, unit = (m["name"], m["unit"]) if m else (cell, "")
        names.append(name)
        units[name] = unit
    rows = [row for row in reader if row]
    cells = list(zip(*rows)) if rows else [() for _ in names]
    return Table({n: _column(n, list(c)) for n, c in zip(names, cells)}, units)


def from_json_columns(columns: Mapping[str, Iterable[Any]], units: Mapping[str, str],
                      meta: Optional[Mapping[str, Any]] = None) -> Table:
    """Columns of a JSON document (arrays with null where undefined) as a Table."""
    out = {}
    # The contract's column order (a JSON object's keys come sorted).
    order = [k for k in units if k in columns] + [k for k in columns if k not in units]
    for name in order:
        values = columns[name]
        values = list(values)
        if name in WORD_COLUMNS:
            out[name] = np.array(values, dtype=str)
        elif name in COUNT_COLUMNS and all(isinstance(v, int) for v in values):
            out[name] = np.array(values, dtype=np.int64)
        else:
            out[name] = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    return Table(out, {k: units.get(k, "") for k in out}, meta)
