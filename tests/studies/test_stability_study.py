"""The stability study: the outcome classifier (synthetic and real run directories), the
theory's critical time step, the engine's guard on an unstable contact (stopped within the
number of steps the integrator's growth rate allows, with a message naming dt and its bound),
and the smoke preset end to end through run_study and render_report."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.reference_engine import BlowUpError, run_scene
from bagnold.rundir import (
    DIVERGENCES,
    SERIES_COLUMNS,
    FailureKind,
    RunDirectory,
    RunFailure,
    read_failure,
)
from bagnold.scene import Scene, stability
from bagnold.studies import stability as study

# ---- the classifier on synthetic run directories ---------------------------------------------


def _series(path: Path, rows: list[dict[str, float]]) -> None:
    table = pd.DataFrame([{c: row.get(c, 0.0) for c in SERIES_COLUMNS} for row in rows])
    table.to_csv(path / "series.csv", index=False)


def _run_dir(tmp_path: Path, name: str, energies: list[float], overlaps: list[float] | None = None,
             failure: RunFailure | None = None) -> Path:
    run_dir = tmp_path / name
    run_dir.mkdir()
    overlaps = overlaps or [0.001] * len(energies)
    _series(run_dir, [{"step": 10 * k, "time": 0.01 * k, "kinetic_energy": e,
                       "max_overlap": o} for k, (e, o) in enumerate(zip(energies, overlaps))])
    (run_dir / "summary.json").write_text(json.dumps(
        {"steps": 10 * (len(energies) - 1), "completed": failure is None,
         "failure": None if failure is None else failure.message}))
    if failure:
        RunDirectory(run_dir).write_failure(failure)
    return run_dir


def test_a_quiet_run_is_stable(tmp_path: Path) -> None:
    run = _run_dir(tmp_path, "quiet", [1.0, 0.9, 0.8])
    got = study.classify_run_dir(run, max_overlap=0.1,
                                 energy_limit=lambda t: np.full_like(t, 2.0))
    assert got.outcome == study.STABLE and not got.nan_written


def test_a_non_finite_series_value_is_a_blow_up_that_corrupted_the_output(tmp_path: Path) -> None:
    run = _run_dir(tmp_path, "nan", [1.0, math.nan, 0.5])
    got = study.classify_run_dir(run, max_overlap=0.1)
    assert got.outcome == study.BLOW_UP and got.nan_written
    assert got.diverged_quantity == "series.csv:kinetic_energy" and got.step == 10


# Engine stops as the engines record them: (failure, expected quantity, value, step, stopper).
ENGINE_STOPS = {
    "energy": (RunFailure(FailureKind.ENERGY_RUNAWAY, "energy runaway at step 3000: ...", 3000,
                          stability.ENERGY_QUANTITY, 1.5e9, 80.0),
               stability.ENERGY_QUANTITY, 1.5e9, 3000, "energy guard"),
    "overlap": (RunFailure(FailureKind.OVERLAP_BEYOND_BOUND, "maximum overlap 0.132428 ...", 8,
                           "max_overlap", 0.132428, 0.1),
                "max_overlap", 0.132428, 8, "overlap bound"),
    "non-finite overlap": (RunFailure(FailureKind.NON_FINITE_STATE, "maximum overlap nan ...",
                                      12, "max_overlap", math.nan, 0.1),
                           "max_overlap", math.nan, 12, "non-finite check"),
    "escaped": (RunFailure(FailureKind.PARTICLE_ESCAPED, "a particle escaped ...", 40,
                           "z_span", 3e15, 1.4e15), "z_span", 3e15, 40, "escape check"),
    "lost": (RunFailure(FailureKind.PARTICLES_LOST, "engine lammps reported an error: ...",
                        400, "particles", 18.0, 0.0),
             "particles", 18.0, 400, "engine (lost atoms)"),
}


@pytest.mark.parametrize("name", sorted(ENGINE_STOPS))
def test_engine_stops_are_read_from_the_records_fields(tmp_path: Path, name: str) -> None:
    failure, quantity, value, step, stopper = ENGINE_STOPS[name]
    got = study.classify_run_dir(_run_dir(tmp_path, "run", [1.0, 1.0], failure=failure),
                                 max_overlap=0.1)
    assert (got.outcome, got.diverged_quantity, got.step, got.stopped_by) == (
        study.BLOW_UP, quantity, step, stopper)
    assert got.diverged_value == pytest.approx(value, nan_ok=True)


@pytest.mark.parametrize("name", sorted(ENGINE_STOPS))
def test_rewording_a_message_does_not_change_the_classification(tmp_path: Path,
                                                                 name: str) -> None:
    # The same record with its message replaced, by nothing, by another language's text, or
    # by another kind's words: the classifier reads the fields only.
    failure = ENGINE_STOPS[name][0]
    first = study.classify_run_dir(_run_dir(tmp_path, "as-written", [1.0, 1.0], failure=failure),
                                   max_overlap=0.1).to_dict()
    first.pop("detail")  # the message itself, quoted for people
    for k, text in enumerate(("", "Überlauf der Energie", "cannot write the run directory: full",
                              "maximum overlap 9 exceeds the bound 0.1 at step 1")):
        reworded = replace(failure, message=text)
        got = study.classify_run_dir(_run_dir(tmp_path, f"reworded{k}", [1.0, 1.0],
                                              failure=reworded), max_overlap=0.1).to_dict()
        got.pop("detail")
        assert got == pytest.approx(first, nan_ok=True), text


def test_growth_the_engine_did_not_stop_is_a_blow_up_with_no_stopper(tmp_path: Path) -> None:
    # energy over the limit at the third row; then an overlap case
    run = _run_dir(tmp_path, "grow", [1.0, 1.5, 3.0, 9.0])
    got = study.classify_run_dir(run, max_overlap=0.1,
                                 energy_limit=lambda t: np.full_like(t, 2.0))
    assert (got.outcome, got.diverged_quantity, got.step, got.stopped_by) == (
        study.BLOW_UP, stability.ENERGY_QUANTITY, 20, "")
    deep = _run_dir(tmp_path, "deep", [1.0, 1.0], overlaps=[0.01, 0.2])
    got = study.classify_run_dir(deep, max_overlap=0.1)
    assert (got.diverged_quantity, got.diverged_value) == ("max_overlap", 0.2)
    # an isolated collision: more energy at the end than brought in
    gain = _run_dir(tmp_path, "gain", [1.0, 0.2, 1.01])
    assert study.classify_run_dir(gain, max_overlap=0.1,
                                  final_energy_limit=1.0).outcome == study.BLOW_UP
    assert study.classify_run_dir(gain, max_overlap=0.1,
                                  final_energy_limit=1.02).outcome == study.STABLE


@pytest.mark.parametrize("kind", sorted(set(FailureKind) - DIVERGENCES, key=lambda k: k.value))
def test_a_stop_that_is_not_a_divergence_is_failed(tmp_path: Path, kind: FailureKind) -> None:
    # whatever its message says: here one a regex classifier would have called a blow-up
    failure = RunFailure(kind, "energy runaway at step 10: kinetic + rotational energy 5 "
                               "exceeds", 10)
    got = study.classify_run_dir(_run_dir(tmp_path, "broken", [1.0], failure=failure),
                                 max_overlap=0.1)
    assert got.outcome == study.FAILED and got.detail.startswith(kind.value)


def test_a_failure_json_of_an_older_version_is_read_as_unrecorded(tmp_path: Path) -> None:
    # main 9fb74bd wrote message and step only: the run failed, and nothing is parsed
    run = _run_dir(tmp_path, "old", [1.0, 1.0])
    (run / "failure.json").write_text(json.dumps({
        "message": "maximum overlap 0.132428 exceeds the bound 0.100000 at step 8", "step": 8,
        "checkpoint": "checkpoint.npz", "checkpoint_step": None, "resume": "start again"}))
    record = RunDirectory(run).read_failure()
    assert record is not None and (record.kind, record.step) == (FailureKind.UNRECORDED, 8)
    assert study.classify_run_dir(run, max_overlap=0.1).outcome == study.FAILED


# ---- the theory's critical dt -------------------------------------------------------------------
@pytest.mark.parametrize("integrator", study.INTEGRATORS)
def test_critical_dt_is_the_undamped_limit_and_damping_lowers_it(integrator: str) -> None:
    omega_limit, damping_limit = stability.STABILITY_LIMITS[integrator]
    assert study.critical_dt(integrator, 100.0, 0.0) == pytest.approx(omega_limit / 100.0,
                                                                       rel=1e-6)
    # damping alone: its own limit (quoted to 3 digits: Gear's is 6/11 = 0.5454...); both
    # together: below the smaller
    assert study.critical_dt(integrator, 1e-3, 50.0) == pytest.approx(damping_limit / 50.0,
                                                                      rel=1e-3)
    both = study.critical_dt(integrator, 100.0, 30.0)
    assert both <= min(omega_limit / 100.0, damping_limit / 30.0) * (1 + 1e-6)


def test_network_frequency_of_a_pair_is_the_pair_frequency() -> None:
    # two free unit spheres overlapping: omega^2 = k/m_eff = 2 k (linear); fixed: k/m
    positions = np.array([[0.0, 0.0, 0.0], [0.99, 0.0, 0.0]])
    kn = 2e5
    free = study.network_frequency(positions, np.ones(2), np.ones(2), np.array([False, False]),
                                   (50.0, 50.0), 3, "linear", kn, 0.0)
    assert free[0] == pytest.approx(math.sqrt(2 * kn), rel=1e-9) and free[2] == 1
    held = study.network_frequency(positions, np.ones(2), np.ones(2), np.array([True, False]),
                                   (50.0, 50.0), 3, "linear", kn, 0.0)
    assert held[0] == pytest.approx(math.sqrt(kn), rel=1e-9)


# ---- the engine's guard on an unstable contact --------------------------------------------------
def _resting_pair(dt: float, kn: float, g: float, perturbation: float, max_overlap: float
                  ) -> Scene:
    """A unit sphere on a fixed one under gravity g, undamped linear contact, displaced by
    ``perturbation`` below its static overlap m g / k_n."""
    static = g / kn
    return Scene.from_dict({
        "name": "resting", "dimension": 3, "seed": 1, "box": {"lx": 20.0, "ly": 20.0},
        "gravity": {"g": g, "tilt_deg": 0.0},
        "contact": {"law": "linear", "kn": kn, "tau_n": 0.0, "mu": 0.0},
        "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "fixed": True},
                      {"x": 5.0, "y": 5.0, "z": 6.0 - static - perturbation}],
        "run": {"dt": dt, "steps": 10_000, "allow_large_dt": True, "max_overlap": max_overlap,
                "sample_every": 10_000, "series_every": 1},
    })


def test_guard_stops_an_unstable_contact_within_the_steps_its_growth_rate_allows(
        tmp_path: Path) -> None:
    # In contact, the deviation x from the static overlap obeys x'' = -omega^2 x exactly
    # (linear law, constant gravity), omega^2 = k_n/m (the partner is fixed). At omega dt =
    # 2.5 velocity Verlet's map has eigenvalues lambda, 1/lambda with |lambda| = rho > 1, so
    # x_n = c1 lambda^n + c2 lambda^-n from x_0 = a0, x_1 = a0 (1 - (omega dt)^2/2). The
    # overlap passes the bound when |x_n| > max_overlap - static: by the first n with
    # |c1| rho^n - |c2| > max_overlap - static; the contact cannot open first, as its
    # amplitude would have to exceed the static overlap, which is larger.
    kn, g, a0, max_overlap = 2e5, 5e3, 1e-6, 0.04
    omega = math.sqrt(kn)
    dt = 2.5 / omega
    rho = stability.spectral_radius("velocity-verlet", omega, 0.0, dt)
    lam = -rho  # omega dt > 2: the growing eigenvalue is real and negative
    c1 = (a0 * (1 - (omega * dt) ** 2 / 2) - a0 / lam) / (lam - 1 / lam)
    c2 = a0 - c1
    static = g / kn
    reach = max_overlap - static
    assert reach < static  # the bound is met before the contact can open
    bound_steps = next(n for n in range(1, 10_000) if abs(c1) * rho**n - abs(c2) > reach)
    scene = _resting_pair(dt, kn, g, a0, max_overlap)
    with pytest.raises(BlowUpError) as info:
        run_scene(scene, tmp_path)
    failure = json.loads((tmp_path / "failure.json").read_text())
    assert failure["step"] <= bound_steps
    # not before the linear growth could have reached the bound from the largest start
    assert failure["step"] >= bound_steps - 2
    message = str(info.value)
    assert f"[run] dt = {dt:g}" in message and "stable bound dt <=" in message
    assert f"exceeds the bound {max_overlap:f}" in message
    got = study.classify_run_dir(tmp_path, max_overlap=max_overlap)
    assert (got.outcome, got.stopped_by, got.nan_written) == (study.BLOW_UP, "overlap bound",
                                                              False)
    # the record the core produced: its numbers, through the binding, into failure.json
    record = read_failure(tmp_path)
    raised = info.value.failure  # the same record; its message adds where to resume
    assert replace(record, message="") == replace(raised, message="")
    assert raised.message.startswith(record.message)
    assert (record.kind, record.quantity, record.limit) == (
        FailureKind.OVERLAP_BEYOND_BOUND, "max_overlap", max_overlap)
    assert record.value > max_overlap and record.step == failure["step"]
    # a reworded message: the same outcome
    failure["message"] = "the overlap grew too deep"
    (tmp_path / "failure.json").write_text(json.dumps(failure))
    assert study.classify_run_dir(tmp_path, max_overlap=max_overlap).to_dict() == {
        **got.to_dict(), "detail": "the overlap grew too deep"}


def test_the_same_contact_inside_the_limit_runs_to_the_end(tmp_path: Path) -> None:
    # omega dt = 1.9 < 2: stable; the guard lets it run
    kn, g = 2e5, 5e3
    scene = _resting_pair(1.9 / math.sqrt(kn), kn, g, 1e-6, 0.04).with_run(steps=2000)
    summary = run_scene(scene, tmp_path)
    assert summary.completed
    assert study.classify_run_dir(tmp_path, max_overlap=0.04).outcome == study.STABLE


# ---- end to end ---------------------------------------------------------------------------
@pytest.mark.slow
def test_smoke_preset_end_to_end(tmp_path: Path) -> None:
    from bagnold.report import render_report
    from bagnold.studies import run_study

    study_dir = run_study("stability", preset="smoke", out_dir=tmp_path, engines=[], workers=2)
    results = pd.read_csv(study_dir / "results.csv")
    for column in ("law", "integrator", "kn", "dt", "outcome", "dt_crit_predicted",
                   "diverged_quantity", "step", "engine", "impact_speed"):
        assert column in results.columns
    assert set(results["outcome"]) <= {study.STABLE, study.BLOW_UP, study.REFUSED,
                                       study.FAILED}
    boundaries = pd.read_csv(study_dir / "boundaries.csv")
    # every series bracketed: a stable dt below a blowing-up one
    assert (boundaries["dt_stable"] < boundaries["dt_blow_up"]).all()
    # the scene's bound is MARGIN inside the stiffest contact's limit: every series' first
    # probe, at that bound, is accepted by the scene and stable
    first = results.drop_duplicates("series")  # rows are in probe order
    assert (~first["refused_by_scene"].astype(bool)).all()
    assert (first["outcome"] == study.STABLE).all()
    assert np.allclose(first["dt"], first["scene_dt_bound"], rtol=1e-12)
    # A linear head-on collision is scale-free in the impact speed: the ODE and each
    # integrator's map are linear and contact is the sign of the overlap, so every trajectory
    # scales with v and each dt has the same outcome at both speeds of the preset.
    linear = results[(results["system"] == "collision") & (results["law"] == "linear")]
    for _, group in linear.groupby("integrator"):
        by_speed = {v: g.set_index("dt")["outcome"].sort_index()
                    for v, g in group.groupby("impact_speed")}
        assert len(by_speed) == 2
        slow, fast = by_speed.values()
        assert np.allclose(slow.index, fast.index, rtol=1e-12)
        assert slow.tolist() == fast.tolist()
    verdicts = json.loads((study_dir / "verdicts.json").read_text())
    by_claim = {(v["claim"], v.get("integrator")): v for v in verdicts}
    assert by_claim[("every dt the scene accepts is stable", None)]["verdict"] == "holds"
    assert by_claim[("no non-finite output", None)]["verdict"] == "holds"
    assert by_claim[("elastic box keeps its energy", "velocity-verlet")]["verdict"] == "holds"
    md, page = render_report(study_dir)
    assert "dt_crit" in md.read_text() and page.read_text().count("<img") >= 3
    # a rerun re-runs nothing
    again = run_study("stability", preset="smoke", out_dir=tmp_path, engines=[], workers=2)
    meta = json.loads((again / "study.json").read_text())
    assert meta["jobs_skipped"] >= 1
    assert pd.read_csv(again / "results.csv")["outcome"].tolist() == results["outcome"].tolist()


# ---- energy accounting: the law's and the scene's own formulas ---------------------------------
def test_snapshot_energy_is_the_engines_energy_for_unequal_hertz_spheres() -> None:
    # d = 1 on d = 2 (d_eff = 4/3), spinning and moving: the study's energies from the
    # snapshot alone equal the core's (the law's elastic energy, the scene's inertia)
    from bagnold.reference_engine import ReferenceEngine
    from bagnold.scene import SceneWarning

    with pytest.warns(SceneWarning):
        scene = Scene.from_dict({
            "dimension": 3, "box": {"lx": 20.0, "ly": 20.0}, "gravity": {"tilt_deg": 20.0},
            "contact": {"law": "hertz", "mu": 0.0},
            "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "diameter": 1.0, "vx": 0.3,
                           "wy": 2.0},
                          {"x": 6.49, "y": 5.0, "z": 5.0, "diameter": 2.0, "wz": -1.0}]})
    engine = ReferenceEngine(scene)
    got = study.snapshot_energy(engine.snapshot(), scene)
    core = engine._core
    assert got["elastic"] == pytest.approx(core.contact_energy(), rel=1e-12)
    assert got["rotational"] == pytest.approx(core.rotational_energy(), rel=1e-12)
    assert got["kinetic"] == pytest.approx(core.kinetic_energy(), rel=1e-12)
    assert got["gravitational"] == pytest.approx(core.gravitational_energy(), rel=1e-12)


def test_snapshot_energy_uses_the_scenes_inertia_for_disks() -> None:
    # 2D disks: I = m d^2/8, not a sphere's m d^2/10
    from bagnold.reference_engine import ReferenceEngine

    scene = Scene.from_dict({
        "dimension": 2, "box": {"lx": 20.0}, "inertia": "disk", "gravity": {"g": 0.0},
        "contact": {"law": "linear", "mu": 0.0},
        "particles": [{"x": 5.0, "y": 0.0, "z": 5.0, "wy": 3.0}]})
    engine = ReferenceEngine(scene)
    got = study.snapshot_energy(engine.snapshot(), scene)
    assert got["rotational"] == pytest.approx(0.5 * (1.0 / 8.0) * 9.0, rel=1e-14)
    assert got["rotational"] == pytest.approx(engine.rotational_energy(), rel=1e-14)


def test_the_study_judges_energy_with_the_engines_guard_bound() -> None:
    from bagnold.reference_engine.engine import ENERGY_GUARD_FACTOR

    limit = study.gravity_energy_limit(4.0, 10.0, 1.0)
    t = np.array([2.0, 3.0, 5.0])
    expected = ENERGY_GUARD_FACTOR * (2.0 + (t - 2.0) * math.sqrt(5.0)) ** 2
    assert np.allclose(limit(t), expected, rtol=1e-14)
