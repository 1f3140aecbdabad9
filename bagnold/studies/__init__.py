"""Studies: the paper's claims as runnable studies, engine against engine.

Takes a study name, a preset (``smoke``: seconds, for CI; ``quick``: minutes on one machine;
``paper``: the paper's sizes and durations, hours) and the engines to use; builds the study's
jobs (:mod:`bagnold.studies.runner`: content-keyed, resumable, parallel on a process pool or a
Dask cluster), runs them into ``OUT/<study>-<preset>/...`` (run directories, each analysed:
``profiles.csv``, ``bulk.json``) and writes the study's tables (``table.csv`` or
``results.csv``, ``fits.json``, ``claims.json``) and ``study.json``. It reads engines and
analysis; it never imports the report, which reads the tables.

A new study is one module with a ``run_*`` function of the signature below, added to
:data:`STUDIES`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from bagnold.studies.accuracy import run_accuracy_study
from bagnold.studies.chute import PRESETS, chute_scenes
from bagnold.studies.chute import run_study as run_chute_study
from bagnold.studies.runner import check_workers, study_lock
from bagnold.studies.stability import run_stability_study
from bagnold.studies.tilt import run_tilt_study

STUDIES: dict[str, Callable[..., Path]] = {
    "chute": lambda preset, out_dir, engines, workers, dask_address: run_chute_study(
        "chute", preset, out_dir, engines, workers, dask_address),
    "tilt": lambda preset, out_dir, engines, workers, dask_address, **options: run_tilt_study(
        preset, out_dir, engines, workers, dask_address, **options),
    "accuracy": lambda preset, out_dir, engines, workers, dask_address: run_accuracy_study(
        preset, out_dir, engines, workers, dask_address),
    "stability": lambda preset, out_dir, engines, workers, dask_address: run_stability_study(
        preset, out_dir, engines, workers, dask_address),
}


def run_study(name: str = "chute", preset: str = "smoke", out_dir: str | Path = "out",
              engines: list[str] | None = None, workers: int | None = None,
              dask_address: str | None = None, **options: Any) -> Path:
    """Run (or resume) study ``name``; returns its directory. ``options`` go to the study
    (the tilt study's ``phi_margin``). The study directory,
    ``OUT/<name>-<preset>``, is locked for the whole study, all its rounds and tables
    (:func:`bagnold.studies.runner.study_lock`): a second run into it refuses at once."""
    if name not in STUDIES:
        raise ValueError(f"study {name!r} is not one of {sorted(STUDIES)}")
    check_workers(workers, dask_address)
    with study_lock(Path(out_dir) / f"{name}-{preset}"):
        return STUDIES[name](preset, out_dir, engines, workers, dask_address, **options)


__all__ = ["PRESETS", "STUDIES", "chute_scenes", "run_accuracy_study", "run_chute_study",
           "run_stability_study", "run_study", "run_tilt_study"]
