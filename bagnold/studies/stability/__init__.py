"""The stability study: dt and k_n pushed to failure, against the theory and the engine's guard.

Contract: takes a preset (``smoke``, ``quick``, ``paper``) and the engines; for each contact
law (linear, Hertz), integrator (velocity Verlet, Gear) and stiffness k_n (restitution held
fixed: τ_n ∝ k_n^-1/2, as the paper adjusts it), on two small systems --

* ``collision``: two unit spheres meeting head-on at an impact speed v (no gravity), run for
  three contact times; a point is a **blow-up** when the pair leaves with more kinetic
  energy than it brought (the contact is damped, Table I restitution: only the integrator can
  create energy);
* ``pile``: a small dense frictionless pile of a given depth, settled first at a safe dt,
  then run N steps at the probed dt; a **blow-up** is energy beyond what gravity can supply
  (:func:`bagnold.scene.stability.gravity_energy_bound`, the bound the reference engine's
  ``EnergyGuard`` stops runs with, applied to the run's files), an overlap beyond ``[run]
  max_overlap``, a non-finite number in any output, or an engine stop whose typed record
  (``failure.json``, a :class:`bagnold.rundir.RunFailure`) is a divergence (LAMMPS: lost
  atoms). The classifier reads the record's fields, never its message.

-- it brackets the critical time step dt_crit and bisects it geometrically, one probe per
series per round (each round is one :func:`bagnold.studies.runner.run_jobs` call: parallel,
content-keyed, resumable; a probe's classified outcome is kept in ``outcome.json`` under its
job key, so a rerun re-runs nothing, blow-ups included). Every probe runs with ``[run]
allow_large_dt = true``, so the engine's *run-time* guard is what stops it; whether the scene
would have been refused without that key is checked separately, for the guard verdicts.

The theory (:mod:`bagnold.scene.stability`): a contact linearised at overlap δ is an oscillator
x'' = -ω² x - c x' with ω² = k_n(δ)/m_eff, c = η(δ)/m_eff, both from the law's registry entry
(:meth:`bagnold.scene.laws.ForceLaw.linearised`; linear: k_n, η = k_n τ_n; Hertz: 3/2 k_n f,
η = k_n f τ_n, f = sqrt(δ/d)); each integrator's step is a linear map, unstable where
its spectral radius exceeds 1 (:func:`bagnold.scene.stability.spectral_radius`).
``dt_crit_predicted`` is that boundary for a pair of unit spheres (m_eff = 1/2) at the largest
overlap the run reached (Hertz; the linear law's ω does not depend on δ). For the pile a
second prediction, ``dt_crit_network``, takes the highest normal-mode frequency of the
settled pile's contact network (the stiffness matrix of its normal springs, fixed particles
held), which is higher than one pair's: a pile fails at a smaller dt.

Outputs in ``OUT/stability-PRESET/``: ``results.csv`` (one row per probe: ``system, engine,
law, integrator, kn, tau_n, impact_speed, layers, dt, outcome, diverged_quantity,
diverged_value, step, stopped_by, nan_written, refused_by_scene, scene_dt_bound,
dt_crit_predicted, dt_crit_network, max_overlap, ...``), ``boundaries.csv`` (per series the
measured bracket and the predictions), ``energy.csv`` (the long elastic runs' energy against
time), ``verdicts.json`` (the guard judged against the map, and the long runs), ``study.json``.
It reads engines and analysis; it never imports the report.

One module a job: :mod:`.theory` (critical dt of a pair and of a pile's network),
:mod:`.classifier` (a run directory as stable, blow-up or failed), :mod:`.scenes` (the
systems), :mod:`.energy` (energy accounting), :mod:`.bisection` (series, probes, settled
piles), :mod:`.verdicts` (boundaries and the guard's verdicts), :mod:`.presets` and
:mod:`.study` (the driver, :func:`run_stability_study`). The names below are re-exported here.
"""

from __future__ import annotations

from bagnold.studies.stability.bisection import (
    OUTCOME_FILE,
    SETTLE_DAMPING,
    SETTLED_VERSION,
    WIDEN,
    Series,
    build_series,
)
from bagnold.studies.stability.classifier import (
    BLOW_UP,
    CLASSIFIER_VERSION,
    ENERGY_QUANTITY,
    FAILED,
    REFUSED,
    STABLE,
    STOPPED_BY,
    Outcome,
    classify_run_dir,
    gravity_energy_limit,
)
from bagnold.studies.stability.energy import (
    energy_bound,
    energy_drift,
    long_run_table,
    snapshot_energy,
)
from bagnold.studies.stability.presets import (
    ENGINE_INTEGRATORS,
    INTEGRATORS,
    PRESETS,
    STUDY,
    StabilityPreset,
)
from bagnold.studies.stability.scenes import (
    PILE_BOX,
    PILE_PER_LAYER,
    collision_scene,
    elastic_box_scene,
    pile_scene,
    refused_by_scene,
)
from bagnold.studies.stability.study import run_stability_study
from bagnold.studies.stability.theory import (
    PAIR_MASS,
    TABLE_I_KN,
    critical_dt,
    network_frequency,
    pair_oscillator,
    predicted_dt_crit,
    scaled_tau_n,
)
from bagnold.studies.stability.verdicts import (
    WIDE_MARGIN,
    boundary_table,
    guard_verdicts,
    long_run_verdicts,
)

__all__ = [
    "BLOW_UP", "CLASSIFIER_VERSION", "ENERGY_QUANTITY", "ENGINE_INTEGRATORS", "FAILED",
    "INTEGRATORS", "OUTCOME_FILE", "PAIR_MASS", "PILE_BOX", "PILE_PER_LAYER", "PRESETS",
    "REFUSED", "SETTLED_VERSION", "SETTLE_DAMPING", "STABLE", "STOPPED_BY", "STUDY",
    "TABLE_I_KN", "WIDEN", "WIDE_MARGIN", "Outcome", "Series", "StabilityPreset",
    "boundary_table", "build_series", "classify_run_dir", "collision_scene", "critical_dt",
    "elastic_box_scene", "energy_bound", "energy_drift", "gravity_energy_limit",
    "guard_verdicts", "long_run_table", "long_run_verdicts", "network_frequency",
    "pair_oscillator", "pile_scene", "predicted_dt_crit", "refused_by_scene",
    "run_stability_study", "scaled_tau_n", "snapshot_energy",
]
