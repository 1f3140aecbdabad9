"""The particle-state CSV: the format of ``[init] state_file`` and of a run's ``final_state.csv``.

Contract: one header row naming the columns of :data:`FINAL_STATE_COLUMNS` (``x, y, z`` and
``diameter`` required, the others optional), one row per particle, reduced units d = m = g = 1.
:func:`read_state_csv` gives named columns (missing velocities and spins are 0, missing ids
are 0..N-1, ``fixed`` is boolean); :func:`write_state_csv` writes every column, sorted by id,
with floats written exactly (``repr``), so that a written file read back is the same state.

The format belongs to the scene (it is an input of a Scene), so the scene package reads it
without importing a later stage; :mod:`bagnold.rundir` re-exports it for the run directory.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

FINAL_STATE_COLUMNS = ("id", "x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz", "diameter", "fixed")
REQUIRED_COLUMNS = ("x", "y", "z", "diameter")


def read_state_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a ``final_state.csv``-style file into named columns (missing velocities are 0)."""
    path = Path(path)
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames is None:
            raise ValueError(
                f"state file {path}: empty file, expected header {FINAL_STATE_COLUMNS}"
            )
        missing = set(REQUIRED_COLUMNS) - set(reader.fieldnames)
        if missing:
            raise ValueError(
                f"state file {path}: missing required columns {sorted(missing)}; "
                f"allowed columns are {list(FINAL_STATE_COLUMNS)}"
            )
        rows = list(reader)
    columns: dict[str, np.ndarray] = {}
    for name in FINAL_STATE_COLUMNS:
        if rows and name in rows[0]:
            columns[name] = np.array([float(r[name]) for r in rows])
        else:
            columns[name] = np.zeros(len(rows))
    if not rows or "id" not in rows[0]:
        columns["id"] = np.arange(len(rows), dtype=float)
    columns["id"] = columns["id"].astype(np.int64)
    columns["fixed"] = columns["fixed"].astype(bool)
    return columns


def write_state_csv(path: Path, ids: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                    angular_velocities: np.ndarray, diameters: np.ndarray,
                    fixed: np.ndarray) -> Path:
    """Write particles (arrays ``(N,)`` and ``(N, 3)``) as a state CSV sorted by id."""
    ids = np.asarray(ids)
    count = ids.shape[0]
    arrays = {"positions": positions, "velocities": velocities,
              "angular_velocities": angular_velocities}
    for name, array in arrays.items():
        if np.shape(array) != (count, 3):
            raise ValueError(f"write_state_csv: {name} has shape {np.shape(array)}, "
                             f"expected ({count}, 3) for {count} ids")
    for name, array in (("diameters", diameters), ("fixed", fixed)):
        if np.shape(array) != (count,):
            raise ValueError(f"write_state_csv: {name} has shape {np.shape(array)}, "
                             f"expected ({count},) for {count} ids")
    order = np.argsort(ids, kind="stable")
    path = Path(path)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(FINAL_STATE_COLUMNS)
        for k in order:
            floats = [*positions[k], *velocities[k], *angular_velocities[k], diameters[k]]
            writer.writerow([int(ids[k])] + [repr(float(v)) for v in floats] + [int(fixed[k])])
    return path
