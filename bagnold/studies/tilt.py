"""The tilt study: Fig 2 (bulk phi against theta, Eqs 8-9, theta_r), Fig 3 (Bagnold scaling and
its 2D stress offset), the normal-stress anomaly, sigma_yy's deficit, the 2D hysteresis, and 3D
linear against Hertz -- engine against engine.

Protocol (Ertas et al. 2000; Silbert et al. 2001): a random pile is poured and started flowing
above its maximum angle of stability (``start_tilt``); theta is then stepped *down* by
continuation, each angle starting from the previous angle's final state (positions,
velocities, spins; contact history starts again), and each angle runs until the steady-state
detector says steady or stopped, or until a step cap. Each angle is classified steady /
stopped (theta < theta_r) / accelerating (theta > theta_max) / transient (cap reached). Below
the first stopped angle nothing is run (a static pile stays static; reported ``not-run``). In
2D the sweep then goes back *up* from the stopped (crystallised) state, to show the
hysteresis: flow restarts only above the maximum angle of stability; where failure starts is
measured from the velocity profiles over time (:func:`failure_onset`).

The start run is a *preparation*: it pours the pile and starts its flow; it is labelled so
(``role = preparation``) and never enters a fit or a verdict.

Realisations: each system is run ``realisations`` times (R) with different fill seeds and the
same protocol; realisations are independent chains of jobs, so they run in parallel. Per
angle the *ensemble* (:func:`ensemble_table`) gives every bulk quantity as the mean over the
realisations that are steady there, with the spread between them as the error (an angle is
steady for the ensemble only if every realisation is). With R = 1 the error is a single run's
time-average error, which omits the spread between realisations: engine-against-engine
verdicts are then inconclusive unless the difference is large (beyond the margin).

Laws: every engine the study is given is judged against the reference engine running the
*same law* (:func:`engine_law`). LAMMPS and LIGGGHTS run the system's law (the paper's: Hertz
in 3D, linear in 2D), with the deviations their adapters list (each run's ``summary.json``)
shown beside the verdict. YADE cannot express the paper's Hertz damping; in 3D it runs its
own law, ``hertz-mindlin-yade`` (its adapter's ``own_laws``), and the reference engine then runs
that law too, on the same protocol (angles, realisations and seeds, run policy), so that a
difference of law never reads as a difference of engine. Each law has its own fit
(``fits.json``: ``ENGINE/SYSTEM`` for the system's law, ``ENGINE/SYSTEM/LAW`` for another)
and every claim names its ``law``. An engine that cannot run a system (LIGGGHTS: no 2D
disks) gets one claim row with no verdict, ``status = unsupported``, and the reason.

Only steady angles enter the fits; transient points are shown, never fitted. Verdicts of
agreement are equivalence tests (:func:`bagnold.analysis.statistics.equivalence_test`) with
the margins of one policy (:data:`bagnold.analysis.statistics.DEFAULTS`; ``phi_margin`` can
be changed, ``bagnold study tilt --phi-margin``). Outputs, in ``OUT/tilt-PRESET/``:
``results.csv`` (one row per engine x system x angle x realisation), ``ensemble.csv`` (one
row per engine x system x angle: ensemble means and errors), ``fits.json`` (per engine and
system: Eq 8/9 parameters, theta_r bracketed and fitted, Bagnold offsets, each ``{value,
error}`` with chi2 and dof, the fitted curve's covariance), ``claims.json`` (a verdict per
claim of the paper and per engine against the reference), ``study.json`` (with the policy).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold import adapters
from bagnold.analysis.bulk import FIG3_SURFACE_LAYERS
from bagnold.analysis.failure import FailureFront, failure_front
from bagnold.analysis.statistics import (
    DEFAULTS,
    Ensemble,
    Equivalence,
    EquivalenceVerdict,
    Estimate,
    VerdictPolicy,
    beyond_margin,
    compare_estimates,
    equivalence_test,
)
from bagnold.records import StudyRecord, write_study_record
from bagnold.scene import Scene, laws, paper
from bagnold.studies.runner import Job, JobResult, RunPolicy, run_jobs

STUDY = "tilt"
# The paper's stated values, drawn into the figures and used by the verdicts.
PAPER = {"phi_max_2d": (0.81, 0.01), "phi_max_3d": (0.60, 0.01), "offset_2d": 1.5,
         "linear_over_hertz_strain_rate": 1.35, "syy_deficit_3d": (0.10, 0.15),
         # "For very thin piles, less than about 20 layers, the value of theta_r depends on
         # the depth of the pile"; the paper considers deep piles only (~40 layers in 3D,
         # ~100 in 2D)
         "depth_independent_layers": 20, "deep_layers_3d": 40, "deep_layers_2d": 100}

REFERENCE = "reference"
UNSUPPORTED = "unsupported"


def system_law(dimension: int) -> str:
    """The paper's law of a system: Hertz in 3D, linear in 2D."""
    return laws.HERTZ.name if dimension == 3 else laws.LINEAR.name


def engine_law(engine: str, law: str) -> str:
    """The law ``engine`` runs (and is compared under) in a system of law ``law``: its own
    law where it cannot express the system's (the adapter's ``own_laws``,
    :func:`bagnold.adapters.own_law`: YADE's Hertz-Mindlin damping grows as delta^(1/4), so
    in a Hertz system YADE runs ``hertz-mindlin-yade``, mapped exactly, and is judged
    against the reference engine running that law), else the system's law."""
    return adapters.own_law(engine, law)


def sweep_laws(laws_seen: Sequence[str] | set[str], dimension: int) -> list[str]:
    """The laws of an engine's sweeps among the laws of its rows: all but the 3D linear
    rerun (the linear-vs-Hertz comparison at one angle); the system's law when none is
    left. The system's law first."""
    own = system_law(dimension)
    found = {str(law) for law in laws_seen if isinstance(law, str)}
    if dimension == 3:
        found.discard(laws.LINEAR.name)
    found = found or {own}
    return sorted(found, key=lambda law: (law != own, law))


def fit_key(engine: str, system: str, law: str, dimension: int) -> str:
    """The key of a fit in ``fits.json``: ``ENGINE/SYSTEM`` for the system's law, and
    ``ENGINE/SYSTEM/LAW`` for another law (YADE's own, and the reference engine running it)."""
    if law == system_law(dimension):
        return f"{engine}/{system}"
    return f"{engine}/{system}/{law}"


@dataclass(frozen=True)
class SystemPreset:
    """One system of a preset: size, angles (degrees) and how long each angle runs."""

    dimension: int
    law: str
    lx: float
    ly: float
    count: int
    start_tilt: float
    start_steps: int
    down: tuple[float, ...]
    up: tuple[float, ...]
    chunk_steps: int
    min_steps: int
    max_steps: int
    engines: tuple[str, ...]            # default engines of this system in this preset
    compare_linear_at: float | None = None  # 3D: one angle rerun with the linear law
    sample_every: int = 10000
    series_every: int = 2000
    realisations: int = 1                # independent fills (seeds 1..R), the same protocol
    # The time step. 3D Hertz at 4e-4 is the accuracy study's recommendation for bulk phi
    # within 0.002 on the reference engine (README: its 99 % trend bound on the phi shift is
    # 0.0015 there; LAMMPS's bound allows 8e-4); 2D linear keeps the paper's 1e-4.
    dt: float = paper.PAPER_DT
    # 3D only: the down-sweep as this many parallel branches, each continuing from the start
    # run's flowing state (0: one chain). The paper finds no hysteresis in 3D -- the steady
    # state is set by the tilt alone -- so an angle may start from any flowing state above it;
    # 2D keeps its chain (hysteresis).
    fan_out: int = 0
    # 3D only: the engines other than this one (the reference engine) start each down angle
    # from *its* run at that angle, with the same law and realisation, instead of running a
    # chain of their own: the reference engine prepares the flowing states (10x cheaper than
    # YADE), the other engine runs only the window that judges it. Its runs are then
    # continuations of a state the reference engine brought to that angle; with no
    # hysteresis in 3D the steady state is the angle's whatever the path, and a handover
    # that is not steady on the other engine fails the drift test like any other run.
    prepared_by: str | None = None

    def __post_init__(self) -> None:
        if self.fan_out < 0:
            raise ValueError(f"SystemPreset.fan_out = {self.fan_out}: must be >= 0")
        if self.fan_out and self.dimension != 3:
            raise ValueError(f"SystemPreset.fan_out = {self.fan_out} in {self.dimension}D: "
                             "only 3D may fan out (2D flows are hysteretic, its sweep is a "
                             "chain)")
        if self.prepared_by is not None:
            if self.prepared_by != REFERENCE:
                raise ValueError(f"SystemPreset.prepared_by = {self.prepared_by!r}: only "
                                 f"{REFERENCE!r} prepares states for other engines")
            if self.dimension != 3 or self.up:
                raise ValueError("SystemPreset.prepared_by: only a 3D down-sweep may start "
                                 "from another engine's states (2D flows are hysteretic)")


def _angles(high: float, low: float, step: float) -> tuple[float, ...]:
    n = round((high - low) / step)
    return tuple(round(high - k * step, 3) for k in range(n + 1))


# Sizes and caps chosen by measurement on the 2-core development machine (README, notes).
PRESETS: dict[str, dict[str, SystemPreset]] = {
    "smoke": {
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 6.2, 5.3, 300, 24.0, 20000, (22.0, 20.0), (),
                                 10000, 10000, 20000, ("reference", "lammps"),
                                 compare_linear_at=22.0, sample_every=2000, series_every=500,
                                 realisations=2),
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 20.0, 0.0, 200, 24.0, 20000, (20.0,),
                                  (22.0,), 10000, 10000, 20000, ("reference",),
                                  sample_every=2000, series_every=500),
    },
    "quick": {
        # ~17 layers (the notes' thin quick pile) on a smaller, non-commensurate cross-section;
        # the steady window of such a pile is ~20-22 degrees (measured: flowing from 22.5 to
        # 20.5 degrees, stopped at 20), swept in half degrees.
        # dt = 4e-4 (the accuracy study's 3D Hertz recommendation): a thin pile's mean v_x
        # wanders between levels a few per cent apart, with a correlation time of ~20 t0
        # (measured), so the drift bound needs windows of many hundreds of t0; at dt = 1e-4
        # the 10^6-step cap (100 t0) left every angle transient, at 4e-4 it covers 400 t0.
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 8.3, 4.7, 800, 23.0, 300000,
                                 _angles(22.5, 20.0, 0.5), (), 200000, 400000, 1000000,
                                 ("reference", "lammps"), compare_linear_at=21.5, dt=4e-4),
        # One realisation (R = 1): a second would double the 3D chains and break the
        # 20-minute budget of the main job; its engine verdicts say so.
        # 25 layers: a fill poured at 20 degrees flows, at 16 it stops (measured); the steady
        # 2D window is narrow, so the down-sweep is in half degrees.
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 40.0, 0.0, 1000, 20.0, 300000,
                                  _angles(19.0, 15.5, 0.5), _angles(17.0, 23.0, -1.0),
                                  200000, 400000, 1200000, ("reference",)),
    },
    # The paper's regime at the smallest cost the physics allows (measured here, see
    # docs/studies.md "The deep preset"): 35 layers in 3D, 60 in 2D, R = 3.
    # * Cross-section: 12.4 x 6.2 (2/3 of the paper's 18.6 x 9.3). On the quick preset's
    #   8.3 x 4.7 a 39-layer pile ordered into close-packed layers (S_z/N 0.22-0.86,
    #   bagnold.analysis.ordering) within ~330 t0 at 22 degrees and kept accelerating, also
    #   after the tilt was lowered to 21; on 12.4 x 6.2 it stayed disordered (S_z/N <= 0.02).
    # * Run lengths: from rest at 22 degrees mean v_x approaches its plateau as
    #   exp(-t / tau) with tau ~ 175 t0 at 35-39 layers (tau grows as H^(3/2)); near the
    #   plateau (12.4 x 6.2, t = 570-900 after the pour) its fluctuations have a statistical
    #   inefficiency of 25-31 at 1 t0 sampling (tau_int ~ 15 t0), so 35 effectively
    #   independent samples take ~1000 t0. Hence the start runs 800 t0 and every angle
    #   1000-1500 t0; the paper ran 500-2000 t0 to reach steady state and averaged 200-800.
    # * dt = 4e-4 in 3D (the accuracy study's recommendation, phi bound 0.0015), 1e-4 in 2D.
    # It does not fit the 90-minute budget of a 2-core machine: `bagnold study tilt --preset
    # deep --plan --workers 2` prints its core-hours; run it with --workers N or --dask.
    "deep": {
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 12.4, 6.2, 3084, 22.0, 2_000_000,
                                 _angles(22.0, 19.5, 0.5), (), 625_000, 2_500_000, 3_750_000,
                                 ("reference", "lammps"), dt=4e-4, sample_every=5000,
                                 series_every=2500, realisations=3, fan_out=2),
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 30.0, 0.0, 1860, 22.0, 6_000_000,
                                  _angles(21.0, 17.0, 0.5), _angles(18.0, 26.0, -1.0),
                                  1_000_000, 3_000_000, 6_000_000, ("reference",),
                                  sample_every=20000, series_every=10000, realisations=3),
    },
    # YADE's spot check: the quick pile in 3D, YADE against the reference engine running
    # YADE's own law (and the paper's law beside it). YADE runs ~0.85 M particle-steps/s, a
    # tenth of the reference engine, so the reference engine prepares the flowing state at
    # each angle (its own chain from the pour at 23 degrees, as the quick preset's) and YADE
    # runs only the window that judges it, from that state (prepared_by). Windows, measured
    # with the reference engine running YADE's law at 22 degrees on this pile: after t ~ 400
    # mean v_x wanders between 1.78 and 2.07 (100 t0 block means) with ~28 t0 between
    # independent samples (statistical inefficiency 35 at 0.8 t0 sampling), so 1200 t0 left
    # it transient (19.5 independent samples; drift bound 9.1 % against the 5 % allowed).
    # The bound needs ~35 samples and a longer baseline: 1000-2400 t0 per angle.
    "spot": {
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 8.3, 4.7, 800, 23.0, 300000,
                                 _angles(22.0, 21.0, 0.5), (), 500_000, 2_500_000, 6_000_000,
                                 ("reference", "yade"), dt=4e-4, realisations=3,
                                 prepared_by=REFERENCE),
    },
    "paper": {
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, paper.THREE_D.lx, paper.THREE_D.ly,
                                 paper.THREE_D.count, 26.0, 5_000_000,
                                 _angles(25.0, 19.0, 0.5), (), 1_000_000, 5_000_000,
                                 20_000_000, ("reference", "lammps", "liggghts", "yade"),
                                 compare_linear_at=22.0, realisations=3, fan_out=4),
        "2d-linear": SystemPreset(2, laws.LINEAR.name, paper.TWO_D.lx, 0.0,
                                  paper.TWO_D.count, 24.0, 5_000_000,
                                  _angles(22.0, 16.0, 0.5), _angles(17.0, 25.0, -1.0),
                                  1_000_000, 5_000_000, 20_000_000, ("reference", "lammps"),
                                  realisations=3),
    },
}


def pile_layers(p: SystemPreset) -> float:
    """The pile's depth in layers (d): its grains' volume (area in 2D) over the cross-section
    and the paper's phi_max (the bulk of a flowing pile is a little looser, so this is a
    slight underestimate)."""
    phi = PAPER["phi_max_3d" if p.dimension == 3 else "phi_max_2d"][0]
    grain = math.pi / 6.0 if p.dimension == 3 else math.pi / 4.0
    section = p.lx * p.ly if p.dimension == 3 else p.lx
    return p.count * grain / (section * phi)


def regime_caveat(p: SystemPreset) -> str | None:
    """Why a pile is outside the paper's regime, in words; None when it is deep enough."""
    layers = pile_layers(p)
    limit = PAPER["depth_independent_layers"]
    if layers >= limit:
        return None
    deep = PAPER["deep_layers_3d" if p.dimension == 3 else "deep_layers_2d"]
    return (f"thin pile: about {layers:.0f} layers, below the paper's regime (theta_r depends "
            f"on the depth below about {limit} layers; the paper's {p.dimension}D piles are "
            f"about {deep} deep): theta_r, phi(theta) and the flows near theta_r are a thin "
            "pile's, not the deep-pile values the paper's claims are about")


def _contact(law: str, dimension: int) -> dict[str, Any]:
    """The ``[contact]`` table of ``law`` in the paper's system of ``dimension``
    (:meth:`bagnold.scene.paper.PaperSystem.contact`: Table I for the paper's laws; an
    engine's own law with its registry defaults, clamped as its engine runs it, on every
    engine alike)."""
    return paper.system(dimension).contact(law)


def _scene(p: SystemPreset, tilt: float, law: str, name: str, state_file: Path | None,
           seed: int = 1, precision: str = "double") -> Scene:
    system = paper.system(p.dimension)
    run: dict[str, Any] = {"dt": p.dt, "steps": p.max_steps, "sample_every": p.sample_every,
                           "series_every": p.series_every}
    if precision != "double":  # written only when not the default: old keys stay
        run["precision"] = precision
    data: dict[str, Any] = {
        "name": name, "dimension": p.dimension, "seed": seed, "box": system.box(p.lx, p.ly),
        "gravity": {"tilt_deg": tilt}, "contact": _contact(law, p.dimension), "run": run,
    }
    if state_file is None:
        data["bottom"] = system.bottom.as_dict()
        data["fill"] = {"count": p.count}
    else:
        data["init"] = {"state_file": str(state_file)}
    return Scene.from_dict(data)


def tilt_jobs(preset: str, study_dir: Path, engines: Sequence[str] | None = None,
              systems: Sequence[str] | None = None,
              installed: Collection[str] | None = None,
              precision: dict[str, str] | None = None) -> list[Job]:
    """Every job of the tilt study: per system, engine and realisation, a start (the
    preparation), the down-sweep, (2D) the up-sweep, (3D) the linear-law comparison.

    Each engine runs the law :func:`engine_law` gives it (YADE in 3D: ``hertz-mindlin-yade``);
    for every such law that is not the system's, the reference engine (when it is among the
    engines) runs the same chains with that law too -- the same angles, realisations, seeds
    and run policy -- to be compared with. ``installed``: only these engines run (the others
    are left out before that pairing, so that no reference chain is run for an engine that
    is not there).

    Realisation ``k`` (1..R) fills the pile with seed ``k``; with R > 1 its jobs are named
    ``SYSTEM/ENGINE/rK/...`` and run in ``SYSTEM/ENGINE/rK/``, with R = 1 in
    ``SYSTEM/ENGINE/`` as before. Each realisation is an independent chain. A chain of a law
    other than the system's has the law in its jobs' names (``down-22-hertz-mindlin-yade``).
    ``precision``: system -> the reference engine's ``[run] precision`` there (default double;
    "mixed" only where an accuracy study permits it, :func:`mixed_precision_permits`); the
    other engines compute in double whatever it says."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    jobs: list[Job] = []
    for system, p in PRESETS[preset].items():
        if systems is not None and system not in systems:
            continue
        chosen = tuple(e for e in (p.engines if engines is None else tuple(engines))
                       if installed is None or e in installed)
        pairs = [(engine, engine_law(engine, p.law)) for engine in chosen]
        if REFERENCE in chosen:
            # the reference engine runs each other engine's own law on the same protocol
            pairs += [(REFERENCE, law) for law in
                      sorted({law for _, law in pairs} - {p.law})]
        if p.prepared_by is not None:
            if REFERENCE not in chosen and any(e != REFERENCE for e, _ in pairs):
                raise ValueError(
                    f"preset {preset!r}, system {system!r}: the other engines' angles start "
                    f"from the {REFERENCE} engine's states (prepared_by); include it")
            # the preparing chains first, so that every handover finds its state's job
            pairs.sort(key=lambda pair: pair[0] != p.prepared_by)
        prepared: dict[tuple[str, int], dict[float, Job]] = {}
        for engine, law in pairs:
            chosen_precision = ((precision or {}).get(system, "double")
                                if engine == REFERENCE and laws.get(law).mixed_kernel
                                else "double")
            for k in range(1, p.realisations + 1):
                if p.prepared_by is not None and engine != p.prepared_by:
                    jobs += _handover(system, engine, p, k, study_dir, law,
                                      prepared[(law, k)])
                    continue
                chain = _chain(system, engine, p, k, study_dir, law, chosen_precision)
                prepared[(law, k)] = {j.labels["tilt_deg"]: j for j in chain
                                      if j.labels["sweep"] == "down" and j.labels["law"] == law}
                jobs += chain
    return jobs


def down_branches(p: SystemPreset) -> list[tuple[float, ...]]:
    """The down-sweep's angles as chains: one chain of every angle, or (3D ``fan_out = n``)
    n interleaved chains, each in falling tilt and starting from the start run, so that
    neighbouring angles run side by side and each branch steps down by n angle steps."""
    if p.fan_out <= 1 or len(p.down) <= 1:
        return [tuple(p.down)]
    n = min(p.fan_out, len(p.down))
    return [tuple(p.down[b::n]) for b in range(n)]


def _handover(system: str, engine: str, p: SystemPreset, realisation: int, study_dir: Path,
              law: str, states: dict[float, Job]) -> list[Job]:
    """The jobs of one realisation on an engine whose angles start from another engine's
    (``p.prepared_by``) runs at the same angle, law and realisation (``states``: tilt -> that
    job): per down angle one run under the sweep's policy, skipped where the preparing run
    stopped (no flowing state to hand over). No start run: the preparing chain's is the
    preparation."""
    until = RunPolicy(p.max_steps, p.chunk_steps, p.min_steps, True)
    jobs = []
    for tilt in p.down:
        source = states[tilt]
        name, run_dir = _job_place(system, engine, p, realisation, study_dir, "down", tilt, law)
        scene = _scene(p, tilt, law, name.replace("/", "_"),
                       Path(source.run_dir) / "final_state.csv", seed=realisation)
        labels = {"system": system, "dimension": p.dimension, "law": law, "tilt_deg": tilt,
                  "sweep": "down", "engine": engine, "realisation": realisation,
                  "prepared_by": source.engine}
        jobs.append(Job(name, engine, scene, run_dir, until, source.name,
                        frozenset({"stopped"}), labels))
    return jobs


def _job_place(system: str, engine: str, p: SystemPreset, realisation: int, study_dir: Path,
               kind: str, tilt: float, law: str) -> tuple[str, Path]:
    """A job's name (the study's key: stable, so a rerun resumes it) and run directory:
    ``SYSTEM/ENGINE[/rR]/KIND-TILT[-LAW]``, the realisation only when the preset has several,
    the law only when it is not the system's."""
    tag = "" if p.realisations == 1 else f"r{realisation}/"
    suffix = "" if law == p.law else f"-{law}"
    leaf = f"{kind}-{tilt:g}{suffix}"
    root = study_dir / system / engine
    return f"{system}/{engine}/{tag}{leaf}", (root / tag.rstrip("/") if tag else root) / leaf


def _chain(system: str, engine: str, p: SystemPreset, realisation: int, study_dir: Path,
           law: str | None = None, precision: str = "double") -> list[Job]:
    """The jobs of one realisation of one system on one engine running ``law`` (default: the
    system's), in dependency order. The linear-law comparison (3D, reference engine) follows
    the system's law only."""
    sweep_law = p.law if law is None else laws.get(law).name

    def job(kind: str, tilt: float, law: str, depends: Job | None, policy: RunPolicy,
            skip: frozenset[str] = frozenset()) -> Job:
        name, run_dir = _job_place(system, engine, p, realisation, study_dir, kind, tilt, law)
        state = None if depends is None else Path(depends.run_dir) / "final_state.csv"
        scene = _scene(p, tilt, law, name.replace("/", "_"), state, seed=realisation,
                       precision=precision if laws.get(law).mixed_kernel else "double")
        labels = {"system": system, "dimension": p.dimension, "law": law, "tilt_deg": tilt,
                  "sweep": kind, "engine": engine, "realisation": realisation}
        return Job(name, engine, scene, run_dir, policy, depends.name if depends else None,
                   skip, labels)

    jobs: list[Job] = []
    until = RunPolicy(p.max_steps, p.chunk_steps, p.min_steps, True)
    start = job("start", p.start_tilt, sweep_law, None,
                RunPolicy(p.start_steps, p.start_steps, 0, False))
    jobs.append(start)
    previous = start
    down_jobs: dict[float, Job] = {}
    branches = down_branches(p)
    for branch in branches:
        previous = start
        for tilt in branch:
            previous = job("down", tilt, sweep_law, previous, until, frozenset({"stopped"}))
            down_jobs[tilt] = previous
            jobs.append(previous)
    if len(branches) > 1:  # the up-sweep (2D only, never fanned out) follows the whole sweep
        previous = down_jobs[p.down[-1]] if p.down else start
    for tilt in p.up:
        # once the pile has failed, a higher tilt flows too: nothing more to learn
        previous = job("up", tilt, sweep_law, previous, until,
                       frozenset({"steady", "accelerating", "transient"})
                       if previous.labels["sweep"] == "up" else frozenset())
        jobs.append(previous)
    if p.compare_linear_at is not None and p.compare_linear_at in down_jobs \
            and engine == REFERENCE and sweep_law == p.law:
        jobs.append(job("down", p.compare_linear_at, laws.LINEAR.name,
                        down_jobs[p.compare_linear_at], until))
    return jobs


# ---- results ------------------------------------------------------------------------------
RESULT_COLUMNS = (
    "engine", "system", "dimension", "law", "sweep", "role", "realisation", "tilt_deg",
    "status", "regime", "phi",
    "phi_err", "mean_vx", "surface_vx", "stress_ratio", "stress_ratio_err",
    "normal_stress_anomaly", "normal_stress_anomaly_err", "syy_deficit", "syy_deficit_err",
    "bagnold_coefficient", "bagnold_coefficient_err", "bagnold_offset", "bagnold_offset_err",
    "bagnold_coefficient_no_offset", "bagnold_coefficient_no_offset_err",
    "fig3_coefficient", "fig3_coefficient_err", "fig3_offset", "fig3_offset_err",
    "fig3_coefficient_no_offset", "fig3_coefficient_no_offset_err", "steps",
    "wall_seconds", "particle_steps_per_second", "engine_version", "deviations",
    "deviation_ids", "run_dir",
    "reason", "failure_onset_height", "failure_onset_height_err", "failure_onset_fraction",
    "failure_onset_time", "failure_onset_band_top", "failure_front_speed",
    "failure_front_speed_err", "failure_reason",
)


# A "steady" pile whose mean velocity stays below this (in sqrt(g d)) creeps; it is not a
# flow. Flowing states near theta_r in the quick preset move at 0.15 (2D) to 0.5 (3D) sqrt(gd)
# or faster, piles left below theta_r creep at ~0.005: the threshold lies between, a factor of
# three below the slowest flow. The steady-state detector's own rest criterion (0.01) is
# kept for the runner; the study adds this one, and says so in the row's reason.
CREEP_VELOCITY = 0.05
PREPARATION = ("preparation: pours the pile and starts it flowing; never "
               "fitted or judged")


DEVIATION_SEPARATOR = "; "


def run_deviations(run_dir: str | Path) -> list[dict[str, str]] | None:
    """The deviations from its law a run lists (its ``summary.json``: the adapter's
    ``deviations``, each ``{id, equation, description, effect}``); None without a readable
    summary."""
    from bagnold.rundir import read_summary

    if not run_dir:
        return None
    try:
        listed = read_summary(Path(run_dir)).get("deviations")
    except (OSError, ValueError):
        return None
    if not isinstance(listed, list):
        return None
    return [d for d in listed if isinstance(d, dict) and isinstance(d.get("id"), str)]


def results_table(results: Sequence[JobResult]) -> pd.DataFrame:
    rows = []
    for r in results:
        regime, reason = r.regime, r.reason
        mean_vx = r.row.get("mean_vx")
        if regime == "steady" and mean_vx is not None and abs(mean_vx) < CREEP_VELOCITY:
            regime = "stopped"
            reason = (f"creeping, counted as stopped: mean v_x {mean_vx:.3g} < "
                      f"{CREEP_VELOCITY} sqrt(g d) (the detector found a steady creep)")
        if r.row.get("layered") and regime not in ("stopped", None):
            # a sliding crystal is not the paper's disordered flow (bagnold.analysis.ordering)
            reason = f"{regime} but layered, never fitted: {r.row.get('layering_reason')}"
            regime = "layered"
        if r.labels.get("sweep") == "start":
            reason = f"{PREPARATION}; {reason}" if reason else PREPARATION
        row = {**r.labels, "status": r.status, "regime": regime, "steps": r.steps,
               "wall_seconds": r.wall_seconds, "run_dir": r.run_dir, "reason": reason,
               "role": "preparation" if r.labels.get("sweep") == "start" else "measurement"}
        row.setdefault("realisation", 1)
        for key, value in r.row.items():
            if key not in ("tilt_deg", "dimension", "run_dir", "regime", "steps"):
                row[key] = value
        if r.status == "done":
            listed = run_deviations(r.run_dir)
            if listed is not None:
                row["deviation_ids"] = DEVIATION_SEPARATOR.join(d["id"] for d in listed)
        if r.status == "done" and r.labels.get("sweep") == "up" and r.regime != "stopped":
            front = failure_onset(Path(r.run_dir))
            if front is not None and front.failed:
                speed = front.front_speed
                row.update({
                    "failure_onset_height": front.onset_height,
                    "failure_onset_height_err": front.onset_height_error,
                    "failure_onset_fraction": front.onset_fraction,
                    "failure_onset_band_top": front.onset_band_top,
                    "failure_onset_time": front.onset_time,
                    "failure_front_speed": math.nan if speed is None else speed.value,
                    "failure_front_speed_err": math.nan if speed is None else speed.error,
                    "failure_reason": front.reason})
        rows.append(row)
    table = pd.DataFrame(rows)
    for column in RESULT_COLUMNS:
        if column not in table:
            table[column] = np.nan
    extra = [c for c in table.columns if c not in RESULT_COLUMNS]
    return table[list(RESULT_COLUMNS) + extra]


# The bulk quantities of the ensemble: mean over the steady realisations, the spread between
# them as the error (R >= 2), or the single run's own error (R = 1; NaN where it has none).
ENSEMBLE_QUANTITIES = ("phi", "mean_vx", "surface_vx", "stress_ratio", "normal_stress_anomaly",
                       "syy_deficit", "fig3_coefficient", "fig3_offset",
                       "fig3_coefficient_no_offset")
ENSEMBLE_KEYS = ("engine", "system", "dimension", "law", "sweep", "tilt_deg")


def _measurements(table: pd.DataFrame) -> pd.DataFrame:
    """Every row but the preparations (the start runs)."""
    if "role" in table:
        return table[table["role"].fillna("measurement") != "preparation"]
    return table[table["sweep"] != "start"]


def ensemble_table(table: pd.DataFrame) -> pd.DataFrame:
    """One row per engine x system x law x sweep x angle over its realisations (runs that
    are ``done``; preparations left out): ``realisations`` (how many ran), ``n_steady``,
    ``regimes`` (e.g. ``steady x2, transient x1``), ``regime`` (``steady`` / ``stopped``
    when every realisation is, ``mixed`` when some are steady and some not, else the most
    common one), ``error_kind`` (``realisations`` when at least two are steady: each
    quantity's error is their spread / sqrt(n); ``time-average`` for one: the run's own
    error) and per quantity ``Q``, ``Q_err``, ``Q_spread`` (NaN for one run)."""
    rows = []
    done = _measurements(table)
    done = done[done["status"] == "done"]
    if "realisation" not in done:
        done = done.assign(realisation=1)
    for key, group in done.groupby(list(ENSEMBLE_KEYS), dropna=False, sort=True):
        regimes = group["regime"].fillna("none").astype(str)
        counts = regimes.value_counts()
        steady = group[regimes == "steady"]
        n, n_steady = len(group), len(steady)
        if n_steady == n:
            regime = "steady"
        elif (regimes == "stopped").all():
            regime = "stopped"
        elif n_steady:
            regime = "mixed"
        else:
            regime = str(counts.index[0])
        row: dict[str, Any] = dict(zip(ENSEMBLE_KEYS, key))
        row.update({"realisations": n, "n_steady": n_steady, "regime": regime,
                    "regimes": ", ".join(f"{r} x{c}" for r, c in counts.items()),
                    "error_kind": "realisations" if n_steady >= 2 else "time-average"})
        for q in ENSEMBLE_QUANTITIES:
            values = steady[q].to_numpy(float) if q in steady else np.array([])
            values = values[np.isfinite(values)]
            if values.size >= 2:
                spread = float(values.std(ddof=1))
                row.update({q: float(values.mean()), f"{q}_err": spread / math.sqrt(values.size),
                            f"{q}_spread": spread, f"{q}_n": int(values.size)})
            elif values.size == 1:
                err = steady[f"{q}_err"].to_numpy(float) if f"{q}_err" in steady else [math.nan]
                err = [e for e in err if math.isfinite(e)] or [math.nan]
                row.update({q: float(values[0]), f"{q}_err": float(err[0]),
                            f"{q}_spread": math.nan, f"{q}_n": 1})
            else:
                row.update({q: math.nan, f"{q}_err": math.nan, f"{q}_spread": math.nan,
                            f"{q}_n": 0})
        rows.append(row)
    columns = list(ENSEMBLE_KEYS) + ["realisations", "n_steady", "regime", "regimes",
                                     "error_kind"] + [
        f"{q}{suffix}" for q in ENSEMBLE_QUANTITIES for suffix in ("", "_err", "_spread", "_n")]
    return pd.DataFrame(rows, columns=columns)


def ensemble_of(row: pd.Series, quantity: str = "phi") -> Ensemble | None:
    """The :class:`~bagnold.analysis.statistics.Ensemble` of one ensemble-table row: the
    realisations' mean and spread, or one run with its time-average error; None without a
    finite value and error."""
    value, error = row.get(quantity), row.get(f"{quantity}_err")
    n = int(row.get(f"{quantity}_n", 1) or 0)
    if value is None or error is None or not (math.isfinite(value) and math.isfinite(error)):
        return None
    if n >= 2:
        return Ensemble(float(value), float(row[f"{quantity}_spread"]), n)
    return Ensemble.single_run(Estimate(float(value), float(error)))


def failure_onset(run_dir: Path) -> FailureFront | None:
    """Where a static pile starts to fail and how fast the failure climbs
    (:func:`bagnold.analysis.failure.failure_front` on the run's snapshots); None without
    snapshots."""
    from bagnold.rundir import read_snapshots

    snaps = read_snapshots(run_dir)
    return failure_front(snaps) if snaps else None


# ---- fits and claims ------------------------------------------------------------------------
def _est(value: float, error: float) -> dict[str, float | None]:
    ok = math.isfinite(value)
    return {"value": value if ok else None,
            "error": error if ok and math.isfinite(error) else None}


def _steady(table: pd.DataFrame) -> pd.DataFrame:
    """Steady runs with a bulk phi; never a preparation."""
    t = _measurements(table)
    ok = (t["regime"] == "steady") & t["phi"].notna()
    if "status" in t:
        ok &= t["status"] == "done"
    return t[ok]


def _steady_ensembles(ensembles: pd.DataFrame) -> pd.DataFrame:
    return ensembles[(ensembles["regime"] == "steady") & ensembles["phi"].notna()]


def _errors_text(realisations: int) -> str:
    if realisations >= 2:
        return f"the spread between {realisations} realisations (standard error of their mean)"
    return ("a single run's time-average error (R = 1): it omits the spread between "
            "realisations, so chi2 and every engine-against-engine verdict rest on errors that "
            "may be too small")


def fit_system(table: pd.DataFrame, dimension: int) -> dict[str, Any]:
    """Eq 8 (2D) / Eq 9 (3D), theta_r (bracket and fit) and the Bagnold offset for one
    engine and system (its down-sweep, main law; one row per run and realisation). The
    fit is to the ensemble means of the angles steady in every realisation, weighted by
    their errors (:func:`ensemble_table`); chi2/dof says whether those errors describe the
    scatter about the curve."""
    from bagnold.analysis import estimate_angle_of_repose, fit_phi_tilt_2d, fit_phi_tilt_3d

    out: dict[str, Any] = {"equation": "Eq 8" if dimension == 2 else "Eq 9"}
    runs = _measurements(table)
    ran = runs[(runs["status"] == "done") & runs["regime"].notna()]
    ensembles = ensemble_table(runs)
    steady = _steady_ensembles(ensembles)
    realisations = int(ensembles["realisations"].max()) if len(ensembles) else 0
    out["realisations"] = realisations
    out["errors"] = _errors_text(int(steady["phi_n"].min()) if len(steady) else realisations)
    out["steady_angles"] = sorted(float(t) for t in steady["tilt_deg"])
    out["mixed_angles"] = sorted(float(t) for t in ensembles[ensembles["regime"] == "mixed"]
                                 ["tilt_deg"])
    theta_r_bracket = None
    flowing = ran["regime"] != "stopped"
    if flowing.any() and (~flowing).any():
        # every realisation's runs: a bracket as wide as the realisations disagree
        bracket = estimate_angle_of_repose(ran["tilt_deg"].to_numpy(), flowing.to_numpy())
        theta_r_bracket = bracket.theta_r_deg
        out["theta_r_bracket"] = {**bracket.to_dict(), **_est(bracket.theta_r_deg.value,
                                                              bracket.theta_r_deg.error)}
    else:
        out["theta_r_bracket"] = None
        out["theta_r_bracket_reason"] = ("no stopped angle" if flowing.all() else
                                         "no flowing angle")
    theta = steady["tilt_deg"].to_numpy(float)
    phi = steady["phi"].to_numpy(float)
    phi_err = steady["phi_err"].to_numpy(float)
    errors = phi_err if np.all(np.isfinite(phi_err) & (phi_err > 0)) else None
    need = 3
    if len(theta) < need:
        out["fit"] = None
        out["fit_reason"] = f"{len(theta)} steady angle(s), need >= {need}"
        return out
    try:
        if dimension == 2:
            # theta_r from the bracket when there is one (the free vertex of a parabola
            # through a few noisy points is poorly determined); the free fit is kept beside
            if theta_r_bracket is not None:
                fit = fit_phi_tilt_2d(theta, phi, errors, theta_r_deg=theta_r_bracket.value,
                                      theta_r_err=theta_r_bracket.error)
                try:
                    free = fit_phi_tilt_2d(theta, phi, errors)
                    out["fit_theta_r_free"] = {
                        "phi_max": _est(free.phi_max.value, free.phi_max.error),
                        "c": _est(free.coefficient.value, free.coefficient.error),
                        "theta_r": _est(free.theta_r_deg.value, free.theta_r_deg.error)}
                except (ValueError, RuntimeError) as exc:
                    out["fit_theta_r_free"] = {"reason": str(exc)}
            else:
                fit = fit_phi_tilt_2d(theta, phi, errors)
        else:
            if theta_r_bracket is None:
                out["fit"] = None
                out["fit_reason"] = "Eq 9 needs theta_r, and no stopped angle brackets it"
                return out
            fit = fit_phi_tilt_3d(theta, phi, errors, theta_r_deg=theta_r_bracket.value,
                                  theta_r_err=theta_r_bracket.error)
    except (ValueError, RuntimeError) as exc:
        out["fit"] = None
        out["fit_reason"] = f"fit failed: {exc}"
        return out
    chi2 = fit.fit.chi2 if math.isfinite(fit.fit.chi2) else None
    reduced = chi2 / fit.fit.dof if chi2 is not None and fit.fit.dof > 0 else None
    covariance = np.asarray(fit.fit.covariance, dtype=float)
    out["fit"] = {
        "phi_max": _est(fit.phi_max.value, fit.phi_max.error),
        "c": _est(fit.coefficient.value, fit.coefficient.error),
        "theta_r": _est(fit.theta_r_deg.value, fit.theta_r_deg.error),
        "theta_r_fitted": fit.theta_r_fitted,
        "chi2": chi2, "dof": fit.fit.dof, "reduced_chi2": reduced,
        "p_value": fit.fit.p_value if math.isfinite(fit.fit.p_value) else None,
        # the curve phi(theta) and its error over the fitted range (theta_r held where it
        # was given), for comparing curves between engines
        "parameters": list(fit.fit.parameter_names),
        "covariance": covariance.tolist() if np.all(np.isfinite(covariance)) else None,
        "theta_range": [float(theta.min()), float(theta.max())],
    }
    return out


def curve_at(fit: dict[str, Any], theta: float, dimension: int) -> Estimate | None:
    """The fitted phi(theta) of :func:`fit_system` at ``theta``, its error from the fit's
    covariance (``theta_r`` held at its value where it was not fitted), scaled by
    ``sqrt(chi2/dof)`` when that exceeds 1 (the errors then do not describe the scatter)."""
    if not fit or fit.get("covariance") is None or fit["phi_max"]["value"] is None:
        return None
    phi_max, c, theta_r = (fit[k]["value"] for k in ("phi_max", "c", "theta_r"))
    x = theta - theta_r
    basis = x * x if dimension == 2 else x
    gradient = [1.0, -basis] + ([2.0 * c * x] if len(fit["parameters"]) == 3 else [])
    g = np.asarray(gradient)
    variance = float(g @ np.asarray(fit["covariance"]) @ g)
    scale = max(1.0, fit.get("reduced_chi2") or 1.0)
    return Estimate(phi_max - c * basis, math.sqrt(max(variance, 0.0) * scale))


# The 2D offset is a claim that something exists: shown positive at 99 % (one-sided). "3D
# none" is a claim of absence: an equivalence test, |tau_0| within OFFSET_MARGIN sigma_0 at the
# policy's confidence -- a third of the paper's 2D offset, 1.5 sigma_0, so that a 3D offset
# equivalent to zero within it cannot be the 2D one.
OFFSET_CONFIDENCE = 0.99
OFFSET_MARGIN = 0.5


def _bagnold_fits(run_dir: Path) -> dict[str, Any] | None:
    """The Fig 3 fits of a run (``bulk.json`` -> ``bulk.fig3``: the bulk below the first six
    layers, strain rate from a fit); a failed fit is None with its reason in ``reasons``.
    Runs analysed before Fig 3 existed give None (no Bagnold verdict from slab
    differences)."""
    try:
        bulk = json.loads((Path(run_dir) / "bulk.json").read_text())["bulk"]["fig3"]
    except (FileNotFoundError, KeyError, TypeError, json.JSONDecodeError):
        return None
    return bulk


def _offset_needed(steady: pd.DataFrame, policy: VerdictPolicy = DEFAULTS) -> dict[str, Any]:
    """Whether the bulk of each steady run needs the offset of ``tau = A gamma_dot^2 +
    tau_0`` (Fig 3, from ``bulk.json`` -> ``fig3``: the bulk below the first six layers,
    strain rate from a fit, errors from the jackknife over time blocks). Per run: the offset
    is *needed* when shown positive (``tau_0 - t sigma > 0``, one-sided at
    :data:`OFFSET_CONFIDENCE`), *absent* when shown within ``+-OFFSET_MARGIN`` (TOST at the
    policy's confidence), else unresolved. ``needed`` is True / False when a majority of the
    runs that fit is needed / absent, None otherwise (with the reason); a run whose fit failed
    is named with why. Also the weighted mean offset over the runs that need it."""
    from bagnold.analysis.statistics import one_sided_critical_value

    per_angle: list[dict[str, Any]] = []
    failed: list[str] = []
    for _, row in steady.iterrows():
        fits = _bagnold_fits(Path(row["run_dir"]))
        if not fits:
            continue
        if not fits.get("with_offset") or not fits.get("without_offset"):
            reasons = fits.get("reasons") or {}
            failed.append(f"{row['tilt_deg']:g}°: " + "; ".join(
                f"{k.replace('_', ' ')}: {v}" for k, v in reasons.items()))
            continue
        offset = fits["with_offset"].get("offset") or {}
        value, error = offset.get("value"), offset.get("error")
        dof = offset.get("dof") or math.inf
        if value is None or error is None:
            failed.append(f"{row['tilt_deg']:g}°: the offset has no error")
            continue
        needed = value - one_sided_critical_value(OFFSET_CONFIDENCE, dof) * error > 0
        absent = abs(value) + one_sided_critical_value(policy.confidence, dof) * error \
            < OFFSET_MARGIN
        per_angle.append({
            "tilt_deg": float(row["tilt_deg"]), "realisation": int(row.get("realisation", 1)
                                                                    or 1),
            "offset": value, "offset_err": error, "offset_needed": bool(needed),
            "offset_absent": bool(absent),
            "coefficient": fits["without_offset"]["coefficient"]["value"],
            "coefficient_err": fits["without_offset"]["coefficient"]["error"],
        })
    base: dict[str, Any] = {"angles": per_angle, "failed": failed,
                            "margin": OFFSET_MARGIN, "confidence_needed": OFFSET_CONFIDENCE}
    if not per_angle:
        why = "no Bagnold fit in the steady runs" + (
            " (" + "; ".join(failed) + ")" if failed else "")
        return {**base, "offset": None, "needed": None, "reason": why, "n_angles": 0,
                "n_needing_offset": 0, "n_without_offset": 0}
    needing = [a for a in per_angle if a["offset_needed"]]
    absent = [a for a in per_angle if a["offset_absent"]]
    n = len(per_angle)
    result: dict[str, Any] = {**base, "n_angles": n, "n_steady": n + len(failed),
                              "n_needing_offset": len(needing),
                              "n_without_offset": len(absent)}
    if len(needing) > n / 2:
        result["needed"] = True
    elif len(absent) > n / 2:
        result["needed"] = False
    else:
        result["needed"] = None
        result["reason"] = (f"of {n} steady run(s) whose bulk the Bagnold form fits, "
                            f"{len(needing)} show an offset > 0 ({OFFSET_CONFIDENCE:.0%}) and "
                            f"{len(absent)} one within ±{OFFSET_MARGIN:g} sigma0; neither is a "
                            "majority")
    if n < max(2, math.ceil((n + len(failed)) / 2)):
        result["needed"] = None
        result["reason"] = (f"the Bagnold form fits only {n} of the {n + len(failed)} steady "
                            "runs' bulk (need at least half, and 2)"
                            + (": " + "; ".join(failed) if failed else ""))
    weighted = [(a["offset"], a["offset_err"]) for a in needing if a["offset_err"] > 0]
    if weighted:
        w = np.array([1 / e**2 for _, e in weighted])
        v = np.array([o for o, _ in weighted])
        result["offset"] = _est(float((w * v).sum() / w.sum()), float(1 / math.sqrt(w.sum())))
    else:
        result["offset"] = None
    return result


AGREES = "agrees with the reference engine (bulk phi per angle and the fitted phi(theta))"
LINEAR_HERTZ = "3D linear vs Hertz: same phi, strain rates differ by ~1.35"
HYSTERESIS = ("2D hysteresis: a stopped pile restarts only above theta_r; failure starts at "
              "the bottom")
FIG2 = "phi falls as theta rises (Fig 2)"
SYY = "sigma_yy smaller than the other normal stresses by 10-15 %"
BAGNOLD_CLAIM = "Bagnold scaling in the bulk; 2D needs a ~1.5 sigma0 offset, 3D none (Fig 3)"


def _slope(steady: pd.DataFrame) -> Estimate:
    """Weighted least-squares slope of phi against theta (per degree) over steady
    ensembles, its error scaled by ``sqrt(chi2/dof)`` when that exceeds 1; unweighted (the
    scatter as error) without finite errors."""
    x = steady["tilt_deg"].to_numpy(float)
    y = steady["phi"].to_numpy(float)
    e = steady["phi_err"].to_numpy(float)
    w = 1.0 / e**2 if np.all(np.isfinite(e) & (e > 0)) else np.ones_like(x)
    xm = float(np.sum(w * x) / np.sum(w))
    sxx = float(np.sum(w * (x - xm) ** 2))
    slope = float(np.sum(w * (x - xm) * (y - np.sum(w * y) / np.sum(w))) / sxx)
    residual = y - (np.sum(w * y) / np.sum(w)) - slope * (x - xm)
    dof = x.size - 2
    chi2 = float(np.sum(w * residual**2))
    weighted = np.all(np.isfinite(e) & (e > 0))
    scale = max(1.0, chi2 / dof) if weighted and dof > 0 else (chi2 / dof if dof > 0 else 1.0)
    return Estimate(slope, math.sqrt(scale / sxx), math.inf if weighted else float(dof))


def _verdict_word(verdict: EquivalenceVerdict, family: int = 1) -> str:
    """reproduced (equivalent) / not reproduced (a difference beyond the margin, shown for
    the family) / inconclusive."""
    if verdict.outcome is Equivalence.EQUIVALENT:
        return "reproduced"
    if verdict.outcome is Equivalence.DIFFERS and beyond_margin(verdict, family):
        return "not reproduced"
    return "inconclusive"


def claims(table: pd.DataFrame, fits: dict[str, dict[str, Any]],
           policy: VerdictPolicy = DEFAULTS) -> list[dict[str, Any]]:
    """A verdict per claim of the paper and engine: reproduced / not reproduced /
    inconclusive, with the reason; and each engine against the reference engine (an
    equivalence test per angle and for the fitted curve, margin ``policy.phi_margin``).
    Preparations (start runs) never enter."""
    from bagnold.analysis.statistics import one_sided_critical_value

    out: list[dict[str, Any]] = []
    sweep: dict[str, Any] = {}  # the law and the deviations of the sweep being judged

    def add(claim: str, engine: str, system: str, verdict: str | None, reason: str,
            **extra: Any) -> None:
        out.append({"claim": claim, "engine": engine, "system": system, "verdict": verdict,
                    "reason": reason, **sweep, **extra})

    table = _measurements(table)
    ensembles = ensemble_table(table)
    t1 = one_sided_critical_value(policy.confidence)
    for key, fit in fits.items():
        engine, system, dimension = _fit_identity(key, fit)
        sweep = {"law": fit["law"],
                 "deviations": [d["id"] for d in fit.get("deviations") or []]}
        if fit.get("unsupported"):
            # no verdict: the engine never ran this system
            add(AGREES if engine != REFERENCE else "runs this system", engine, system, None,
                f"{engine} cannot run {system} with the law {fit['law']}: "
                f"{fit['unsupported']}; no claim of {system} is judged on {engine}",
                status=UNSUPPORTED)
            continue
        mine = ensembles[(ensembles["engine"] == engine) & (ensembles["system"] == system)
                         & (ensembles["sweep"] == "down") & (ensembles["law"] == fit["law"])]
        steady = _steady_ensembles(mine)
        n = len(steady)
        errors = f"errors: {fit.get('errors', _errors_text(1))}"
        # phi falls with theta (Fig 2): the slope's sign, shown at the policy's confidence
        if n >= 3:
            slope = _slope(steady)
            shown = f"slope {slope.value:+.4f} ± {slope.error:.4f} per degree over {n} " \
                    f"steady angles"
            if slope.value + t1 * slope.error < 0:
                verdict = "reproduced"
            elif slope.value - t1 * slope.error > 0:
                verdict = "not reproduced"
            else:
                verdict, shown = "inconclusive", shown + ": its sign is not resolved"
            add(FIG2, engine, system, verdict, f"{shown}; {errors}")
        else:
            add(FIG2, engine, system, "inconclusive", f"{n} steady angle(s), need >= 3")
        paper_phi, paper_err = PAPER["phi_max_2d" if dimension == 2 else "phi_max_3d"]
        claim = f"phi_max = {paper_phi:.2f}({round(paper_err * 100)}) ({fit['equation']})"
        f = fit.get("fit")
        informative = (f and f["phi_max"]["value"] is not None
                       and f["phi_max"]["error"] is not None
                       and f["phi_max"]["error"] <= 5 * paper_err)
        if f and not informative:
            add(claim, engine, system, "inconclusive",
                f"the fit does not constrain phi_max (error {f['phi_max']['error']:.2g}, "
                f"more than 5x the paper's {paper_err})")
        elif f:
            scale = math.sqrt(max(1.0, f.get("reduced_chi2") or 1.0))
            fitted = Estimate(f["phi_max"]["value"], f["phi_max"]["error"] * scale)
            verdict = compare_estimates(Estimate(paper_phi, 0.0), fitted, paper_err,
                                        policy=policy, quantity="phi_max - paper")
            quality = (f"; chi2 = {f['chi2']:.1f} for {f['dof']} dof"
                       + (f" (error scaled by sqrt(chi2/dof) = {scale:.2f})" if scale > 1
                          else "") if f.get("chi2") is not None else "")
            add(claim, engine, system, _verdict_word(verdict),
                f"fitted {fitted.value:.4f} ± {fitted.error:.4f} at theta_r = "
                f"{f['theta_r']['value']:.2f}°{quality}; against the paper's ±{paper_err}: "
                f"{verdict.text}; {errors}")
        else:
            add(claim, engine, system, "inconclusive", fit.get("fit_reason", "no fit"))
        offset = fit.get("bagnold_offset_test") or {}
        wanted = dimension == 2
        if offset.get("needed") is None:
            add(BAGNOLD_CLAIM, engine, system, "inconclusive",
                offset.get("reason", "no steady angle"))
        else:
            o = offset.get("offset")
            size = (f"; mean offset {o['value']:.3g} ± {o['error']:.2g} sigma0"
                    if o and o.get("value") is not None else "")
            verdict = "reproduced" if offset["needed"] == wanted else "not reproduced"
            if verdict == "reproduced" and wanted and o and o.get("value") is not None \
                    and not 0.5 * PAPER["offset_2d"] <= o["value"] <= 2 * PAPER["offset_2d"]:
                verdict = "not reproduced"  # needed, but not of the paper's size
            add(BAGNOLD_CLAIM, engine, system, verdict,
                f"in the bulk below the first {FIG3_SURFACE_LAYERS:g} layers (strain rate from "
                f"a fit): an offset "
                f"> 0 at {offset['n_needing_offset']} and one within ±{OFFSET_MARGIN:g} sigma0 "
                f"at {offset['n_without_offset']} of the {offset['n_angles']} steady runs the "
                f"Bagnold form fits{size}"
                + (f"; failed fits: {'; '.join(offset['failed'])}" if offset.get("failed")
                   else ""))
        if dimension == 3:
            d = steady[["syy_deficit", "syy_deficit_err"]].dropna()
            if len(d):
                lo, hi = PAPER["syy_deficit_3d"]
                mean = float(d["syy_deficit"].mean())
                add(SYY, engine, system, "reproduced" if lo - 0.03 <= mean <= hi + 0.03 else
                    "not reproduced", f"mean deficit {mean:.3f} over {len(d)} steady angles")
            else:
                add(SYY, engine, system, "inconclusive", "no steady angle")
    out += _engine_claims(ensembles, fits, policy)
    out += _linear_claims(ensembles, policy)
    out += _hysteresis_claims(table)
    return out


def _fit_identity(key: str, fit: dict[str, Any]) -> tuple[str, str, int]:
    """(engine, system, dimension) of a fit: its own fields, else (an older fits.json) its
    key ``ENGINE/SYSTEM``."""
    engine, system = key.split("/")[:2]
    engine, system = str(fit.get("engine", engine)), str(fit.get("system", system))
    dimension = fit.get("dimension")
    if not isinstance(dimension, int):
        dimension = 2 if system.startswith("2d") else 3
    return engine, system, dimension


def _engine_claims(ensembles: pd.DataFrame, fits: dict[str, dict[str, Any]],
                   policy: VerdictPolicy) -> list[dict[str, Any]]:
    """Each engine against the reference engine running the same law (one claim per sweep
    of the engine, ``law``: the system's law for LAMMPS and LIGGGHTS, with their listed
    ``deviations``; YADE's own in 3D, against the reference engine's runs of that law, never
    its paper-law runs): bulk phi per common steady angle and the fitted
    curves over their common range, each an equivalence test within ``policy.phi_margin``.
    ``reproduced`` needs every one equivalent (an intersection-union test: no multiplicity
    correction); ``not reproduced`` a difference shown beyond the margin for the family
    (Bonferroni); otherwise ``inconclusive``, with how many realisations would settle it."""
    out: list[dict[str, Any]] = []
    margin = policy.phi_margin
    down = ensembles[ensembles["sweep"] == "down"]
    for key, fit in fits.items():
        engine, system, dimension = _fit_identity(key, fit)
        if engine == REFERENCE or fit.get("unsupported"):
            continue
        # the same law on both engines: never the reference's paper-law runs for YADE's law
        law = str(fit["law"])
        own = law != system_law(dimension)
        ids = [d["id"] for d in fit.get("deviations") or []]
        base = {"claim": AGREES, "engine": engine, "system": system, "law": law,
                "reference_law": law, "system_law": system_law(dimension),
                "deviations": ids, "margin": margin}
        pairing = (f"{engine} and the reference engine both ran {law}"
                   + (f" ({engine}'s own law, not the paper's {system_law(dimension)}: the "
                      "reference engine ran it on the same protocol)" if own else
                      " (the paper's law)")
                   + (f"; {engine} lists {len(ids)} deviation(s) from it: {', '.join(ids)}"
                      if ids else ""))
        ref_fit = fits.get(fit_key(REFERENCE, system, law, dimension))
        ref_rows = down[(down["system"] == system) & (down["engine"] == REFERENCE)
                        & (down["law"] == law)]
        if ref_fit is None or ref_fit.get("unsupported") or ref_rows.empty:
            out.append({**base, "verdict": "inconclusive",
                        "reason": f"the reference engine ran no sweep with the law {law}: an "
                                  "engine is compared only with the reference engine running "
                                  f"its own law ({pairing})"})
            continue
        ref = _steady_ensembles(ref_rows)
        mine = _steady_ensembles(down[(down["system"] == system) & (down["engine"] == engine)
                                      & (down["law"] == law)])
        common = sorted(set(ref["tilt_deg"]) & set(mine["tilt_deg"]))
        realisations = int(min(ref["phi_n"].min() if len(ref) else 1,
                               mine["phi_n"].min() if len(mine) else 1))
        caveat = ("" if realisations >= 2 else
                  "; R = 1: errors are single runs' time-average errors, which omit the "
                  "spread between realisations, so equivalence cannot be shown and a "
                  "difference only when it is large (beyond the margin)")
        if not common:
            out.append({**base, "verdict": "inconclusive",
                        "reason": f"no common steady angle ({pairing})"})
            continue
        tests: list[tuple[str, EquivalenceVerdict]] = []
        for tilt in common:
            a = ensemble_of(ref[ref["tilt_deg"] == tilt].iloc[0])
            b = ensemble_of(mine[mine["tilt_deg"] == tilt].iloc[0])
            if a is None or b is None:
                continue
            tests.append((f"{tilt:g}°", equivalence_test(a, b, margin, policy=policy,
                                                         quantity="Δφ")))
        fa, fb = ref_fit.get("fit"), fit.get("fit")
        curve_note = "the fitted curves: not compared (a fit is missing)"
        if fa and fb:
            lo = max(fa["theta_range"][0], fb["theta_range"][0])
            hi = min(fa["theta_range"][1], fb["theta_range"][1])
            ends = sorted({lo, hi}) if lo <= hi else []
            for theta in ends:
                ca, cb = curve_at(fa, theta, dimension), curve_at(fb, theta, dimension)
                if ca is None or cb is None:
                    continue
                tests.append((f"curve at {theta:g}°", compare_estimates(
                    ca, cb, margin, policy=policy, quantity="Δφ",
                    from_realisations=realisations >= 2)))
            curve_note = (f"the fitted curves compared at the ends of their common range "
                          f"{lo:g}-{hi:g}° (linear in theta: the largest difference is at an "
                          "end)" if ends else "the fitted curves share no range")
        family = max(1, len(tests))
        words = [_verdict_word(v, family) for _, v in tests]
        if tests and all(w == "reproduced" for w in words):
            verdict = "reproduced"
        elif "not reproduced" in words:
            verdict = "not reproduced"
        else:
            verdict = "inconclusive"
        detail = "; ".join(f"{where}: {v.text}" for where, v in tests)
        more = [v.more_realisations for _, v in tests if v.more_realisations]
        need = (f"; about {max(more)} more realisation(s) per engine would settle the "
                "least resolved angle" if more and verdict == "inconclusive" else "")
        n_equivalent = sum(w == "reproduced" for w in words)
        out.append({
            **base, "verdict": verdict,
            "reason": (f"{pairing}. {n_equivalent} of {len(tests)} tests equivalent within "
                       f"δφ = ±{margin:g} ({policy.confidence:.0%} TOST; differences beyond "
                       f"it judged for the family of {family}, Bonferroni); "
                       f"{curve_note}{need}{caveat}. {detail}"),
            "tests": [{"where": w, **v.to_dict()} for w, v in tests]})
    return out


def _linear_claims(ensembles: pd.DataFrame, policy: VerdictPolicy) -> list[dict[str, Any]]:
    """3D linear against Hertz at one angle (the paper: same phi, strain rates differ by
    ~1.35): phi by an equivalence test within ``policy.phi_margin``; the strain-rate ratio
    at equal stress from the Bagnold coefficients, ``sqrt(A_Hertz / A_linear)``."""
    out: list[dict[str, Any]] = []
    lin = ensembles[(ensembles["law"] == laws.LINEAR.name) & (ensembles["dimension"] == 3)]
    for _, row in lin.iterrows():
        hertz = ensembles[(ensembles["engine"] == row["engine"])
                          & (ensembles["system"] == row["system"])
                          & (ensembles["law"] == laws.HERTZ.name)
                          & (ensembles["tilt_deg"] == row["tilt_deg"])
                          & (ensembles["sweep"] == "down")]
        if hertz.empty or row["regime"] != "steady" or hertz.iloc[0]["regime"] != "steady":
            out.append({"claim": LINEAR_HERTZ, "engine": row["engine"],
                        "system": row["system"], "verdict": "inconclusive",
                        "reason": "both ensembles must be steady (every realisation)",
                        "law": laws.LINEAR.name, "compared_with_law": laws.HERTZ.name})
            continue
        h = hertz.iloc[0]
        a, b = ensemble_of(h), ensemble_of(row)
        same = None if a is None or b is None else equivalence_test(
            a, b, policy.phi_margin, policy=policy, quantity="φ_linear − φ_Hertz")
        a_h, a_l = h["fig3_coefficient_no_offset"], row["fig3_coefficient_no_offset"]
        ratio = math.sqrt(a_h / a_l) if a_h > 0 and a_l > 0 else math.nan
        factor = max(ratio, 1 / ratio) if ratio > 0 else math.nan  # the paper gives no sign
        in_band = bool(1.1 < factor < 1.6)
        if not in_band and math.isfinite(factor):
            verdict = "not reproduced"
        elif same is None or not math.isfinite(factor):
            verdict = "inconclusive"
        else:
            verdict = _verdict_word(same) if in_band else "inconclusive"
        out.append({
            "claim": LINEAR_HERTZ, "engine": row["engine"], "system": row["system"],
            "verdict": verdict,
            "reason": (f"at {row['tilt_deg']:g}°: phi {row['phi']:.4f} (linear) vs "
                       f"{h['phi']:.4f} (Hertz): "
                       f"{same.text if same is not None else 'no error'}; strain-rate ratio "
                       f"linear/Hertz at equal stress {ratio:.2f} (the paper: ~1.35, judged "
                       "in 1.1-1.6)"),
            "law": laws.LINEAR.name, "compared_with_law": laws.HERTZ.name})
    return out


def _hysteresis_claims(table: pd.DataFrame) -> list[dict[str, Any]]:
    """The 2D up-sweep, per engine and realisation."""
    out: list[dict[str, Any]] = []

    def add(engine: str, system: str, verdict: str, reason: str) -> None:
        out.append({"claim": HYSTERESIS, "engine": engine, "system": system,
                    "verdict": verdict, "reason": reason, "law": law})

    runs = table if "realisation" in table else table.assign(realisation=1)
    up = runs[(runs["sweep"] == "up") & (runs["status"] == "done")]
    for (system, engine, k, law), group in up.groupby(["system", "engine", "realisation",
                                                        "law"]):
        several = runs[runs["system"] == system]["realisation"].nunique() > 1
        which = f"realisation {k}: " if several else ""
        down = runs[(runs["system"] == system) & (runs["engine"] == engine)
                    & (runs["realisation"] == k) & (runs["sweep"] == "down")
                    & (runs["law"] == law) & (runs["status"] == "done")]
        stopped_down = down[down["regime"] == "stopped"]
        if stopped_down.empty:
            add(engine, system, "inconclusive",
                which + "the down-sweep never stopped: no crystallised state to restart")
            continue
        flowing_down = down[down["regime"] != "stopped"]
        lowest_flowing = float(flowing_down["tilt_deg"].min()) if len(flowing_down) else math.nan
        restarted = group[group["regime"] != "stopped"]
        still = group[group["regime"] == "stopped"]
        if restarted.empty:
            add(engine, system,
                "reproduced" if len(still) and float(still["tilt_deg"].max()) >= lowest_flowing
                else "inconclusive",
                f"{which}stayed static up to {float(still['tilt_deg'].max()):g}° although the "
                f"flowing pile kept flowing down to {lowest_flowing:g}°")
            continue
        restart = float(restarted["tilt_deg"].min())
        first = restarted.sort_values("tilt_deg").iloc[0]

        def number(key: str, first: pd.Series = first) -> float:
            value = first.get(key)
            return float(value) if value is not None and pd.notna(value) else math.nan

        height, height_err = number("failure_onset_height"), number("failure_onset_height_err")
        onset = number("failure_onset_fraction")
        speed, speed_err = number("failure_front_speed"), number("failure_front_speed_err")
        pile = height / onset if math.isfinite(onset) and onset > 0 else math.nan
        if math.isfinite(height):
            err = f" ± {height_err:.2g}" if math.isfinite(height_err) else ""
            onset_text = f"{height:.3g}{err} d above the bed ({onset:.2f} of the pile's height)"
        else:
            onset_text = "— (not measured: no layer was seen to shear)"
        climb = (f"; the dilation front climbed at {speed:.3g} ± {speed_err:.2g} d/√(d/g)"
                 if math.isfinite(speed) else "; the front's climb was not measured")
        hysteretic = bool(len(still)) and float(still["tilt_deg"].max()) >= lowest_flowing
        # "initial failure always occurs at the bottom": the sheared band of the onset
        # snapshot, error included, lies in the lowest third of the pile
        band_top = number("failure_onset_band_top")
        bottom = (math.isfinite(band_top) and math.isfinite(pile)
                  and band_top + (height_err if math.isfinite(height_err) else 0.0) < pile / 3)
        add(engine, system, "reproduced" if hysteretic and bottom else "not reproduced",
            f"{which}restarted at {restart:g}° (static up to "
            f"{float(still['tilt_deg'].max()) if len(still) else math.nan:g}°, flowing down "
            f"to {lowest_flowing:g}°); failure began {onset_text}{climb}")
    return out


def unsupported_reason(runs: pd.DataFrame) -> str | None:
    """Why an engine could not run a sweep: at least one of its runs is ``unsupported`` (the
    engine refused the scene) and none ran (the others are ``not-run``, having no state to
    start from); the first refusal's reason. None otherwise."""
    if runs.empty or "status" not in runs:
        return None
    status = runs["status"].astype(str)
    refused = runs[status == UNSUPPORTED]
    if refused.empty or not status.isin([UNSUPPORTED, "not-run"]).all():
        return None
    reason = refused["reason"].iloc[0] if "reason" in refused else None
    if not isinstance(reason, str) or not reason:
        return "the engine refused the scene"
    return reason.removeprefix(f"{PREPARATION}; ")  # the start run's label, not the reason


def sweep_deviations(runs: pd.DataFrame) -> list[dict[str, str]]:
    """The deviations from the law that an engine's runs of one sweep list, each once (by
    id, in the order first listed): from the runs' ``summary.json`` where readable, else
    from ``results.csv``'s ``deviation_ids``."""
    found: dict[str, dict[str, str]] = {}
    done = runs[runs["status"] == "done"] if "status" in runs else runs
    for run_dir in done["run_dir"].dropna().unique() if "run_dir" in done else []:
        for d in run_deviations(str(run_dir)) or []:
            found.setdefault(d["id"], d)
    if not found and "deviation_ids" in done:
        for ids in done["deviation_ids"].dropna():
            for name in str(ids).split(DEVIATION_SEPARATOR.strip()):
                if name.strip():
                    found.setdefault(name.strip(), {"id": name.strip()})
    return list(found.values())


def analyse_table(table: pd.DataFrame, policy: VerdictPolicy = DEFAULTS
                  ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Fits per engine, system and sweep law (:func:`fit_system`; keys :func:`fit_key`,
    each with its ``engine``, ``system``, ``law``, ``system_law``, the ``deviations`` its
    runs list, and ``unsupported`` with the reason where the engine could not run the
    system) and the claims (:func:`claims`)."""
    fits: dict[str, dict[str, Any]] = {}
    everything = table
    table = _measurements(table)
    for (engine, system), runs in everything.groupby(["engine", "system"]):
        dimension = int(runs["dimension"].iloc[0])
        group = _measurements(runs)
        for law in sweep_laws(set(runs["law"]), dimension):
            main = group[(group["sweep"] == "down") & (group["law"] == law)]
            fit = fit_system(main, dimension)
            fit.update({"engine": str(engine), "system": str(system), "dimension": dimension,
                        "law": law, "system_law": system_law(dimension),
                        "deviations": sweep_deviations(group[group["law"] == law])})
            fit["bagnold_offset_test"] = _offset_needed(_steady(main), policy)
            why = unsupported_reason(runs[runs["law"] == law])
            if why is not None:
                fit.update({"unsupported": why, "fit": None,
                            "fit_reason": f"{UNSUPPORTED}: {why}"})
            fits[fit_key(str(engine), str(system), law, dimension)] = fit
    return fits, claims(table, fits, policy)


# The accuracy study's verdict that lets a system's reference runs use mixed precision, and
# the quantities it must hold for (recommendation.json -> precision -> rows)
MIXED_PERMITTING_VERDICT = "within the chaotic spread"
MIXED_PERMIT_QUANTITIES = ("phi", "mean_vx", "stress_ratio")
# the largest recommendation.json read (it is a few tens of kB; a file from elsewhere is hostile)
MAX_RECOMMENDATION_BYTES = 8 * 2**20


def mixed_precision_permits(accuracy_dir: str | Path, preset: str) -> dict[str, dict[str, Any]]:
    """Per system of tilt preset ``preset``: whether its reference-engine runs may use
    ``[run] precision = "mixed"``, read from an accuracy study's ``recommendation.json``.

    Mixed is permitted for a system only where that study measured mixed against double at
    this preset's dt, for the same system, and found phi, v_x and the stress ratio all
    "within the chaotic spread"; otherwise the system stays in double, and ``reason`` says
    why. The file is read as data (size-capped, JSON only); a malformed one is refused."""
    from bagnold.rundir import check_regular_file  # links and non-files refused

    folder = Path(accuracy_dir)
    path = folder / "recommendation.json"
    if not path.exists() and (folder / "accuracy-quick" / "recommendation.json").exists():
        path = folder / "accuracy-quick" / "recommendation.json"
    if not path.exists():
        raise ValueError(f"--mixed-precision {accuracy_dir}: no recommendation.json of an "
                         "accuracy study there (bagnold study accuracy writes "
                         "OUT/accuracy-PRESET/recommendation.json)")
    check_regular_file(path, "accuracy recommendation")
    if path.stat().st_size > MAX_RECOMMENDATION_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size} bytes, more than the "
                         f"{MAX_RECOMMENDATION_BYTES} an accuracy recommendation can be")
    try:
        entries = json.loads(path.read_text()).get("precision")
    except (ValueError, AttributeError) as exc:
        raise ValueError(f"{path}: not an accuracy study's recommendation ({exc})") from None
    if not isinstance(entries, list):
        raise ValueError(f"{path}: key 'precision' = {type(entries).__name__}: must be the list "
                         "the accuracy study's precision sweep writes (rerun that study)")
    by_system = {e.get("system"): e for e in entries if isinstance(e, dict)}
    out: dict[str, dict[str, Any]] = {}
    for system, p in PRESETS[preset].items():
        entry = by_system.get(system)
        rows = [r for r in (entry or {}).get("rows", []) if isinstance(r, dict)
                and isinstance(r.get("dt"), (int, float)) and math.isclose(r["dt"], p.dt)]
        verdicts = {r.get("quantity"): r.get("verdict") for r in rows}
        missing = [q for q in MIXED_PERMIT_QUANTITIES if q not in verdicts]
        failing = {q: v for q, v in verdicts.items()
                   if q in MIXED_PERMIT_QUANTITIES and v != MIXED_PERMITTING_VERDICT}
        if entry is None:
            reason = f"the accuracy study has no mixed-precision entry for {system}"
        elif missing:
            reason = (f"the accuracy study did not measure {', '.join(missing)} of mixed "
                      f"against double at this preset's dt = {p.dt:g}")
        elif failing:
            reason = "; ".join(f"{q}: {v}" for q, v in failing.items())
        else:
            reason = None
        out[system] = {
            "precision": "double" if reason else "mixed",
            "dt": p.dt, "source": str(path),
            "reason": (f"mixed against double at dt = {p.dt:g}: phi, v_x and the stress ratio "
                       f"{MIXED_PERMITTING_VERDICT} ({path})") if reason is None
            else f"stays double: {reason}"}
    return out


def run_tilt_study(preset: str = "smoke", out_dir: str | Path = "out",
                   engines: Sequence[str] | None = None, workers: int | None = None,
                   dask_address: str | None = None, systems: Sequence[str] | None = None,
                   phi_margin: float | None = None,
                   mixed_precision_from: str | Path | None = None) -> Path:
    """Run (or resume) the tilt study; returns its directory. ``phi_margin`` replaces the
    policy's equivalence margin of bulk phi (:data:`~bagnold.analysis.statistics.DEFAULTS`)
    in the engine verdicts (rerunning re-judges finished runs at the new margin).
    ``mixed_precision_from``: an accuracy study's directory; the reference engine runs
    ``precision = "mixed"`` in each system where that study's verdict permits it
    (:func:`mixed_precision_permits`), double elsewhere, and the report says which."""
    policy = DEFAULTS if phi_margin is None else DEFAULTS.but(phi_margin=phi_margin)
    permits = (None if mixed_precision_from is None
               else mixed_precision_permits(mixed_precision_from, preset))
    precision = None if permits is None else {s: v["precision"] for s, v in permits.items()}
    study_dir = Path(out_dir) / f"{STUDY}-{preset}"
    study_dir.mkdir(parents=True, exist_ok=True)
    chosen = _installed(engines, preset)
    jobs = [j for j in tilt_jobs(preset, study_dir.resolve(),
                                 None if engines is None else sorted(chosen), systems,
                                 installed=chosen, precision=precision)
            if j.engine in chosen]
    t0 = time.perf_counter()
    results = run_jobs(jobs, workers=workers, dask_address=dask_address)
    table = results_table(results)
    table.to_csv(study_dir / "results.csv", index=False)
    ensemble_table(table).to_csv(study_dir / "ensemble.csv", index=False)
    fits, verdicts = analyse_table(table, policy)
    caveats = {system: regime_caveat(p) for system, p in PRESETS[preset].items()}
    for verdict in verdicts:
        if caveats.get(verdict["system"]):
            verdict["caveat"] = caveats[verdict["system"]]
    (study_dir / "fits.json").write_text(json.dumps(fits, indent=2, default=_json) + "\n")
    (study_dir / "claims.json").write_text(json.dumps(verdicts, indent=2, default=_json) + "\n")
    realisations = {system: p.realisations for system, p in PRESETS[preset].items()
                    if systems is None or system in systems}
    write_study_record(study_dir, StudyRecord(
        study=STUDY, preset=preset, engines=tuple(sorted(chosen)), jobs=len(jobs),
        wall_seconds=time.perf_counter() - t0,
        job_seconds=float(sum(r.wall_seconds for r in results)),
        jobs_skipped=sum(r.skipped for r in results), workers=workers, dask=dask_address,
        details={
            "systems": sorted({j.labels["system"] for j in jobs}),
            "realisations": realisations, "policy": policy.to_dict(),
            "pile_layers": {system: round(pile_layers(p), 1) for system, p in
                            PRESETS[preset].items() if system in realisations},
            "caveats": {system: c for system, c in caveats.items()
                        if c and system in realisations},
            "paper": PAPER,
            **({} if permits is None else {"precision": {
                system: v for system, v in permits.items() if system in realisations}})}),
        default=_json)
    return study_dir


def _json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _installed(engines: Sequence[str] | None, preset: str) -> set[str]:
    from bagnold.adapters import list_engines

    infos = {info["name"]: info for info in list_engines()}
    wanted = set(engines) if engines is not None else {
        e for p in PRESETS[preset].values() for e in p.engines}
    wanted.add("reference")
    chosen = set()
    for name in sorted(wanted):
        if name not in infos:
            raise ValueError(f"engine {name!r} is not one of {sorted(infos)}")
        if infos[name]["available"]:
            chosen.add(name)
        else:
            print(f"study: skipping {name}: {infos[name]['reason']}", file=sys.stderr)
    return chosen


# ---- the plan: jobs, core-hours, wall time for W workers --------------------------------------
# Particle-steps per second of one job on one core when no study of the preset has run yet:
# benchmarks/RESULTS.md (2 000 particles, this 2-core machine, 2026-12-13); the other
# engines' 2D rates are not benchmarked and take LAMMPS's. A study directory with results.csv
# replaces them by what its own runs measured (steps x particles / wall seconds, analysis and
# snapshots included).
BENCHMARK_THROUGHPUT: dict[tuple[str, int], float] = {
    ("reference", 3): 10.76e6, ("lammps", 3): 8.25e6,
    ("reference", 2): 20.72e6, ("lammps", 2): 14.62e6,
    # 3D Hertz on one core, measured on this machine (issue 22): LIGGGHTS about 0.75 x
    # LAMMPS, YADE (Mindlin) about 0.85 M particle-steps/s
    ("liggghts", 3): 0.75 * 8.25e6, ("yade", 3): 0.85e6,
}


@dataclass(frozen=True)
class PlannedJob:
    name: str
    engine: str
    dimension: int
    particles: int
    min_steps: int
    max_steps: int
    seconds_min: float
    seconds_max: float
    depends_on: str | None


@dataclass(frozen=True)
class Plan:
    """What a preset costs: every job with its step range (``min_steps`` to ``max_steps``:
    a run that is steady or stopped early stops at the first, one that never is runs to the
    second) and seconds at the throughput used; core-hours and the wall time for
    ``workers`` (list scheduling in dependency order, longest remaining chain first, as the
    runner dispatches), the critical path (the longest chain: the wall time with unlimited
    workers)."""

    preset: str
    workers: int
    jobs: tuple[PlannedJob, ...]
    throughput: dict[tuple[str, int], float]
    throughput_source: str
    core_hours: tuple[float, float]
    wall_hours: tuple[float, float]
    critical_path_hours: tuple[float, float]

    def text(self) -> str:
        lines = [f"plan: tilt preset {self.preset}, {len(self.jobs)} jobs, {self.workers} "
                 "worker(s)",
                 f"  throughput ({self.throughput_source}): " + ", ".join(
                     f"{e} {d}D {v / 1e6:.3g} M particle-steps/s"
                     for (e, d), v in sorted(self.throughput.items()))]
        lo, hi = self.core_hours
        lines.append(f"  core-hours: {lo:.3g} (every angle stops at its minimum) to {hi:.3g} "
                     "(every angle to its cap)")
        lo, hi = self.wall_hours
        lines.append(f"  wall time with {self.workers} worker(s): {lo * 60:.3g} to "
                     f"{hi * 60:.3g} min")
        lo, hi = self.critical_path_hours
        lines.append(f"  critical path (the longest chain; unlimited workers): {lo * 60:.3g} "
                     f"to {hi * 60:.3g} min")
        return "\n".join(lines)


def _finished_jobs(study_dir: Path, preset: str) -> pd.DataFrame:
    """``engine, dimension, system, status, steps, wall_seconds`` of the preset's jobs that
    a study still running (or interrupted) has finished: each job's own record
    (``job.json`` in its run directory, where :func:`tilt_jobs` puts it; a link, a non-file
    or an unreadable record is passed over)."""
    from bagnold.rundir import check_regular_file

    rows = []
    for job in tilt_jobs(preset, Path(study_dir)):
        path = Path(job.run_dir) / "job.json"
        try:
            record = json.loads(check_regular_file(path, "job record").read_text())
            result = record["result"]
            row = result.get("row") or {}
            rows.append({"engine": job.engine, "dimension": job.labels["dimension"],
                         "system": job.labels["system"], "status": str(result["status"]),
                         "steps": int(result["steps"]),
                         "steps_run": int(row.get("steps_run", result["steps"])),
                         "wall_seconds": float(result["wall_seconds"])})
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return pd.DataFrame(rows, columns=["engine", "dimension", "system", "status", "steps",
                                       "steps_run", "wall_seconds"])


def measured_throughput(study_dir: Path, preset: str) -> dict[tuple[str, int], float]:
    """Particle-steps per wall second per engine and dimension from a study's results.csv,
    or, while the study has not written it yet (running, or interrupted), from its finished
    jobs' records: the sum of mobile particles (the fill count of ``preset``'s system) x
    the steps each run's last invocation ran (``steps_run``: a resumed job's wall time is
    that invocation's; records without it count all their steps) over the sum of those
    invocations' wall seconds. Wall seconds: a run that shared its core with more work than
    cores reads slower than the engine is."""
    if preset not in PRESETS:
        return {}
    path = Path(study_dir) / "results.csv"
    table = pd.read_csv(path) if path.exists() else _finished_jobs(Path(study_dir), preset)
    if table.empty:
        return {}
    run = table["steps_run"] if "steps_run" in table else table["steps"]
    table = table.assign(steps=run.where(run.notna(), table["steps"]))
    table = table[(table["status"] == "done") & (table["wall_seconds"] > 0)
                  & (table["steps"] > 0)]
    counts = {s: p.count for s, p in PRESETS[preset].items()}
    out: dict[tuple[str, int], float] = {}
    for (engine, dimension, system), group in table.groupby(["engine", "dimension",
                                                             "system"]):
        if system not in counts:
            continue
        work = float((group["steps"] * counts[system]).sum())
        out[(str(engine), int(dimension))] = work / float(group["wall_seconds"].sum())
    return out


def plan_study(preset: str, workers: int, *, engines: Sequence[str] | None = None,
               systems: Sequence[str] | None = None,
               throughput: dict[tuple[str, int], float] | None = None,
               source: str = "benchmarks/RESULTS.md") -> Plan:
    """The :class:`Plan` of a preset on ``workers`` workers (jobs from :func:`tilt_jobs`)."""
    if workers < 1:
        raise ValueError(f"workers = {workers}: must be >= 1")
    rates = dict(BENCHMARK_THROUGHPUT)
    rates.update(throughput or {})
    jobs = tilt_jobs(preset, Path("plan"), engines, systems)
    planned = []
    for j in jobs:
        p = PRESETS[preset][j.labels["system"]]
        rate = rates.get((j.engine, p.dimension)) or rates[("lammps", p.dimension)]
        low = j.policy.max_steps if not j.policy.until_steady else j.policy.min_steps
        low = max(low, min(j.policy.chunk_steps, j.policy.max_steps))
        planned.append(PlannedJob(j.name, j.engine, p.dimension, p.count, low,
                                  j.policy.max_steps, p.count * low / rate,
                                  p.count * j.policy.max_steps / rate, j.depends_on))
    used = {(j.engine, j.dimension): rates.get((j.engine, j.dimension),
                                               rates[("lammps", j.dimension)])
            for j in planned}

    def makespan(seconds: dict[str, float], slots: int) -> float:
        children: dict[str, list[str]] = {j.name: [] for j in planned}
        for j in planned:
            if j.depends_on:
                children[j.depends_on].append(j.name)
        tail: dict[str, float] = {}

        def remaining(name: str) -> float:
            if name not in tail:
                tail[name] = seconds[name] + max((remaining(c) for c in children[name]),
                                                 default=0.0)
            return tail[name]

        ready = [j.name for j in planned if j.depends_on is None]
        running: list[tuple[float, str]] = []
        clock = 0.0
        while ready or running:
            ready.sort(key=remaining, reverse=True)
            while ready and len(running) < slots:
                name = ready.pop(0)
                running.append((clock + seconds[name], name))
            running.sort()
            clock, done = running.pop(0)
            ready += children[done]
        return clock

    lows = {j.name: j.seconds_min for j in planned}
    highs = {j.name: j.seconds_max for j in planned}
    hour = 3600.0
    return Plan(preset, workers, tuple(planned), used, source,
                (sum(lows.values()) / hour, sum(highs.values()) / hour),
                (makespan(lows, workers) / hour, makespan(highs, workers) / hour),
                (makespan(lows, len(planned)) / hour, makespan(highs, len(planned)) / hour))
