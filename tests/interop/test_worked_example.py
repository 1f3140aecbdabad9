"""docs/interop.md's worked example, run as written: the hand-written LAMMPS input block is
saved as ``in.chute``, and each line of the command block is run with the exit code its
``# exit N`` comment gives (0 without one). ``bagnold`` is this checkout's
(``python -m bagnold.cli``); ``lmp`` the installed LAMMPS (CI installs it)."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.engines import require_executable

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "interop.md"


def block_after(text: str, marker: str) -> str:
    """The fenced code block that follows ``<!-- worked-example: MARKER -->``."""
    tail = text.split(f"<!-- worked-example: {marker} -->", 1)[1]
    match = re.match(r"\s*```[a-z]*\n(.*?)\n```", tail, flags=re.S)
    assert match, f"no code block after the {marker} marker in {DOC}"
    return match.group(1) + "\n"


def commands(block: str) -> list[tuple[list[str], int]]:
    out = []
    for line in block.splitlines():
        if not line.strip():
            continue
        words = shlex.split(line, comments=False)
        code = 0
        if "#" in words:
            comment = words[words.index("#"):]
            words = words[:words.index("#")]
            if comment[1:2] == ["exit"]:
                code = int(comment[2])
        out.append((words, code))
    return out


def test_the_docs_hold_the_example_blocks() -> None:
    text = DOC.read_text()
    script = block_after(text, "in.chute")
    assert "pair_style      gran/hooke/history 2000.0" in script
    lines = commands(block_after(text, "commands"))
    assert [w[0] for w, _ in lines] == ["lmp", "bagnold", "bagnold", "bagnold", "bagnold"]
    assert "--input" in lines[1][0] and "--log" in lines[1][0]
    assert lines[-1][1] == 3


@pytest.mark.engines
def test_the_worked_example_runs_as_documented(tmp_path: Path) -> None:
    require_executable("lammps")
    text = DOC.read_text()
    (tmp_path / "in.chute").write_text(block_after(text, "in.chute"))
    outputs = []
    for words, code in commands(block_after(text, "commands")):
        argv = [sys.executable, "-m", "bagnold.cli", *words[1:]] if words[0] == "bagnold" \
            else words
        done = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == code, (words, done.stdout[-3000:], done.stderr[-3000:])
        assert "Traceback" not in done.stderr
        outputs.append(done.stdout)
    summary = json.loads((tmp_path / "chute-run" / "summary.json").read_text())
    model = summary["source_model"]
    assert model["unknown"] == {}
    assert model["known"]["kn"]["value"] == 2000.0
    assert model["known"]["tilt_deg"]["value"] == 22.0
    assert summary["engine_version"].startswith("LAMMPS ")
    assert summary["units"]["masses"].startswith("checked")
    assert summary["contacts_recorded"] and summary["skipped_frames"] == []
    scene = (tmp_path / "chute-run" / "scene.toml").read_text()
    assert "kn = 2000.0" in scene and "tau_n = 0.0125" in scene
    bulk = json.loads((tmp_path / "chute-run" / "bulk.json").read_text())
    assert bulk["stress_contributions"]["contact"] is True
    assert "verdict: INTACT (not rerun)" in outputs[3]
    # the full audit reruns it on LAMMPS from its first frame, which follows the record for
    # a while and then parts (chaos); the flow accelerates, so no statistical verdict
    audit = outputs[4]
    assert "rerun by bagnold's lammps adapter from the record's first frame " \
           "(initial_state.csv, step 0) for its 20000 steps" in audit, audit
    assert "trajectory: not compared (followed the record within one unit of the last of " \
           "the dump's 6 printed significant digits" in audit
    assert "then parted: at step" in audit
    assert "the record is not steady (accelerating)" in audit
    followed = int(audit.split(" of 40 frames after the first")[0].rsplit("for ", 1)[1])
    assert followed >= 1  # the same model: not parted at once, as another model would be
    # what the docs say the audit ends with is what it printed
    documented = text.split("The full audit ends", 1)[1].split("```", 2)[1]
    assert documented.strip().endswith("verdict: INCONCLUSIVE")
    assert audit.strip().endswith("verdict: INCONCLUSIVE")
    for line in documented.splitlines():
        if line.strip().startswith(("bulk_phi", "mean_vx", "stress_ratio", "problem")):
            assert line.split(":")[0] in audit
