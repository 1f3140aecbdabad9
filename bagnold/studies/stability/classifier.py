"""The stability study's classifier: a run directory, any engine's, as stable, blow-up or
failed, from its files alone (the engine's typed stop, ``failure.json``, read by its fields;
the series; the snapshots)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold.rundir import (
    FailureKind,
    RunFailure,
    Snapshot,
    list_snapshots,
    read_failure,
    read_summary,
)
from bagnold.scene import stability

STABLE, BLOW_UP, REFUSED, FAILED = "stable", "blow-up", "refused", "failed"
# Bumped when classify_run_dir or its limits change: a cached outcome of an older classifier
# is classified again (the run itself is not repeated). 3: typed failures (RunFailure).
CLASSIFIER_VERSION = 3


@dataclass
class Outcome:
    """How one probe ended, read from its run directory."""

    outcome: str                      # stable / blow-up / refused / failed
    diverged_quantity: str = ""       # e.g. "kinetic_and_rotational_energy", "max_overlap"
    diverged_value: float | None = None
    step: int | None = None           # the step at which it was detected
    stopped_by: str = ""              # the engine's guard that stopped it, "" when none did
    nan_written: bool = False         # a non-finite number in a written output file
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# The guard that stopped a diverged run, by the kind of its RunFailure (the kinds that are
# divergences, FailureKind.diverged; any other stop is a failure, not a blow-up).
STOPPED_BY: dict[FailureKind, str] = {
    FailureKind.ENERGY_RUNAWAY: "energy guard",
    FailureKind.OVERLAP_BEYOND_BOUND: "overlap bound",
    FailureKind.NON_FINITE_STATE: "non-finite check",
    FailureKind.PARTICLE_ESCAPED: "escape check",
    FailureKind.PARTICLES_LOST: "engine (lost atoms)",
}
# What the series check measures: E_kin + E_rot, the quantity of the engine's energy guard.
ENERGY_QUANTITY = stability.ENERGY_QUANTITY


def _non_finite_in_outputs(run_dir: Path) -> tuple[str, int | None] | None:
    """The first output (series.csv column, snapshot or final state array) holding a NaN or
    an infinity, with its step; None when every written number is finite."""
    series_file = run_dir / "series.csv"
    if series_file.exists():
        series = pd.read_csv(series_file)
        numeric = series.select_dtypes("number")
        bad = ~np.isfinite(numeric.to_numpy(dtype=float))
        if bad.any():
            row, col = np.argwhere(bad)[0]
            return f"series.csv:{numeric.columns[col]}", int(series["step"].iloc[row])
    for path in list_snapshots(run_dir):
        snap = Snapshot.load(path)
        for name in ("positions", "velocities", "angular_velocities", "contact_force"):
            if not np.all(np.isfinite(getattr(snap, name))):
                return f"{path.name}:{name}", int(snap.step)
    final = run_dir / "final_state.csv"
    if final.exists():
        table = pd.read_csv(final).select_dtypes("number")
        if not np.all(np.isfinite(table.to_numpy(dtype=float))):
            return "final_state.csv", None
    return None


def _stop_of(run_dir: Path, summary: dict[str, Any]) -> tuple[RunFailure | None, str]:
    """The run's typed stop (``failure.json``) and the text to report beside the outcome.

    A summary that names a failure without a ``failure.json``, or the runner's
    ``job_error.txt`` (an exception before the engine wrote anything), is a failure of kind
    UNRECORDED: its text is kept as the detail, never parsed."""
    try:
        failure = read_failure(run_dir)
    except ValueError as exc:  # a damaged record: the run failed, and says so
        return RunFailure(FailureKind.UNRECORDED, str(exc), int(summary.get("steps", 0))), \
            str(exc)
    if failure is not None:
        return failure, failure.message
    if summary.get("failure"):
        text = str(summary["failure"])
        return RunFailure(FailureKind.UNRECORDED, text, int(summary.get("steps", 0))), text
    error_file = run_dir / "job_error.txt"
    if error_file.exists():
        lines = error_file.read_text().strip().splitlines()
        text = lines[-1] if lines else "job_error.txt is empty"
        return RunFailure(FailureKind.UNRECORDED, text, 0), text
    return None, ""


def classify_run_dir(run_dir: str | Path, *, max_overlap: float,
                     energy_limit: Callable[[np.ndarray], np.ndarray] | None = None,
                     final_energy_limit: float | None = None,
                     mechanical_energy: Callable[[Any], float] | None = None,
                     mechanical_energy_limit: float | None = None) -> Outcome:
    """Classify a run directory as stable or blow-up (or failed: an engine stop that is not
    a divergence), from its files alone -- any engine's.

    In order: a non-finite number in any written output (``nan_written``); the engine's own
    stop, read from the fields of its ``failure.json`` (:class:`bagnold.rundir.RunFailure`:
    a kind that is a divergence is a blow-up with the record's quantity, value and step,
    :data:`STOPPED_BY` its guard); then the series: an overlap beyond ``max_overlap``,
    kinetic + rotational energy beyond ``energy_limit(time)`` anywhere, or beyond
    ``final_energy_limit`` at the end; last, ``mechanical_energy(snapshot)`` (kinetic +
    potential + elastic) of the last snapshot beyond ``mechanical_energy_limit``. A run
    with none of these is stable; one with a stop of another kind failed. No message is
    read: rewording one changes nothing here.
    """
    run_dir = Path(run_dir)
    try:
        summary = read_summary(run_dir)
    except (FileNotFoundError, ValueError):
        summary = {}
    failure, detail = _stop_of(run_dir, summary)
    corrupt = _non_finite_in_outputs(run_dir)
    result: Outcome | None = None
    if failure is not None and failure.diverged:
        result = Outcome(BLOW_UP, failure.quantity, failure.value, failure.step,
                         STOPPED_BY[failure.kind], detail=detail)
    if corrupt is not None:
        where, step = corrupt
        if result is None:
            result = Outcome(BLOW_UP, where, math.nan, step, "", detail=detail)
        result.nan_written = True
        result.detail = f"{result.detail}; non-finite number written in {where}".lstrip("; ")
        return result
    if result is not None:
        return result
    series_file = run_dir / "series.csv"
    if series_file.exists():
        series = pd.read_csv(series_file)
        overlap = series["max_overlap"].to_numpy(dtype=float)
        if len(overlap) and np.max(overlap) > max_overlap:
            k = int(np.argmax(overlap > max_overlap))
            return Outcome(BLOW_UP, "max_overlap", float(overlap[k]),
                           int(series["step"].iloc[k]), detail=detail)
        energy = (series["kinetic_energy"] + series["rotational_energy"]).to_numpy(float)
        if energy_limit is not None and len(energy):
            limit = energy_limit(series["time"].to_numpy(dtype=float))
            over = energy > limit
            if over.any():
                k = int(np.argmax(over))
                return Outcome(BLOW_UP, ENERGY_QUANTITY, float(energy[k]),
                               int(series["step"].iloc[k]), detail=detail)
        if final_energy_limit is not None and len(energy) and energy[-1] > final_energy_limit:
            return Outcome(BLOW_UP, ENERGY_QUANTITY, float(energy[-1]),
                           int(series["step"].iloc[-1]), detail=detail)
    if mechanical_energy is not None and mechanical_energy_limit is not None \
            and failure is None:
        snapshots = list_snapshots(run_dir)
        if snapshots:
            last = Snapshot.load(snapshots[-1])
            value = mechanical_energy(last)
            if value > mechanical_energy_limit:
                return Outcome(BLOW_UP, "mechanical_energy", float(value), int(last.step),
                               detail=f"mechanical energy {value:.6g} above "
                                      f"{mechanical_energy_limit:.6g}")
    if failure is not None:
        return Outcome(FAILED, detail=f"{failure.kind.value}: {detail}")
    if not summary:
        return Outcome(FAILED, detail="no summary.json: the run did not start")
    return Outcome(STABLE, step=int(summary.get("steps", 0)))


def gravity_energy_limit(k0: float, mobile_mass: float, g: float,
                         factor: float = stability.ENERGY_GUARD_FACTOR
                         ) -> Callable[[np.ndarray], np.ndarray]:
    """``factor`` times the most kinetic + rotational energy gravity can supply from K0 in a
    dissipative packing, against time since the first row
    (:func:`bagnold.scene.stability.gravity_energy_bound`, the bound of the reference
    engine's guard; its factor by default)."""

    def limit(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return factor * np.asarray(stability.gravity_energy_bound(k0, mobile_mass, g,
                                                                  t - t[0]))

    return limit
