"""Report: a study directory rendered as Markdown and a self-contained HTML page.

Takes ``OUT/<study>-<preset>/`` (the study's tables -- ``table.csv`` or ``results.csv``,
``fits.json``, ``claims.json`` -- ``study.json`` and each run's ``profiles.csv``,
``bulk.json``); gives ``report.md`` and ``report.html`` with figures in the paper's style
(Fig 1 profiles for the chute study; Figs 2 and 3 and the hysteresis for the tilt study;
error against cost and convergence with dt for the accuracy study; the measured dt_crit
against the theory for the stability study),
tables and verdicts. Reads files only: it imports neither engines nor studies. Each study's
renderer is one entry of :data:`RENDERERS`, chosen by the ``study`` key of ``study.json``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from bagnold.records import read_study_record
from bagnold.report.accuracy import render_accuracy_report
from bagnold.report.render import render_report as render_chute_report
from bagnold.report.stability import render_stability_report
from bagnold.report.tilt import render_tilt_report

RENDERERS: dict[str, Callable[[str | Path], tuple[Path, Path]]] = {
    "chute": render_chute_report,
    "tilt": render_tilt_report,
    "accuracy": render_accuracy_report,
    "stability": render_stability_report,
}


def render_report(study_dir: str | Path) -> tuple[Path, Path]:
    """``report.md`` and ``report.html`` of a study directory, by the study's own renderer."""
    study = read_study_record(study_dir).study
    if study not in RENDERERS:
        raise ValueError(f"study.json study = {study!r}: no renderer; known: {sorted(RENDERERS)}")
    return RENDERERS[study](study_dir)


__all__ = ["RENDERERS", "render_accuracy_report", "render_chute_report", "render_report",
           "render_stability_report", "render_tilt_report"]
