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
import math
from pathlib import Path

import numpy as np

FINAL_STATE_COLUMNS = ("id", "x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz", "diameter", "fixed")
REQUIRED_COLUMNS = ("x", "y", "z", "diameter")
# |x|, |y|, |z| beyond 2^50 d: a double resolves only 1/4 d there.
MAX_COORDINATE = float(2**50)


def read_state_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a ``final_state.csv``-style file into named columns (missing velocities are 0).

    Refused with a ValueError naming the file (and, for a bad value, the row, counted as
    lines of the file with the header line 1, and the column): a directory or binary file,
    no header, a missing required or an unknown column, a row shorter or longer than the
    header, a value that is not a finite number, an ``id`` that is not an integer, a
    ``fixed`` other than 0 or 1, and a file with no particles.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"state file {path} is a directory, not a CSV file")
    if path.exists() and not path.is_file():  # a FIFO or a device: reading it may never end
        raise ValueError(f"state file {path} is not a regular file (a FIFO, socket or device)")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ValueError(f"state file {path} is not a text (CSV) file") from None
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None or not [h for h in header if h.strip()]:
        raise ValueError(f"state file {path}: empty file, expected header {FINAL_STATE_COLUMNS}")
    header = [h.strip() for h in header]
    missing = set(REQUIRED_COLUMNS) - set(header)
    unknown = [h for h in header if h not in FINAL_STATE_COLUMNS]
    if missing or unknown or len(set(header)) != len(header):
        faults = ([f"missing required columns {sorted(missing)}"] if missing else []) + \
                 ([f"unknown column {unknown[0]!r}"] if unknown else [])
        what = "; ".join(faults) or "a column is repeated"
        raise ValueError(f"state file {path}: {what}; allowed columns are "
                         f"{list(FINAL_STATE_COLUMNS)} (x, y, z, diameter required)")
    values: list[list[float]] = []
    for line, row in enumerate(reader, start=2):
        if not row or not any(cell.strip() for cell in row):
            continue  # blank line
        if len(row) != len(header):
            raise ValueError(f"state file {path}, row {line}: {len(row)} values, the header "
                             f"has {len(header)} columns {header}")
        parsed = []
        for name, cell in zip(header, row):
            try:
                number = float(cell)
            except ValueError:
                number = math.nan
            if not math.isfinite(number):
                raise ValueError(f"state file {path}, row {line}, column {name}: {cell!r} is "
                                 "not a finite number")
            if name == "id" and (number != int(number) or abs(number) > 2**53):
                raise ValueError(f"state file {path}, row {line}, column id: {cell!r} is not "
                                 "an integer in [-2^53, 2^53] (exact as read)")
            if name in ("x", "y", "z") and abs(number) > MAX_COORDINATE:
                raise ValueError(f"state file {path}, row {line}, column {name}: {cell!r} is "
                                 f"beyond +-2^50 d, where a double no longer resolves a contact")
            if name == "fixed" and number not in (0.0, 1.0):
                raise ValueError(f"state file {path}, row {line}, column fixed: {cell!r} must "
                                 "be 0 (mobile) or 1 (fixed)")
            parsed.append(number)
        values.append(parsed)
    if not values:
        raise ValueError(f"state file {path} has a header but no particles")
    table = np.array(values, dtype=float)
    columns: dict[str, np.ndarray] = {}
    for name in FINAL_STATE_COLUMNS:
        columns[name] = (table[:, header.index(name)] if name in header
                         else np.zeros(len(values)))
    if "id" not in header:
        columns["id"] = np.arange(len(values), dtype=float)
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
