"""The accuracy study: restitution errors against the closed forms converge at the integrator's
order, the k_n sweep keeps the paper's restitution, the spread and order helpers can fail,
the recommendation picks the cheapest setting inside the budget on a synthetic table, mixed
precision is swept only where it can run and is judged against double at the same dt, and the
smoke preset runs end to end with its report."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.adapters import get_adapter
from bagnold.scene import Scene, SceneError, laws
from bagnold.studies import accuracy
from tests.reference_engine.helpers import order_tolerance

REQUIRED_COLUMNS = {"system", "law", "engine", "integrator", "dt", "kn", "quantity", "value",
                    "reference_value", "error", "wall_seconds", "particle_steps_per_second",
                    "spread", "within_spread"}


def restitution_errors(system: str, integrator: str, dts: list[float], tmp_path: Path,
                       speed: float = 0.5) -> list[float]:
    """The study's head-on restitution measurement on the reference engine: the relative error
    of the phase-mean e against the registry's closed form / ODE oracle, per dt."""
    p = dataclasses.replace(accuracy.PRESETS["quick"][system], speeds=(speed,), phases=8)
    base = [s for s in accuracy.settings(p) if s.sweep == "dt"][0]
    engine = get_adapter("reference")
    out = []
    for dt in dts:
        s = dataclasses.replace(base, dt=dt, integrator=integrator)
        run_dir = tmp_path / f"{system}-{integrator}-{dt:g}"
        engine.run_scene(accuracy.restitution_scene(p, s, "t"), run_dir)
        e = accuracy.measured_restitution(run_dir, p.speeds, p.phases)[speed]
        truth = laws.get(p.law).collision(s.kn, s.tau_n, 0.5, speed).restitution
        out.append(float(np.mean(e) - truth) / truth)
    return out


def test_hertz_restitution_converges_at_velocity_verlet_order(tmp_path: Path) -> None:
    """Halving dt divides the Hertz restitution error by 2^2 (velocity Verlet is second
    order; the Hertz force and its damping vanish continuously at contact, so no step-level
    jump adds a lower order). The neglected next term is O(omega dt) = O(pi dt/t_c) relative
    to the leading one, at the coarser step of each pair: order_tolerance of that."""
    dts = [4e-4, 2e-4, 1e-4]
    errors = restitution_errors("3d-hertz", accuracy.VERLET, dts, tmp_path)
    c = laws.TABLE_I_HERTZ
    t_c = laws.HERTZ.collision(c.kn, c.tau_n, 0.5, 0.5).contact_time
    orders = accuracy.observed_orders(dts[::-1], errors[::-1])[1:]
    for dt_fine, order in zip(dts[::-1][1:], orders):
        tolerance = order_tolerance(math.pi * dt_fine / t_c)
        assert abs(order - 2) <= tolerance, (dts, errors, orders, tolerance)
    assert abs(errors[-1]) < abs(errors[0])


def test_linear_restitution_error_within_the_step_bound_and_shrinking(tmp_path: Path) -> None:
    """The linear law's damping force jumps at contact end, so its error per collision is
    bounded by one step of that jump, (kn tau_n/m_eff) dt / 2 relative, plus the smooth
    error (omega dt)^2/4 (tests/validation/test_restitution.py); averaged over onset phases
    it falls with dt."""
    dts = [4e-4, 1e-4, 2.5e-5]
    errors = restitution_errors("2d-linear", accuracy.VERLET, dts, tmp_path)
    c = laws.TABLE_I_LINEAR
    exact = laws.LINEAR.collision(c.kn, c.tau_n, 0.5, 1.0)
    omega = math.sqrt(c.kn / 0.5)
    for dt, error in zip(dts, errors):
        bound = c.kn * c.tau_n / 0.5 * dt / 2 / exact.restitution + (omega * dt) ** 2 / 4
        assert abs(error) <= bound, (dt, error, bound)
    assert abs(errors[0]) > abs(errors[1]) > abs(errors[2])


@pytest.mark.parametrize("law, exponent", [(laws.LINEAR.name, 0.5), (laws.HERTZ.name, 0.4)])
def test_tau_n_at_fixed_restitution_follows_the_laws_scaling(law: str, exponent: float) -> None:
    """At fixed e the linear law's e depends on tau_n sqrt(kn/m) only, the Hertz law's (at a
    fixed impact speed) on tau_n/T with T ~ (m/(kn v^1/2))^(2/5): so tau_n ~ kn^-1/2 and
    kn^-2/5. The solver knows neither scaling."""
    entry = laws.get(law)
    kn0, tau0 = entry.defaults.kn, entry.defaults.tau_n
    e0 = entry.restitution(kn0, tau0, 0.5, accuracy.restitution_speed(law))
    for kn in (2e4, 2e6):
        tau = accuracy.tau_n_for_restitution(law, kn, e0)
        assert tau == pytest.approx(tau0 * (kn0 / kn) ** exponent, rel=1e-6)


def test_tau_n_solver_refuses_an_impossible_restitution() -> None:
    with pytest.raises(ValueError, match="restitution = 1.2"):
        accuracy.tau_n_for_restitution(laws.LINEAR.name, 2e5, 1.2)


def test_observed_order_and_spread_helpers_can_fail() -> None:
    dts = [4e-4, 2e-4, 1e-4]
    assert accuracy.observed_orders(dts, [3.0 * dt**2 for dt in dts])[1:] == pytest.approx(
        [2.0, 2.0])
    assert accuracy.observed_orders(dts, [3.0 * dt for dt in dts])[1:] == pytest.approx(
        [1.0, 1.0])
    assert math.isnan(accuracy.observed_orders(dts, [1.0, 0.0, 1.0])[1])
    assert accuracy.chaotic_spread([0.5, 0.5, 0.5]) == 0.0
    assert math.isnan(accuracy.chaotic_spread([0.5]))
    # two realisations 0.1 apart: s = 0.1/sqrt(2), t(0.995, 1 dof) = 63.66
    assert accuracy.chaotic_spread([0.0, 0.1]) == pytest.approx(63.657 * 0.1, rel=1e-4)


def synthetic_table(rows: list[tuple[str, float, float, float, float]]) -> pd.DataFrame:
    """(integrator, dt, restitution relative error, phi error, chute wall seconds) per
    setting, the Table I k_n, as results_table writes them."""
    out = []
    for integrator, dt, rest, phi, wall in rows:
        base = {"system": "3d-hertz", "engine": "reference", "integrator": integrator,
                "dt": dt, "kn": 2e5, "sweep": "dt", "status": "done", "chute_wall_seconds": wall,
                "cost_seconds": wall,
                "steps": 10.0 / dt}
        out.append({**base, "quantity": "restitution_v0.5", "relative_error": rest,
                    "value": 0.9 * (1 + rest), "error": rest * 0.9, "reference_value": 0.9,
                    "spread": 0.0})
        out.append({**base, "quantity": "phi", "value": 0.6 + phi, "error": phi,
                    "relative_error": phi / 0.6, "reference_value": 0.6, "spread": 0.001})
    return pd.DataFrame(out)


def test_recommendation_picks_the_cheapest_setting_inside_the_budget() -> None:
    table = synthetic_table([
        ("velocity-verlet", 2.5e-5, 1e-6, 0.0, 40.0),
        ("velocity-verlet", 1e-4, 1e-4, 0.0005, 10.0),     # the paper's setting
        ("velocity-verlet", 4e-4, 0.004, 0.0015, 2.5),     # inside: the answer
        ("gear3", 4e-4, 0.0001, 0.0030, 2.0),              # cheaper, but phi outside
        ("velocity-verlet", 1.6e-3, 0.02, 0.0001, 0.7),    # cheapest, restitution outside
    ])
    (entry,) = accuracy.recommend(table)
    best = entry["recommended"]
    assert (best["integrator"], best["dt"]) == ("velocity-verlet", 4e-4)
    assert entry["cheaper_than_paper"] == pytest.approx(10.0 / 2.5)
    assert entry["cheaper_than_paper_steps"] == pytest.approx(4.0)
    assert best["checks"]["phi"]["below_spread"] is False  # 0.0015 > spread 0.001
    verdicts = {(c["integrator"], c["dt"]): c["verdict"] for c in entry["candidates"]}
    assert verdicts[("gear3", 4e-4)] == "fails"  # 0.003 beyond the limit and the spread
    assert verdicts[("velocity-verlet", 1.6e-3)] == "fails"
    assert "unresolved" not in entry


def test_recommendation_says_when_nothing_is_inside_the_budget_or_chaos_hides_it() -> None:
    table = synthetic_table([("velocity-verlet", 1e-4, 0.05, 0.01, 10.0)])
    table.loc[table["quantity"] == "phi", "spread"] = 0.005  # wider than the 0.002 budget
    (entry,) = accuracy.recommend(table)
    assert entry["recommended"] is None and "no measured setting" in entry["reason"]
    assert entry["recommended_unresolved"] is None  # restitution fails: nothing to offer
    assert "phi" in entry["unresolved"]


def test_a_setting_whose_error_chaos_hides_is_unresolved_not_recommended() -> None:
    table = synthetic_table([("velocity-verlet", 1e-4, 1e-4, 0.001, 10.0),
                             ("velocity-verlet", 4e-4, 0.004, 0.004, 2.5)])
    table.loc[table["quantity"] == "phi", "spread"] = 0.005  # wider than the 0.002 budget
    (entry,) = accuracy.recommend(table)
    assert entry["recommended"] is None
    shown = entry["recommended_unresolved"]
    assert (shown["dt"], shown["verdict"]) == (4e-4, "unresolved")
    assert shown["checks"]["phi"]["verdict"] == "unresolved"
    assert shown["checks"]["restitution"]["verdict"] == "passes"
    assert entry["cheaper_than_paper"] == pytest.approx(4.0)


def test_dt_trend_recovers_a_linear_shift_and_bounds_it_with_the_replica_scatter() -> None:
    """A phi falling by 2 per unit dt, measured at five dts with no noise, and six
    realisations of the paper's setting with sample standard deviation s: the fit returns the
    slope, se = s / sqrt(sum (dt - mean)^2), and the bound |c1| + t(0.995, 5) se."""
    dts = [2.5e-5, 1e-4, 4e-4, 8e-4, 1.6e-3]
    table = synthetic_table([("velocity-verlet", dt, 1e-4, 0.0, 1.0) for dt in dts])
    phi = table["quantity"] == "phi"
    table.loc[phi, "value"] = 0.6 - 2.0 * table.loc[phi, "dt"]
    replicas = 0.6 - 2.0 * 1e-4 + np.array([-0.002, -0.001, 0.0, 0.0, 0.001, 0.002])
    rows = [{"system": "3d-hertz", "engine": "reference", "integrator": "velocity-verlet",
             "dt": 1e-4, "kn": 2e5, "sweep": "replica", "status": "done", "quantity": "phi",
             "value": v} for v in replicas[1:]]
    table.loc[phi & np.isclose(table["dt"], 1e-4), "value"] = replicas[0]
    table = pd.concat([table, pd.DataFrame(rows)], ignore_index=True)
    (trend,) = [t for t in accuracy.dt_trends(table) if t["quantity"] == "phi"]
    s = float(np.std(replicas, ddof=1))
    spread_dt = float(np.sum((np.array(dts) - np.mean(dts)) ** 2))
    # one point (dt = 1e-4) carries the first replica's offset: the slope moves by its share
    lever = (1e-4 - np.mean(dts)) / spread_dt
    assert trend["slope"] == pytest.approx(-2.0 + lever * -0.002, rel=1e-9)
    assert trend["slope_err"] == pytest.approx(s / math.sqrt(spread_dt), rel=1e-12)
    assert trend["bound_per_dt"] == pytest.approx(abs(trend["slope"]) + 4.0321 * trend[
        "slope_err"], rel=1e-4)


def test_the_pooled_trend_resolves_what_single_runs_cannot() -> None:
    """Each run's phi error hides in a 0.005 spread, but the sweep has no trend and the
    replicas scatter by 0.0004: the trend bound (|c1| + t se) dt stays inside 0.002 up to
    the dt where it reaches it, and the cheapest such setting is recommended by the trend."""
    dts = [2.5e-5, 1e-4, 4e-4, 1.6e-3]
    table = synthetic_table([("velocity-verlet", dt, 1e-4, 0.0, 1e-4 / dt) for dt in dts])
    table.loc[table["quantity"] == "phi", "spread"] = 0.005
    replicas = [{"system": "3d-hertz", "engine": "reference", "integrator": "velocity-verlet",
                 "dt": 1e-4, "kn": 2e5, "sweep": "replica", "status": "done",
                 "quantity": "phi", "value": 0.6 + d} for d in (-4e-4, 0.0, 4e-4)]
    table = pd.concat([table, pd.DataFrame(replicas)], ignore_index=True)
    (entry,) = accuracy.recommend(table)
    assert entry["recommended"] is None  # every single run is unresolved
    (trend,) = [t for t in accuracy.dt_trends(table) if t["quantity"] == "phi"]
    limit = accuracy.BUDGET["phi"]["limit"]
    allowed = [dt for dt in dts if trend["bound_per_dt"] * dt <= limit]
    assert allowed and allowed != dts  # the bound grows with dt: it cuts the sweep
    assert entry["recommended_by_trend"]["dt"] == max(allowed)


def test_precision_sweep_only_on_the_reference_engine_and_laws_with_a_float_kernel(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Mixed settings (velocity Verlet, Table I, the preset's precision dts) are jobs of the
    reference engine only; LAMMPS gets them as unsupported rows naming precision; a law
    without a float kernel has no precision sweep (its Scene would refuse it); the double
    settings keep scenes without a precision key, so their names and resume keys stay."""
    # the smoke systems with LAMMPS among their engines (the quick preset's many settings
    # would take seconds to build); building jobs runs nothing
    preset = {system: dataclasses.replace(p, engines=("reference", "lammps"))
              for system, p in accuracy.PRESETS["smoke"].items()}
    monkeypatch.setitem(accuracy.PRESETS, "two-engines", preset)
    jobs, refused = accuracy.accuracy_jobs("two-engines", tmp_path, ["reference", "lammps"])
    mixed = [j for j in jobs if j.labels.get("precision") == accuracy.MIXED]
    for system, p in preset.items():
        ours = [j for j in mixed if j.labels["system"] == system]
        assert {j.engine for j in ours} == {"reference"}
        assert sorted(j.labels["dt"] for j in ours if j.labels["kind"] == "chute") == sorted(
            accuracy.precision_dts(p))
        assert all(j.scene.run.precision == accuracy.MIXED
                   and j.scene.run.integrator == accuracy.VERLET for j in ours)
        lammps = [r for r in refused if r["system"] == system and r["engine"] == "lammps"
                  and r["precision"] == accuracy.MIXED]
        assert sorted(r["dt"] for r in lammps) == sorted(accuracy.precision_dts(p))
        assert all("precision" in r["reason"] for r in lammps)
    assert not [j for j in jobs if j.engine == "lammps"
                and j.labels.get("precision") != "double"]
    names = [j.name for j in jobs]
    assert len(names) == len(set(names))  # a mixed job never takes a double job's name
    for j in jobs:
        if j.labels.get("precision") == "double":
            assert "precision" not in j.scene.to_dict()["run"], j.name
            assert "mixed" not in j.name
    # a law without a float kernel: no precision sweep, and the Scene refuses mixed for it
    assert not laws.HOOKE_MASS_DAMPED.mixed_kernel
    p = dataclasses.replace(accuracy.PRESETS["smoke"]["3d-hertz"],
                            law=laws.HOOKE_MASS_DAMPED.name)
    plain = accuracy.settings(p)
    assert plain and not [s for s in plain if s.sweep == accuracy.PRECISION_SWEEP]
    data = accuracy.chute_scene(p, plain[0], "t", None).to_dict()
    with pytest.raises(SceneError, match="precision"):
        Scene.from_dict({**data, "run": {**data["run"], "precision": accuracy.MIXED}})
    for p in accuracy.PRESETS["smoke"].values():
        swept = [s for s in accuracy.settings(p) if s.sweep == accuracy.PRECISION_SWEEP]
        assert swept and {s.precision for s in swept} == {accuracy.MIXED}
        assert [s.dt for s in swept] == list(accuracy.precision_dts(p))


def test_precision_dts_and_precision_are_checked() -> None:
    p = accuracy.PRESETS["smoke"]["2d-linear"]
    with pytest.raises(ValueError, match=r"precision_dts = \(0.0002,\)"):
        dataclasses.replace(p, precision_dts=(2e-4,))     # no double twin at 2e-4
    with pytest.raises(ValueError, match="precision_dts"):
        dataclasses.replace(p, precision_dts=(4e-4,))     # the paper's dt is missing
    with pytest.raises(ValueError, match="precision = 'half'"):
        accuracy.Setting(accuracy.VERLET, 1e-4, 2e5, 1e-5, "precision", "half")


def precision_table(differences: dict[str, tuple[float, float]], dt: float = 1e-4
                    ) -> pd.DataFrame:
    """A results table with a double and a mixed run at ``dt``: per chute quantity
    (mixed - double, spread), the double value 0.5; restitution e 0.9 (1 + 1e-4) double and
    0.9 (1 + 3e-4) mixed against an oracle of 0.9. A Gear run and a k_n-sweep run at the same
    dt carry other values: the twin must be the velocity-Verlet run at Table I's k_n."""
    rows = []
    for precision, sweep, integrator, kn, shift in (  # the distractors come first
            ("double", "dt", "gear3", 2e5, 7.0), ("double", "kn", "velocity-verlet", 2e4, 9.0),
            ("double", "dt", "velocity-verlet", 2e5, 0.0),
            ("mixed", "precision", "velocity-verlet", 2e5, 1.0)):
        base = {"system": "3d-hertz", "engine": "reference", "integrator": integrator,
                "dt": dt, "kn": kn, "sweep": sweep, "precision": precision, "status": "done",
                "wall_seconds": 2.0 if precision == "double" else 1.0}
        e = 0.9 * (1 + (3e-4 if precision == "mixed" else 1e-4 + shift * 1e-3))
        rows.append({**base, "quantity": "restitution_v0.5", "value": e,
                     "reference_value": 0.9, "relative_error": (e - 0.9) / 0.9, "spread": 0.0})
        for quantity, (difference, spread) in differences.items():
            rows.append({**base, "quantity": quantity, "spread": spread,
                         "value": 0.5 + (difference if precision == "mixed" else shift)})
    return pd.DataFrame(rows)


def test_mixed_against_double_judges_each_difference_by_the_chaotic_spread() -> None:
    assert accuracy.precision_verdict(0.001, 0.002) == accuracy.WITHIN
    assert accuracy.precision_verdict(-0.002, 0.002) == accuracy.WITHIN   # on the edge
    assert accuracy.precision_verdict(-0.003, 0.002) == accuracy.BEYOND
    assert accuracy.precision_verdict(0.001, math.nan) == accuracy.UNRESOLVED
    assert accuracy.precision_verdict(math.nan, 0.002) == accuracy.UNRESOLVED
    table = precision_table({"phi": (0.001, 0.004), "mean_vx": (-0.05, 0.01),
                             "stress_ratio": (0.002, math.nan)})
    (entry,) = accuracy.mixed_against_double(table)
    assert (entry["system"], entry["engine"]) == ("3d-hertz", "reference")
    rows = {r["quantity"]: r for r in entry["rows"]}
    assert set(rows) == set(accuracy.PRECISION_QUANTITIES)
    assert rows["phi"]["difference"] == pytest.approx(0.001)
    assert rows["mean_vx"]["difference"] == pytest.approx(-0.05)
    assert rows["phi"]["spread"] == 0.004
    assert {q: r["verdict"] for q, r in rows.items()} == {
        "phi": accuracy.WITHIN, "mean_vx": accuracy.BEYOND, "stress_ratio": accuracy.UNRESOLVED}
    assert entry["verdicts"] == {q: r["verdict"] for q, r in rows.items()}
    (rest,) = entry["restitution"]
    assert rest["double_error"] == pytest.approx(1e-4) and rest["mixed_error"] == pytest.approx(
        3e-4)
    assert rest["relative_difference"] == pytest.approx(2e-4)
    assert entry["double_over_mixed_wall"] == pytest.approx(2.0)
    summary = entry["summary"]
    assert "within the chaotic spread for phi at dt = 0.0001" in summary
    assert "beyond the spread for v_x" in summary and "unresolved for the stress ratio" in summary
    assert "at most 0.0002" in summary


def test_mixed_against_double_pairs_by_dt_and_takes_the_worst_verdict() -> None:
    """At 1e-4 phi is within the spread, at 4e-4 beyond it: each row is judged against the
    double run of its own dt, and the quantity's overall verdict is the worse."""
    table = pd.concat([precision_table({"phi": (0.001, 0.004)}, dt=1e-4),
                       precision_table({"phi": (0.006, 0.004)}, dt=4e-4)], ignore_index=True)
    (entry,) = accuracy.mixed_against_double(table)
    by_dt = {r["dt"]: r for r in entry["rows"]}
    assert by_dt[1e-4]["difference"] == pytest.approx(0.001)
    assert by_dt[4e-4]["difference"] == pytest.approx(0.006)
    assert (by_dt[1e-4]["verdict"], by_dt[4e-4]["verdict"]) == (accuracy.WITHIN, accuracy.BEYOND)
    assert entry["verdicts"] == {"phi": accuracy.BEYOND}
    # no mixed run: nothing to say
    assert accuracy.mixed_against_double(table[table["precision"] == "double"]) == []


def test_smoke_preset_end_to_end(tmp_path: Path) -> None:
    from bagnold.report import render_report
    from bagnold.studies import run_study

    study = run_study("accuracy", preset="smoke", out_dir=tmp_path, engines=[], workers=2)
    table = pd.read_csv(study / "results.csv")
    assert REQUIRED_COLUMNS <= set(table.columns)
    meta = json.loads((study / "study.json").read_text())
    assert meta["study"] == "accuracy" and meta["engines"] == ["reference"]
    for system, p in accuracy.PRESETS["smoke"].items():
        rows = table[table["system"] == system]
        labelled = {(r.integrator, round(r.dt, 12), r.kn, r.precision)
                    for r in rows.itertuples() if r.sweep != "replica"}
        wanted = {(s.integrator, round(s.dt, 12), s.kn, s.precision)
                  for s in accuracy.settings(p)}
        assert labelled == wanted
        assert set(rows.loc[rows["precision"] == accuracy.MIXED, "sweep"]) == {
            accuracy.PRECISION_SWEEP}
        assert (rows["status"] == "done").all(), rows[rows["status"] != "done"]
        rest = rows[rows["quantity"].str.startswith("restitution")]
        # every restitution error is finite and within 1 % at these steps (the budget)
        assert rest["relative_error"].abs().max() < 0.01
        assert len(rows[rows["sweep"] == "replica"]) == p.replicas * len(
            accuracy.CHUTE_QUANTITIES)
        # the finest velocity-Verlet run is its own reference
        finest = rows[(rows["sweep"] == "dt") & (rows["integrator"] == accuracy.VERLET)
                      & (rows["quantity"] == "mean_vx")].sort_values("dt").iloc[0]
        assert finest["error"] == 0.0 and finest["value"] == finest["reference_value"]
    # every run started from the one settled state (same hash in each summary)
    hashes = {json.loads(f.read_text())["initial_state_hash"]
              for f in (study / "3d-hertz" / "reference" / "chute").glob("*/summary.json")}
    assert len(hashes) == 1
    recommendation = json.loads((study / "recommendation.json").read_text())
    assert {e["system"] for e in recommendation["systems"]} == set(accuracy.PRESETS["smoke"])
    # the budget still ranks the double settings only
    assert all(c["sweep"] != accuracy.PRECISION_SWEEP for e in recommendation["systems"]
               for c in e["candidates"])
    precision = {e["system"]: e for e in recommendation["precision"]}
    assert set(precision) == set(accuracy.PRESETS["smoke"])
    for system, p in accuracy.PRESETS["smoke"].items():
        entry = precision[system]
        assert entry["engine"] == "reference" and entry["summary"]
        assert {(r["dt"], r["quantity"]) for r in entry["rows"]} == {
            (dt, q) for dt in accuracy.precision_dts(p) for q in accuracy.PRECISION_QUANTITIES}
        rows = table[(table["system"] == system) & (table["integrator"] == accuracy.VERLET)
                     & np.isclose(table["kn"], 2e5)]
        for r in entry["rows"]:  # mixed - double at the same dt, read back from results.csv
            at = rows[np.isclose(rows["dt"], r["dt"]) & (rows["quantity"] == r["quantity"])]
            mixed = at.loc[at["precision"] == accuracy.MIXED, "value"].item()
            double = at.loc[(at["precision"] == "double") & (at["sweep"] == "dt"),
                            "value"].item()
            assert r["difference"] == pytest.approx(mixed - double, rel=1e-12, abs=1e-15)
            assert r["verdict"] == accuracy.precision_verdict(r["difference"], r["spread"])
        assert len(entry["restitution"]) == len(accuracy.precision_dts(p)) * len(p.speeds)
        # the float kernel ran: restitution moves, though far inside the 1 % budget
        differences = [abs(r["relative_difference"]) for r in entry["restitution"]]
        assert 0.0 < max(differences) < accuracy.BUDGET["restitution"]["limit"]
    md, page = render_report(study)
    text = page.read_text()
    assert text.count("<img") == 2 * len(accuracy.PRESETS["smoke"])
    assert "Recommendation" in text and "Results" in text
    assert text.count("mixed against double") == len(accuracy.PRESETS["smoke"])
    # a rerun finds every job done and re-tabulates the same numbers
    again = run_study("accuracy", preset="smoke", out_dir=tmp_path, engines=[], workers=2)
    assert json.loads((again / "study.json").read_text())["jobs_skipped"] == meta["jobs"]
    pd.testing.assert_frame_equal(pd.read_csv(again / "results.csv").drop(
        columns=["wall_seconds", "chute_wall_seconds", "particle_steps_per_second"]),
        table.drop(columns=["wall_seconds", "chute_wall_seconds",
                            "particle_steps_per_second"]))


def _replica_table(phi_ref: list[float], phi_lmp: list[float],
                   vx_ref: list[float], vx_lmp: list[float]) -> pd.DataFrame:
    rows = []
    for engine, phis, vxs in (("reference", phi_ref, vx_ref), ("lammps", phi_lmp, vx_lmp)):
        for phi, vx in zip(phis, vxs, strict=True):
            for quantity, value in (("phi", phi), ("mean_vx", vx)):
                rows.append({"system": "3d-hertz", "engine": engine,
                             "integrator": "velocity-verlet", "dt": 1e-4, "kn": 2e5,
                             "sweep": "replica", "quantity": quantity, "value": value,
                             "status": "done"})
    return pd.DataFrame(rows)


def test_engines_agree_is_an_equivalence_test_never_a_non_significance() -> None:
    """phi within DEFAULTS.phi_margin, v_x within flow_margin of the reference mean: a
    small gap with a small spread is equivalent, a 0.01 gap in phi differs, and a large
    spread is inconclusive however close the means (where Welch's p would say "agrees")."""
    from bagnold.analysis.statistics import DEFAULTS

    tight = [0.5700, 0.5702, 0.5698, 0.5701, 0.5699]
    result = {(r["quantity"], r["outcome"]) for r in accuracy.engines_agree(_replica_table(
        tight, [p + 0.0003 for p in tight], [1.00, 1.01, 0.99, 1.00, 1.00],
        [1.00, 1.01, 0.99, 1.00, 1.01]))}
    assert result == {("phi", "equivalent"), ("mean_vx", "equivalent")}
    gap = accuracy.engines_agree(_replica_table(
        tight, [p + 0.01 for p in tight], [1.0] * 5, [1.0 + 3 * DEFAULTS.flow_margin] * 4
        + [1.0 + 3 * DEFAULTS.flow_margin + 1e-3]))
    assert {r["quantity"]: r["outcome"] for r in gap} == {"phi": "differs", "mean_vx": "differs"}
    wide = [0.55, 0.59, 0.56, 0.58, 0.57]
    loose = accuracy.engines_agree(_replica_table(wide, [p + 1e-4 for p in wide[::-1]],
                                                  [1.0] * 5, [1.0] * 5))
    phi = next(r for r in loose if r["quantity"] == "phi")
    assert phi["outcome"] == "inconclusive" and not phi["agree"]
    assert phi["margin"] == DEFAULTS.phi_margin and "more realisation" in phi["text"]
