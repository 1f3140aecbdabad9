"""Property-based fuzzing (hypothesis) of the Scene contract and the state-file reader.

Every generated input is either accepted (and a small scene builds its initial state and
steps) or refused with the contract's own error naming what is wrong (SceneError naming a
scene key; ValueError naming the state file, and row and column for a bad value) — never
another exception, i.e. never a traceback on the command line.

CI runs a few seconds' worth (``max_examples`` below); ``BAGNOLD_FUZZ_EXAMPLES=N`` runs N
examples per property. ``BAGNOLD_FUZZ_REPORT=FILE`` appends the outcome counts as JSON.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
from collections import Counter
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings  # in the test extra: missing is a failure
from hypothesis import strategies as st

from bagnold.reference_engine import BlowUpError, ReferenceEngine
from bagnold.rundir import FINAL_STATE_COLUMNS
from bagnold.scene import Scene, SceneError, build_initial_state, load_scene
from bagnold.scene.generate import read_state_file

EXAMPLES = int(os.environ.get("BAGNOLD_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize="BAGNOLD_FUZZ_EXAMPLES"
                not in os.environ,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
OUTCOMES: dict[str, Counter[str]] = {"scene": Counter(), "state_file": Counter(),
                                     "scene_file": Counter()}

BASE: dict[str, Any] = {
    "name": "fuzz", "dimension": 2, "seed": 1, "box": {"lx": 12.0},
    "gravity": {"g": 1.0, "tilt_deg": 20.0},
    "contact": {"law": "linear", "kn": 2e5, "tau_n": 8.375e-5, "mu": 0.5},
    "bottom": {"kind": "regular-array", "diameter": 2.0}, "fill": {"count": 12},
    "run": {"dt": 1e-4, "steps": 20},
}
SECTIONS = {
    "": ["name", "dimension", "seed", "inertia"],
    "box": ["lx", "ly"], "gravity": ["g", "tilt_deg"],
    "contact": ["law", "kn", "kt_over_kn", "tau_n", "tau_t_over_tau_n", "mu",
                "clamp_attractive"],
    "bottom": ["kind", "diameter", "thickness", "spacing"],
    "fill": ["count", "diameter", "packing_fraction"], "init": ["state_file"],
    "run": ["dt", "steps", "integrator", "sample_every", "series_every", "checkpoint_every",
            "skin", "threads", "max_overlap", "sort_every", "allow_large_dt"],
}
KEY_NAMED = re.compile(r"scene key|scene keys|\[\w+\]|\[\[particles\]\]|2D scene|initial "
                       r"configuration")

numbers = st.one_of(
    st.integers(-10**12, 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.0, 1e-300, 1e300, 2, 3, 0.5, 1e-4, 1e-2, 1e6, 10**6, 10**15,
                     2**31, -2**31, 1e12]),
)
values = st.one_of(
    numbers, st.booleans(), st.text(max_size=8),
    st.sampled_from(["linear", "hertz", "gear3", "velocity-verlet", "none", "rough-rcp",
                     "regular-array", "disk", "sphere", "", "missing.csv"]),
    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(),
                                                         max_size=2),
)


@st.composite
def mutated_scenes(draw: st.DrawFn) -> tuple[dict[str, Any], list[str]]:
    """The base scene with 1-4 keys set to arbitrary values, deleted, or made up."""
    data = copy.deepcopy(BASE)
    if draw(st.booleans()):
        data.update(dimension=3, box={"lx": 6.0, "ly": 6.0},
                    bottom={"kind": draw(st.sampled_from(["rough-rcp", "none"]))})
    touched = []
    for _ in range(draw(st.integers(1, 4))):
        section = draw(st.sampled_from(sorted(SECTIONS)))
        key = draw(st.sampled_from(SECTIONS[section] + ["bogus"]))
        table = data if section == "" else data.setdefault(section, {})
        if not isinstance(table, dict):
            continue
        action = draw(st.sampled_from(["set", "set", "set", "delete", "replace-table"]))
        if action == "delete":
            table.pop(key, None)
        elif action == "replace-table" and section:
            data[section] = draw(values)
        else:
            table[key] = draw(values)
        touched.append(f"[{section}] {key}" if section else key)
    if draw(st.integers(0, 9)) == 0:
        data["particles"] = draw(st.lists(st.dictionaries(
            st.sampled_from(["x", "y", "z", "vx", "diameter", "fixed", "spin"]), values,
            max_size=5), max_size=3))
    return data, touched


def _small(scene: Scene) -> bool:
    """Scenes cheap enough to build and step in a unit test (the fuzzer also draws valid
    scenes of 10^12 particles, which the contract rightly accepts)."""
    area = scene.box.lx * (scene.box.ly if scene.dimension == 3 else 1.0)
    return (scene.fill.count <= 60 and area <= 400 and scene.box.lx <= 100
            and scene.bottom.diameter >= 0.3 and scene.fill.diameter >= 0.3
            and scene.run.skin <= 10 and scene.bottom.thickness <= 4
            and scene.run.threads <= 2)


@FUZZ
@given(mutated_scenes())
def test_scene_contract_accepts_or_names_the_key(case: tuple[dict[str, Any], list[str]]
                                                 ) -> None:
    data, _touched = case
    try:
        scene = Scene.from_dict(data)
    except SceneError as exc:
        assert KEY_NAMED.search(str(exc)), str(exc)
        OUTCOMES["scene"]["refused by Scene (key named)"] += 1
        return
    if not _small(scene):
        OUTCOMES["scene"]["accepted (too large to build here)"] += 1
        return
    try:
        state = build_initial_state(scene)
    except SceneError as exc:
        assert KEY_NAMED.search(str(exc)), str(exc)
        OUTCOMES["scene"]["refused building the initial state (key named)"] += 1
        return
    engine = ReferenceEngine(scene, state=state)
    try:
        engine.step(20)
    except BlowUpError as exc:
        assert "step" in str(exc)
        OUTCOMES["scene"]["ran, stopped by a guard with a diagnostic"] += 1
        return
    OUTCOMES["scene"]["accepted, built and stepped"] += 1


cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 5).map(str),
    st.sampled_from(["", "nan", "inf", "-inf", "1e400", "x", "0.5", "1", "0", "2", " 1 ",
                     "1,0", "\"1\""]),
)


@st.composite
def state_files(draw: st.DrawFn) -> str:
    header = draw(st.lists(st.sampled_from(list(FINAL_STATE_COLUMNS) + ["diam", "type", ""]),
                           min_size=0, max_size=14))
    if draw(st.booleans()):
        header = list(FINAL_STATE_COLUMNS)
    rows = []
    for n in range(draw(st.integers(0, 4))):
        if draw(st.booleans()):  # a well-formed row, perhaps with one bad cell
            row = [draw(_good_cell(name, n)) for name in header]
            if row and draw(st.booleans()):
                row[draw(st.integers(0, len(row) - 1))] = draw(cells)
            rows.append(",".join(row))
            continue
        width = len(header) + draw(st.sampled_from([0, 0, 0, -1, 1]))
        rows.append(",".join(draw(cells) for _ in range(max(width, 0))))
    return "\n".join([",".join(header)] + rows) + draw(st.sampled_from(["\n", "", "\n\n"]))


def _good_cell(name: str, n: int) -> st.SearchStrategy[str]:
    if name == "id":
        return st.just(str(n))
    if name == "fixed":
        return st.sampled_from(["0", "1"])
    if name == "diameter":
        return st.floats(0.5, 2.0).map(repr)
    return st.floats(-10.0, 10.0).map(repr)


FILE_FAULT = re.compile(r"state file \S+")


@FUZZ
@given(text=state_files())
def test_state_file_reader_reads_or_names_file_row_and_column(tmp_path_factory: Any,
                                                              text: str) -> None:
    path = tmp_path_factory.mktemp("state") / "state.csv"
    path.write_text(text)
    try:
        state = read_state_file(path)
    except ValueError as exc:
        message = str(exc)
        assert FILE_FAULT.match(message) and str(path) in message, message
        if any(m in message for m in ("not a finite number", "must be 0", "beyond +-2^50")):
            assert re.search(r"row \d+, column \w+", message), message
        OUTCOMES["state_file"]["refused naming the file"] += 1
        return
    assert state.count > 0
    assert all(math.isfinite(v) for v in state.positions.ravel())
    assert (state.diameters > 0).all()
    OUTCOMES["state_file"]["read"] += 1
    # The same file as a scene's [init] state_file: built, or refused naming the key.
    dimension = 3 if state.positions[:, 1].any() else 2
    try:
        scene = Scene.from_dict({"dimension": dimension, "box": {"lx": 25.0, "ly": 25.0},
                                 "init": {"state_file": str(path)}, "run": {"dt": 1e-5}})
        build_initial_state(scene)
    except SceneError as exc:
        assert KEY_NAMED.search(str(exc)), str(exc)
        OUTCOMES["state_file"]["read, scene refused (key named)"] += 1
        return
    OUTCOMES["state_file"]["read, scene built"] += 1


@FUZZ
@given(blob=st.one_of(st.binary(max_size=200), st.text(max_size=200).map(str.encode)))
def test_scene_file_of_any_bytes_is_read_or_refused(tmp_path_factory: Any, blob: bytes
                                                    ) -> None:
    path = tmp_path_factory.mktemp("scene") / "scene.toml"
    path.write_bytes(blob)
    try:
        load_scene(path)
    except SceneError as exc:
        assert "scene" in str(exc)
        OUTCOMES["scene_file"]["refused"] += 1
        return
    OUTCOMES["scene_file"]["read"] += 1  # pragma: no cover - random bytes are no scene


def teardown_module() -> None:
    report = os.environ.get("BAGNOLD_FUZZ_REPORT")
    if report:
        with Path(report).open("a") as handle:
            handle.write(json.dumps({k: dict(v) for k, v in OUTCOMES.items()}) + "\n")
