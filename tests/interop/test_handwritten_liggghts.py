"""A LIGGGHTS run from an input written by hand (examples/liggghts/in.pile-handwritten),
imported, checked against the momentum balance.

A 3D pile of 300 spheres on a rough base is poured and settled on the reference engine at
tilt 0 (6 time units); the LIGGGHTS adapter writes that state as a LIGGGHTS data file (its
run of 0 steps). The handwritten input runs it 2 time units more and dumps with LIGGGHTS's
own default number format (%g), unsorted ids, its own column order and the whole ``compute
pair/gran/local id force`` row (id1 id2 periodic-flag fx fy fz). Imported with ``--contact-
columns "i j - fx fy fz"``, the pile at rest must satisfy Eq 10 (sigma_zz = the weight above,
slice by slice, within the analysis's 95 % intervals): an oracle independent of both engines.
The same dumps imported with the columns shifted by one must fail it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from bagnold.analysis import analyze_run_dir
from bagnold.interop import ImportSettings, import_dumps
from bagnold.scene import Scene

pytestmark = [pytest.mark.engines, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
INPUT = ROOT / "examples" / "liggghts" / "in.pile-handwritten"
POUR = {"name": "pile", "dimension": 3, "seed": 2, "box": {"lx": 6.3, "ly": 5.7},
        "contact": {"law": "linear"}, "bottom": {"kind": "rough-rcp"}, "fill": {"count": 300},
        "run": {"steps": 60000, "sample_every": 20000}}


def test_handwritten_liggghts_pile_imports_and_balances(tmp_path: Path) -> None:
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts is not installed (CI installs it with apt-get)")
    from bagnold.adapters import get_adapter
    from bagnold.reference_engine import run_scene

    run_scene(Scene.from_dict(POUR), tmp_path / "pour")
    rest = dict(POUR, bottom={"kind": "none"}, fill={"count": 0},
                init={"state_file": str(tmp_path / "pour" / "final_state.csv")})
    get_adapter("liggghts").run_scene(Scene.from_dict(rest), tmp_path / "adapter", steps=0)
    hand = tmp_path / "hand"
    hand.mkdir()
    done = subprocess.run(
        ["liggghts", "-in", str(INPUT), "-var", "datafile",
         str(tmp_path / "adapter" / "engine_output" / "data.lammps"), "-log", "none"],
        cwd=hand, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:]

    def imported(roles: str, name: str) -> dict:
        settings = ImportSettings(fixed_types=(2,), tilt_deg=0.0, dt=1e-4, law="linear",
                                  contact_columns=tuple(roles.split()), writer="liggghts")
        import_dumps([hand / "grains.dump"], tmp_path / name, settings,
                     contact_dumps=[hand / "pairs.dump"])
        analyze_run_dir(tmp_path / name)
        return json.loads((tmp_path / name / "bulk.json").read_text())

    right = imported("i j - fx fy fz", "imported")
    assert right["steady_state"]["regime"] == "stopped"  # a pile at rest
    assert right["stress_contributions"]["contact"] is True
    assert right["bulk"]["eq10"]["holds"], right["bulk"]["eq10"]
    wrong = imported("i j fx fy fz -", "shifted")  # the periodic flag read as f_x
    assert not wrong["bulk"]["eq10"]["holds"], wrong["bulk"]["eq10"]
