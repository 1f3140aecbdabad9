"""The deep preset is in the paper's regime, and a layered run is never fitted."""

from __future__ import annotations

from bagnold.studies.runner import JobResult
from bagnold.studies.tilt import (
    PAPER,
    PRESETS,
    ensemble_table,
    pile_layers,
    plan_study,
    regime_caveat,
    results_table,
)


def test_deep_preset_is_in_the_papers_regime() -> None:
    deep = PRESETS["deep"]
    three, two = deep["3d-hertz"], deep["2d-linear"]
    assert pile_layers(three) >= 35 and pile_layers(two) >= 60
    assert regime_caveat(three) is None and regime_caveat(two) is None
    assert three.realisations >= 3 and two.realisations >= 3
    assert {"reference", "lammps"} <= set(three.engines)
    # the accuracy study's 3D Hertz recommendation; 2D keeps the paper's dt
    assert three.dt == 4e-4 and two.dt == 1e-4
    # every angle holds 35 independent samples at the measured tau_int ~ 15 t0 of a deep
    # pile's mean v_x (>= 2 x 15 x 35 t0), the start > 4 relaxation times (tau ~ 175 t0)
    assert three.min_steps * three.dt >= 2 * 15 * 35 - 50
    assert three.start_steps * three.dt >= 4 * 175
    # deeper than the thin-pile limit below which theta_r depends on depth
    assert pile_layers(three) > PAPER["depth_independent_layers"]


def test_deep_plan_counts_every_realisation_of_both_engines() -> None:
    plan = plan_study("deep", 2)
    three = PRESETS["deep"]["3d-hertz"]
    per_chain = 1 + len(three.down)
    engines = len(three.engines)
    two = PRESETS["deep"]["2d-linear"]
    expected = (engines * three.realisations * per_chain
                + two.realisations * (1 + len(two.down) + len(two.up)))
    assert len(plan.jobs) == expected
    assert plan.wall_hours[0] <= plan.wall_hours[1]
    # more workers never make it slower, and the critical path bounds it from below
    wider = plan_study("deep", 16)
    assert wider.wall_hours[0] <= plan.wall_hours[0]
    assert wider.wall_hours[0] >= wider.critical_path_hours[0] - 1e-9


def _result(name: str, regime: str, layered: bool) -> JobResult:
    labels = {"system": "3d-hertz", "dimension": 3, "law": "hertz", "tilt_deg": 21.0,
              "sweep": "down", "engine": "reference", "realisation": 1}
    row = {"mean_vx": 3.0, "phi": 0.62, "phi_err": 1e-4, "layered": layered,
           "layering_power": 0.4 if layered else 0.01,
           "layering_reason": "ordered into layers parallel to the bottom" if layered
           else "disordered"}
    return JobResult(name, "k", "reference", "", "done", regime, 1000, 1.0, labels, row)


def test_a_layered_run_is_labelled_and_never_enters_the_ensemble_as_steady() -> None:
    table = results_table([_result("a", "steady", True), _result("b", "steady", False),
                           _result("c", "stopped", True)])
    assert list(table["regime"]) == ["layered", "steady", "stopped"]
    assert "layered, never fitted" in table["reason"].iloc[0]
    ensemble = ensemble_table(table.iloc[:1])
    assert ensemble["n_steady"].iloc[0] == 0
    assert ensemble["regime"].iloc[0] == "layered"
