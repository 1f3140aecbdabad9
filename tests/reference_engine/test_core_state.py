"""The compiled core's state and ownership: settings fixed and validated at construction,
counters restored only through a validating call, run() answering with a bound RunStatus
whose fields (not its message) say how the run ended, and the typed record that reaches
failure.json."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bagnold.reference_engine import BlowUpError, ReferenceEngine, _core, run_scene
from bagnold.reference_engine.engine import failure_of_status
from bagnold.rundir import FailureKind, read_failure
from bagnold.scene import Scene


def _pair(dt: float = 1e-4, max_overlap: float = 0.1, speed: float = 0.0,
          **run: object) -> Scene:
    """Two unit spheres touching at x = 5 and 6, approaching at ``speed``, no gravity."""
    return Scene.from_dict({
        "dimension": 3, "box": {"lx": 20.0, "ly": 20.0}, "gravity": {"g": 0.0},
        "contact": {"law": "linear", "tau_n": 0.0, "mu": 0.0},
        "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": speed / 2},
                      {"x": 6.0, "y": 5.0, "z": 5.0, "vx": -speed / 2}],
        "run": {"dt": dt, "steps": 100, "max_overlap": max_overlap, "allow_large_dt": True,
                **run},
    })


def test_run_returns_a_bound_status_struct() -> None:
    engine = ReferenceEngine(_pair())
    status = engine._core.run(10, False)
    assert isinstance(status, _core.RunStatus)
    assert status.completed and status.outcome == _core.RunOutcome.completed
    assert status.steps_done == 10 and status.message == ""
    assert status.quantity == _core.CheckedQuantity.none and status.particle_id == -1


def test_an_overlap_beyond_its_bound_is_reported_as_numbers() -> None:
    # 10 sqrt(g d) head on with k_n = 2e5, undamped: the overlap reaches v/omega = 0.016 d
    bound = 0.005
    engine = ReferenceEngine(_pair(max_overlap=bound, speed=10.0))
    status = engine._core.run(1000, False)
    assert status.outcome == _core.RunOutcome.overlap_beyond_bound and not status.completed
    assert status.quantity == _core.CheckedQuantity.max_overlap
    assert status.value > bound and status.limit == bound
    assert status.step == engine.step_count == status.steps_done
    # the message is made from these fields, and the RunFailure carries the same numbers
    assert f"maximum overlap {status.value:f} exceeds the bound {bound:f}" in status.message
    failure = failure_of_status(status)
    assert (failure.kind, failure.quantity, failure.value, failure.limit, failure.step) == (
        FailureKind.OVERLAP_BEYOND_BOUND, "max_overlap", status.value, bound, status.step)


def test_a_blow_up_reaches_failure_json_as_a_typed_record(tmp_path: Path) -> None:
    scene = _pair(max_overlap=0.005, speed=10.0)
    with pytest.raises(BlowUpError) as info:
        run_scene(scene, tmp_path)
    record = read_failure(tmp_path)
    assert record is not None and record.kind is FailureKind.OVERLAP_BEYOND_BOUND
    assert record.diverged and record.quantity == "max_overlap" and record.limit == 0.005
    assert info.value.failure.kind is record.kind and info.value.failure.step == record.step


def test_the_engine_state_is_read_only_from_python() -> None:
    engine = ReferenceEngine(_pair())
    core = engine._core
    for name, value in (("step", 5), ("time", 1.0), ("builds_since_sort", 3)):
        with pytest.raises(AttributeError):
            setattr(core, name, value)
    core.restore_counters(7, 0.5, 2)
    assert (core.step, core.time, core.builds_since_sort) == (7, 0.5, 2)


@pytest.mark.parametrize(("arguments", "refusal"), [
    ((-1, 0.0, 0), r"step = -1: must be >= 0"),
    ((0, math.nan, 0), r"time = nan: must be finite and >= 0"),
    ((0, -1e-9, 0), r"time = -1e-09: must be finite and >= 0"),
    ((0, 0.0, -2), r"builds_since_sort = -2: must be >= 0"),
])
def test_restore_counters_refuses_a_state_no_run_can_have(arguments: tuple, refusal: str
                                                           ) -> None:
    core = ReferenceEngine(_pair())._core
    with pytest.raises(ValueError, match=refusal):
        core.restore_counters(*arguments)
    assert core.step == 0  # nothing was changed


def _settings(**changes: float) -> _core.EngineSettings:
    settings = _core.EngineSettings()
    for key, value in changes.items():
        setattr(settings, key, value)
    return settings


@pytest.mark.parametrize(("key", "value", "allowed"), [
    ("dt", 0.0, "finite and > 0"),
    ("dt", -1e-9, "finite and > 0"),
    ("skin", math.inf, "finite and > 0"),
    ("lx", -2.0, "finite and > 0"),
    ("dimension", 4, "2 or 3"),
    ("threads", 0, ">= 1"),
    ("max_overlap_bound", math.nan, "finite and > 0"),
    ("sort_every", -1, ">= 0"),
])
def test_settings_are_validated_at_construction(key: str, value: float, allowed: str) -> None:
    with pytest.raises(ValueError) as info:
        _core.Engine(_settings(**{key: value}), "linear")
    message = str(info.value)
    assert message.startswith(f"engine setting {key} = ") and f"must be {allowed}" in message
    shown = message.split(" = ", 1)[1].split(":", 1)[0]
    assert shown == f"{value:.15g}" or (math.isnan(value) and shown in ("nan", "-nan"))


def test_a_contact_constant_is_validated_with_its_key() -> None:
    settings = _core.EngineSettings()
    contact = settings.contact
    contact.kn = -5.0
    settings.contact = contact
    with pytest.raises(ValueError, match=r"engine setting contact.kn = -5: must be finite"):
        _core.Engine(settings, "linear")


def test_the_views_keep_the_engine_alive() -> None:
    # the Engine owns its simulation (unique_ptr); a view outliving every Python name of
    # the engine still reads its memory
    engine = ReferenceEngine(_pair())
    positions = engine.positions
    expected = np.array(positions)
    del engine
    assert np.array_equal(np.asarray(positions), expected)


def test_every_way_the_core_stops_has_a_failure_kind() -> None:
    from bagnold.reference_engine.engine import FAILURE_KIND_OF_OUTCOME

    stops = set(_core.RunOutcome) - {_core.RunOutcome.completed}
    assert set(FAILURE_KIND_OF_OUTCOME) == stops
    # the box being too small is the set-up's fault; every other stop of the core diverged
    assert {outcome for outcome, kind in FAILURE_KIND_OF_OUTCOME.items()
            if not kind.diverged} == {_core.RunOutcome.box_too_small}
