"""Nothing from a scene, a received run directory's ``scene.toml`` or ``bagnold import``'s
options becomes code in an engine's input (issue 17, item 1).

A property-based fuzzer (hypothesis) sets one field of a small scene (every string and
numeric key of the Scene) or one ``import`` option to a hostile value: newlines and other
line breaks, ``$``-expansions, ``&`` continuations, ``shell`` / ``include`` / ``python``,
quotes, NUL, huge, tiny and non-finite numbers, values of the wrong type. Each must be either
refused with a ``SceneError`` naming the key, or give engine inputs that hold only lines the
adapter writes: the inputs are rendered by the adapters' ``prepare`` into a scratch folder,
without running an engine, and compared with a benign scene's line by line.

``BAGNOLD_FUZZ_EXAMPLES=N`` runs N examples per property (CI: the defaults below).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from bagnold.adapters.base import ENGINE_OUTPUT
from bagnold.adapters.input_text import (
    LAMMPS_COMMANDS,
    LIGGGHTS_COMMANDS,
    EngineInputError,
    lammps_comment,
    lammps_integer,
    lammps_number,
    lammps_script,
    lammps_word,
    write_input_file,
    yade_spec_text,
)
from bagnold.adapters.lammps import DATA_FILE, LammpsAdapter
from bagnold.adapters.liggghts import LiggghtsAdapter
from bagnold.adapters.yade import DRIVER, SPEC_FILE, YadeAdapter
from bagnold.interop import DumpImportError, ImportSettings, import_dumps
from bagnold.scene import ParticleState, Scene, SceneError, build_initial_state, load_scene
from bagnold.scene.generate import read_state_file
from bagnold.scene.model import NAME_PATTERN
from bagnold.scene.state_file import write_state_csv
from tests.engines import require_executable

EXAMPLES = int(os.environ.get("BAGNOLD_FUZZ_EXAMPLES", "200"))
IMPORT_EXAMPLES = int(os.environ.get("BAGNOLD_FUZZ_EXAMPLES", "200"))


def fuzz_settings(examples: int) -> settings:
    return settings(max_examples=examples, deadline=None,
                    derandomize="BAGNOLD_FUZZ_EXAMPLES" not in os.environ,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


ATTACK = "x\nshell touch FILE\n#"
# What an engine parser, a shell or a line reader would act on.
HOSTILE_STRINGS = [
    ATTACK, "x\rshell touch FILE", "x\r\nshell touch FILE", "${FILE}", "$(touch FILE)",
    "$x", "a$b", "name &", "a&", "&", "shell touch FILE", "shell", "include /etc/passwd",
    "include", "python", "python source x.py", "variable x string y", "jump SELF", "'", '"',
    '"""', "a'b", 'a"b', "#", "a # b", "\\", "a\\", "\x00", "a\x00b", "a\u2028shell touch FILE",
    "a\u2029b", "a\x0bshell", "a\x0cshell", "a\x85shell", "a\x1cb", "a\x1eb", "\t", "a\tb",
    "", " ", "a b", "-x", ".hidden", "../up", "/etc/passwd", "a/b", "a;b", "a|b", "a`b`",
    "é", "\u200b", "x" * 129, "linear\n", "hertz\nshell touch FILE", "sphere ", "none\x00",
    "inf", "nan", "1e999", "0x10",
]
HOSTILE_NUMBERS = [
    math.nan, math.inf, -math.inf, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -5e-324,
    1e-300, 0.0, -0.0, 1, 0, -1, 2, 3, 2**31 - 1, 2**31, 2**63, -2**63, 10**30, -10**30,
    True, False, 1e15, 1e-15,
]
hostile_values = st.one_of(
    st.sampled_from(HOSTILE_STRINGS),
    st.sampled_from(HOSTILE_NUMBERS),
    st.text(max_size=12),
    st.builds(lambda a, b, c: a + b + c, st.sampled_from(["x", "tilt-1", "a.b"]),
              st.sampled_from(HOSTILE_STRINGS), st.sampled_from(["", "y", "\n#"])),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-2**70, 2**70),
    st.lists(st.sampled_from(HOSTILE_STRINGS), max_size=2),
    st.none(),
)
# Values the contract accepts for some key, so that many scenes reach the input writers: the
# words of its choices, names that are odd but allowed, plausible numbers.
allowed_values = st.one_of(
    st.sampled_from(["linear", "hertz", "gear3", "velocity-verlet", "disk", "sphere", "none",
                     "rough-rcp", "regular-array", True, False, 2, 3, 1, 7, 1000, 0.25, 0.5,
                     1.0, 1.2, 2.0, 10.0, 45.0, -30.0, 1e-5, 5e-5, 2e5, 1e7]),
    st.from_regex(NAME_PATTERN, fullmatch=True),
    st.floats(min_value=1e-6, max_value=1e3),
    st.integers(min_value=0, max_value=10**6),
)

# Four explicit particles (two fixed) in 3D: small enough to render many inputs quickly.
BASE: dict[str, Any] = {
    "name": "tilt-3d-hertz-22.5", "dimension": 3, "seed": 1, "inertia": "sphere",
    "box": {"lx": 6.0, "ly": 6.0}, "gravity": {"g": 1.0, "tilt_deg": 22.5},
    "contact": {"law": "hertz", "kn": 2e5, "kt_over_kn": 2 / 7, "tau_n": 1e-5,
                "tau_t_over_tau_n": 0.5, "mu": 0.5, "clamp_attractive": False},
    "bottom": {"kind": "none", "diameter": 1.0, "thickness": 2.0},
    "particles": [
        {"x": 1.0, "y": 1.0, "z": 0.0, "fixed": True},
        {"x": 3.0, "y": 1.0, "z": 0.0, "fixed": True},
        {"x": 1.0, "y": 1.0, "z": 1.5, "vx": 0.5, "vy": 0.0, "vz": -0.1, "wx": 0.0,
         "wy": 0.1, "wz": 0.0, "diameter": 1.0},
        {"x": 3.0, "y": 1.0, "z": 1.5},
    ],
    "run": {"dt": 1e-4, "steps": 40, "integrator": "velocity-verlet", "sample_every": 20,
            "series_every": 10, "checkpoint_every": 20, "skin": 0.3, "threads": 1,
            "max_overlap": 0.1, "sort_every": 20, "allow_large_dt": False},
}
# Every key of the Scene contract (docs/scene.md), as (section, key); "particles" keys are
# those of the first explicit particle. Fill and state-file keys get a base of their own:
# with explicit particles too the contract refuses any value as a second source.
FIELDS = (
    [("", k) for k in ("name", "dimension", "seed", "inertia")]
    + [("box", k) for k in ("lx", "ly")]
    + [("gravity", k) for k in ("g", "tilt_deg")]
    + [("contact", k) for k in ("law", "kn", "kt_over_kn", "tau_n", "tau_t_over_tau_n", "mu",
                                "clamp_attractive")]
    + [("bottom", k) for k in ("kind", "diameter", "thickness", "spacing")]
    + [("fill", k) for k in ("count", "diameter", "packing_fraction")]
    + [("init", "state_file")]
    + [("particles", k) for k in ("x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz",
                                  "diameter", "fixed")]
    + [("run", k) for k in ("dt", "steps", "integrator", "sample_every", "series_every",
                            "checkpoint_every", "skin", "threads", "max_overlap", "sort_every",
                            "allow_large_dt")]
)
KEY_NAMED = re.compile(r"^scene key|^scene keys |^import settings: scene key")


def base_for(section: str) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    if section in ("fill", "init"):
        del data["particles"]
        data["fill"] = {"count": 4, "diameter": 1.0}
        if section == "init":
            del data["fill"]
            data["init"] = {"state_file": "state.csv"}
    return data


def set_field(data: dict[str, Any], section: str, key: str, value: Any) -> dict[str, Any]:
    if section == "":
        data[key] = value
    elif section == "particles":  # a mobile one: its diameter sets the mapping
        data.setdefault("particles", copy.deepcopy(BASE["particles"]))[2][key] = value
    else:
        data.setdefault(section, {})[key] = value
    return data


def fixed_state() -> ParticleState:
    """The particles every input is rendered with: the fuzz is about the scene's values."""
    return ParticleState(
        ids=np.arange(4, dtype=np.int64),
        positions=np.array([[1.0, 1.0, 0.0], [3.0, 1.0, 0.0], [1.0, 1.0, 1.5],
                            [3.0, 1.0, 1.5]]),
        velocities=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, -0.1],
                             [0.0, 0.0, 0.0]]),
        angular_velocities=np.zeros((4, 3)), diameters=np.ones(4),
        fixed=np.array([True, True, False, False]))


# ---- what an adapter writes ----------------------------------------------------------------
ENGINE_INPUTS = {"lammps": "in.lammps", "liggghts": "in.liggghts"}
COMMANDS = {"lammps": LAMMPS_COMMANDS, "liggghts": LIGGGHTS_COMMANDS}
ADAPTERS = {"lammps": LammpsAdapter(), "liggghts": LiggghtsAdapter(), "yade": YadeAdapter()}
FORBIDDEN_WORDS = {"shell", "include", "python", "variable", "label", "jump", "print", "next",
                   "inf", "-inf", "nan", "-nan"}


def render(engine: str, scene: Scene, out: Path, state: ParticleState | None = None
           ) -> dict[str, Any]:
    """The inputs ``engine``'s adapter writes for ``scene`` (no engine is run), or a
    ``SceneError`` raised by its check or its input writer."""
    adapter = ADAPTERS[engine]
    out.mkdir(parents=True, exist_ok=True)
    (out / ENGINE_OUTPUT).mkdir(exist_ok=True)
    adapter.check_scene(scene, None)
    job = adapter.prepare(scene, state or fixed_state(), out, scene.run.steps, 1, None)
    files = {"command": job.command}
    if engine == "yade":
        files["spec"] = (out / SPEC_FILE).read_text()
        files["driver"] = (out / DRIVER.name).read_text()
    else:
        files["input"] = (out / ENGINE_INPUTS[engine]).read_text()
        files["data"] = (out / DATA_FILE).read_text()
    return files


def lammps_lines(text: str) -> list[str]:
    """The lines as LAMMPS reads them (split at '\\n' only), checked to be the lines any
    other reader sees too (no '\\r', vertical tab, form feed, NEL or Unicode separator)."""
    assert text.endswith("\n")
    lines = text[:-1].split("\n")
    assert lines == text.splitlines(), "a line break other than \\n"
    return lines


def assert_adapter_lines(engine: str, text: str, reference: str) -> None:
    """Every line of an input script is one the adapter writes: as many lines as for a
    benign scene, each a comment or the same command, printable ASCII, no '$', no trailing
    '&', no triple quote, no command word that reads files or runs code."""
    lines, expected = lammps_lines(text), lammps_lines(reference)
    assert len(lines) == len(expected), (len(lines), len(expected))
    for line, benign in zip(lines, expected):
        assert re.fullmatch(r"[\x20-\x7e]*", line), line
        assert "$" not in line and not line.rstrip().endswith("&") and '"""' not in line, line
        words, benign_words = line.split(), benign.split()
        assert words[0] == benign_words[0], (line, benign)
        if words[0] == "#":
            continue
        assert words[0] in COMMANDS[engine], line
        assert not FORBIDDEN_WORDS & {w.lower() for w in words}, line
    title = re.fullmatch(r"# bagnold scene (\S+) on (LAMMPS|LIGGGHTS); the paper's constants "
                         r"mapped as in", lines[0])
    assert title and NAME_PATTERN.fullmatch(title.group(1)), lines[0]


def assert_data_lines(text: str, reference: str) -> None:
    """The data file: the benign file's line count and layout, finite numbers only."""
    lines, expected = lammps_lines(text), lammps_lines(reference)
    assert len(lines) == len(expected)
    title = re.fullmatch(r"bagnold scene (\S+): \d+ particles \(type 1 mobile, 2 fixed\)",
                         lines[0])
    assert title and NAME_PATTERN.fullmatch(title.group(1)), lines[0]
    for line, benign in zip(lines[1:], expected[1:]):
        assert re.fullmatch(r"[\x20-\x7e]*", line), line
        words, benign_words = line.split(), benign.split()
        assert len(words) == len(benign_words), (line, benign)
        for word, benign_word in zip(words, benign_words):
            if word != benign_word:  # only numbers may differ from the benign file
                assert math.isfinite(float(word)), line


def strict_json(text: str) -> Any:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in the YADE specification")

    return json.loads(text, parse_constant=refuse)


def assert_yade_data(files: dict[str, Any], reference: dict[str, Any], out: Path) -> None:
    """YADE gets the package's own driver and a command without scene text; the scene
    arrives as strict JSON with the benign keys and no string but the adapter's own."""
    assert files["driver"] == DRIVER.read_text()
    assert files["command"][1:] == ["-n", "-j1", "-x", DRIVER.name, SPEC_FILE]
    spec, benign = strict_json(files["spec"]), strict_json(reference["spec"])
    assert set(spec) == set(benign) and set(spec["particles"]) == set(benign["particles"])
    assert spec["law"] in ("ViscElMat", "Mindlin") and spec["blocked_dofs"] in ("", "yXZ")
    assert spec["output_dir"] == str((out / ENGINE_OUTPUT).resolve())


REFUSED_BY_ADAPTER = re.compile(r"^scene key |^YADE specification ")
_REFERENCES: dict[tuple[str, int], dict[str, Any]] = {}


def benign_reference(engine: str, dimension: int) -> dict[str, Any]:
    """The inputs of the benign base scene (in ``dimension``), rendered once."""
    if (engine, dimension) not in _REFERENCES:
        data = copy.deepcopy(BASE)
        if dimension == 2:
            data.update(dimension=2, box={"lx": 6.0})
        with tempfile.TemporaryDirectory(prefix="bagnold-benign-") as scratch:
            _REFERENCES[engine, dimension] = render(engine, Scene.from_dict(data),
                                                    Path(scratch))
    return _REFERENCES[engine, dimension]


def check_inputs(scene: Scene, scratch: Path, state: ParticleState | None = None) -> int:
    """Render every engine's inputs for ``scene`` and check them against the benign base
    scene's; returns how many engines accepted the scene."""
    accepted = 0
    for engine in ADAPTERS:
        try:
            files = render(engine, scene, scratch / engine, state)
        except SceneError as error:  # refused: by the engine's check or its input writer
            assert REFUSED_BY_ADAPTER.search(str(error)), str(error)
            event(f"{engine}: refused by the adapter")
            continue
        accepted += 1
        event(f"{engine}: input rendered and checked")
        reference = benign_reference(engine, scene.dimension)
        if engine == "yade":
            assert_yade_data(files, reference, scratch / engine)
            continue
        assert_adapter_lines(engine, files["input"], reference["input"])
        if state is not None:  # other particles: the benign data file of the same ones
            reference = render(engine, dataclasses.replace(scene, name="benign"),
                               scratch / f"{engine}-benign", state)
        assert_data_lines(files["data"], reference["data"])
    return accepted


# ---- the fuzzers -------------------------------------------------------------------------
def base_value(section: str, key: str) -> Any:
    data = base_for(section)
    table = data if section == "" else (data["particles"][2] if section == "particles"
                                        else data.get(section, {}))
    return table.get(key, BASE["particles"][0].get(key))


def near_base(field: tuple[str, str]) -> st.SearchStrategy[Any]:
    """Allowed-looking values for ``field``: the base value scaled, or one of the words."""
    value = base_value(*field)
    if isinstance(value, bool):
        return st.booleans()
    if isinstance(value, int | float):
        scaled = [value * k for k in (0.5, 0.9, 1.0, 1.1, 2.0, 10.0)]
        return st.sampled_from([type(value)(v) for v in scaled] + [-value, 0])
    return allowed_values


@fuzz_settings(EXAMPLES)
@given(field=st.sampled_from(FIELDS), data=st.data())
def test_no_scene_value_becomes_engine_code(field: tuple[str, str], data: st.DataObject
                                            ) -> None:
    """One key of the small scene set to a hostile (or odd but allowed) value, and up to two
    others to values near the base's, so that scenes of many shapes reach the writers."""
    value = data.draw(st.one_of(hostile_values, allowed_values, near_base(field)),
                      label=f"[{field[0]}] {field[1]}")
    others = data.draw(st.lists(st.sampled_from(FIELDS).flatmap(
        lambda other: st.tuples(st.just(other), near_base(other))), max_size=2),
        label="other keys")
    scene_data = base_for(field[0])
    for (section, key), change in [*others, (field, value)]:
        set_field(scene_data, section, key, change)
    try:
        scene = Scene.from_dict(scene_data)
    except SceneError as error:
        assert KEY_NAMED.search(str(error)), str(error)
        event("refused by the scene contract")
        return
    assert NAME_PATTERN.fullmatch(scene.name)
    state = None
    if scene.state_file is not None:  # a run reads it first, refusing a bad one
        try:
            state = build_initial_state(scene)
        except SceneError as error:
            assert KEY_NAMED.search(str(error)), str(error)
            event("refused on reading the state file")
            return
    with tempfile.TemporaryDirectory(prefix="bagnold-injection-") as scratch:
        check_inputs(scene, Path(scratch), state)


@pytest.fixture(scope="module")
def small_dump(tmp_path_factory) -> Path:
    """A LAMMPS ``dump custom`` of four particles (two fixed, type 2), two frames."""
    folder = tmp_path_factory.mktemp("dump")
    state = fixed_state()
    lines = []
    for step in (0, 100):
        lines += ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", "4",
                  "ITEM: BOX BOUNDS pp pp fm", "0.0 6.0", "0.0 6.0", "-1.0 4.0",
                  "ITEM: ATOMS id type x y z vx vy vz omegax omegay omegaz diameter"]
        for k in range(4):
            numbers = [*state.positions[k], *state.velocities[k], 0.0, 0.0, 0.0, 1.0]
            lines.append(f"{k + 1} {2 if state.fixed[k] else 1} "
                         + " ".join(repr(float(x)) for x in numbers))
    path = folder / "pile.dump"
    path.write_text("\n".join(lines) + "\n")
    return path


hostile_strings = st.one_of(st.sampled_from(HOSTILE_STRINGS), st.text(max_size=12))
hostile_floats = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308,
                                            5e-324, 0.0, -0.0, 1e15, -1.0, 89.999]),
                           st.floats(allow_nan=True, allow_infinity=True))
# what argparse hands import_dumps for each option (--tilt etc. are type=float, --name str)
IMPORT_OPTIONS: dict[str, st.SearchStrategy[Any]] = {
    "name": hostile_strings, "law": hostile_strings, "writer": hostile_strings,
    "tilt_deg": hostile_floats, "gravity": hostile_floats, "dt": hostile_floats,
    "diameter_tolerance": hostile_floats, "dimension": st.integers(-2**40, 2**40),
}


@fuzz_settings(IMPORT_EXAMPLES)
@given(option=st.sampled_from(sorted(IMPORT_OPTIONS)), data=st.data())
def test_no_import_option_becomes_engine_code(small_dump: Path, option: str,
                                              data: st.DataObject) -> None:
    """``bagnold import``'s options (--name, --tilt, --g, --dt, --law, --engine,
    --diameter-tolerance, --dimension) end up in the imported run's scene.toml, which an
    audit reruns: each is refused, or the rerun's engine inputs hold the adapter's lines."""
    value = data.draw(IMPORT_OPTIONS[option], label=option)
    options: dict[str, Any] = {"fixed_types": (2,), "tilt_deg": 22.5, "dt": 1e-4,
                               "law": "hertz", "dimension": 3, option: value}
    with tempfile.TemporaryDirectory(prefix="bagnold-import-") as scratch:
        out = Path(scratch) / "run"
        try:
            import_dumps([small_dump], out, ImportSettings(**options))
        except DumpImportError:
            event("refused by the import")
            return  # refused, with the option named
        scene = load_scene(out / "scene.toml")  # what an audit of the run directory reads
        assert NAME_PATTERN.fullmatch(scene.name)
        state = read_state_file(scene.resolve_path(scene.state_file or ""))
        check_inputs(scene, Path(scratch) / "inputs", state)


# ---- the attack of the issue, plainly -----------------------------------------------------
def test_the_shell_attack_in_a_name_is_refused_by_the_contract(tmp_path: Path) -> None:
    data = set_field(copy.deepcopy(BASE), "", "name", ATTACK)
    with pytest.raises(SceneError, match=r"scene key name = 'x\\nshell touch FILE\\n#': "
                                         r"must be 1 to 128 characters from A-Z a-z 0-9"):
        Scene.from_dict(data)
    # a received run directory's scene.toml carrying it
    text = Scene.from_dict(BASE).to_toml().replace('name = "tilt-3d-hertz-22.5"',
                                                   f"name = {json.dumps(ATTACK)}")
    (tmp_path / "scene.toml").write_text(text)
    with pytest.raises(SceneError, match="scene key name"):
        load_scene(tmp_path / "scene.toml")


@pytest.mark.parametrize("engine", ["lammps", "liggghts"])
def test_the_input_writer_refuses_a_name_that_bypassed_the_contract(engine: str,
                                                                    tmp_path: Path) -> None:
    scene = dataclasses.replace(Scene.from_dict(BASE), name=ATTACK)
    with pytest.raises(EngineInputError, match=r"scene key name = 'x\\nshell"):
        render(engine, scene, tmp_path)
    assert not (tmp_path / ENGINE_INPUTS[engine]).exists()  # refused before anything is written
    assert not (tmp_path / DATA_FILE).exists()


def test_import_name_goes_through_the_contract(small_dump: Path, tmp_path: Path) -> None:
    settings_ = ImportSettings(fixed_types=(2,), tilt_deg=22.5, dt=1e-4, law="hertz",
                               name=ATTACK)
    with pytest.raises(DumpImportError, match=r"scene key name \(--name\) = 'x\\nshell"):
        import_dumps([small_dump], tmp_path / "run", settings_)
    assert not (tmp_path / "run").exists()
    result = subprocess.run(
        [sys.executable, "-m", "bagnold.cli", "import", str(small_dump), "--fixed-types", "2",
         "--tilt", "22.5", "--dt", "1e-4", "--law", "hertz", "--name", ATTACK, "--out",
         str(tmp_path / "cli")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "scene key name (--name)" in result.stderr


@pytest.mark.parametrize("name", ["tilt-3d-hertz-22.5", "chute2d-linear-smoke",
                                  "settle-linear-kn2e+05-depth10", "tilt_3d_linear_start-20",
                                  "a", "x" * 128, "check-elastic-cloud-linear"])
def test_names_in_use_stay_valid(name: str) -> None:
    assert Scene.from_dict({**BASE, "name": name}).name == name


@pytest.mark.parametrize("path", ["state\n.csv", "a\x00b.csv", "a\rb.csv", "a\u2028b.csv",
                                  "a\x85b.csv", "a\tb.csv", ""])
def test_state_file_paths_with_line_breaks_or_nul_are_refused(path: str) -> None:
    data = base_for("init")
    data["init"]["state_file"] = path
    with pytest.raises(SceneError, match=r"scene key \[init\] state_file"):
        Scene.from_dict(data)


# ---- the per-engine writers --------------------------------------------------------------
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "1.0", None, True,
                                   np.float64("nan")])
def test_lammps_number_refuses_what_is_not_a_finite_real(value: Any) -> None:
    with pytest.raises(EngineInputError, match=r"scene key \[run\] dt = "):
        lammps_number(value, "[run] dt")


def test_lammps_writers_round_trip_and_refuse() -> None:
    assert lammps_number(1e-4, "k") == "0.0001" and float(lammps_number(0.1 + 0.2, "k")) == (
        0.1 + 0.2)
    assert lammps_integer(2**31 - 1, "k") == "2147483647"
    for bad in (2**31, -1, 1.0, True, "3"):
        with pytest.raises(EngineInputError, match=r"\[run\] steps"):
            lammps_integer(bad, "[run] steps")
    assert lammps_word("gran/hertz/history", "k") == "gran/hertz/history"
    for bad in ("gran hertz", "a\nb", "$x", "-x", "", "a&", "a#", "'a'"):
        with pytest.raises(EngineInputError):
            lammps_word(bad, "k")
    for bad in ("a\nb", "$x", "a&", "a'b", 'a"b', "a#b", "a\\b", "é", "a\x00"):
        with pytest.raises(EngineInputError, match="characters"):
            lammps_comment(bad, "name")


@pytest.mark.parametrize("line", ["shell touch FILE", "include other.in", "python x source y",
                                  "print $x", "run 10 &", "units lj\nshell touch FILE",
                                  'print """', "units\rlj", "units lj\u2028", "variable x 1"])
def test_lammps_script_refuses_lines_the_adapter_does_not_write(line: str) -> None:
    with pytest.raises(EngineInputError, match="lammps input line 2"):
        lammps_script(["units lj", line], LAMMPS_COMMANDS, "lammps")


def test_yade_spec_is_strict_json_data() -> None:
    assert strict_json(yade_spec_text({"dt": 1e-4, "law": "x\nimport os"})) == {
        "dt": 1e-4, "law": "x\nimport os"}  # a string stays a string: data, never source
    with pytest.raises(EngineInputError, match=r"spec.particles.radii\[1\] is not finite"):
        yade_spec_text({"particles": {"radii": [0.5, math.inf]}})
    driver = DRIVER.read_text()
    assert "eval(" not in driver and "exec(" not in driver and "json.load(" in driver


def test_inputs_are_not_written_through_a_symlink(tmp_path: Path) -> None:
    outside = tmp_path / "outside.txt"
    outside.write_text("keep")
    run = tmp_path / "run"
    run.mkdir()
    (run / "in.lammps").symlink_to(outside)
    with pytest.raises(EngineInputError, match="not a regular file"):
        write_input_file(run / "in.lammps", "units lj\n")
    assert outside.read_text() == "keep"


# ---- a real engine, given hostile text the contract allows -------------------------------
@pytest.mark.engines
@pytest.mark.parametrize("engine", ["lammps", "liggghts"])
def test_engine_run_with_hostile_allowed_values_runs_nothing(engine: str,
                                                             tmp_path: Path) -> None:
    """A name made of the engines' command words and a state file whose path holds
    '$(...)', '${...}', '&', ';', '#' and quotes (paths may; they are read by Python, never
    written into an input): the engine runs a few steps and no FILE appears anywhere."""
    require_executable(engine)
    state = fixed_state()
    folder = tmp_path / "in $(touch FILE) ${FILE} & 'q' \"d\" ;shell touch FILE #"
    folder.mkdir()
    state_path = folder / "state $x &.csv"
    write_state_csv(state_path, state.ids, state.positions, state.velocities,
                    state.angular_velocities, state.diameters, state.fixed)
    data = base_for("init")
    data["init"]["state_file"] = str(state_path)
    data["name"] = "shell.include-python+FILE_x"
    data["run"].update(steps=20, sample_every=10, series_every=10, checkpoint_every=10)
    scene = Scene.from_dict(data)
    out = tmp_path / "run"
    summary = ADAPTERS[engine].run_scene(scene, out)
    assert summary.completed and summary.steps == 20
    created = [p for p in tmp_path.rglob("FILE")] + [p for p in Path.cwd().glob("FILE")]
    assert not created, created
