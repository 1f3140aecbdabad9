"""The paper's two systems live in one module, and the studies build their scenes from it."""

from __future__ import annotations

from pathlib import Path

import pytest

from bagnold.scene import laws, paper
from bagnold.studies.chute import chute_scenes
from bagnold.studies.tilt import PRESETS, tilt_jobs


def test_the_papers_systems_are_its_table_i_rows_bottoms_and_boxes() -> None:
    three, two = paper.system(3), paper.system(2)
    assert (three.law, three.lx, three.ly, three.count) == (laws.HERTZ.name, 18.6, 9.3, 8000)
    assert (two.law, two.lx, two.count) == (laws.LINEAR.name, 100.0, 10000)
    assert three.bottom == paper.Bottom("rough-rcp", 1.0)
    assert two.bottom == paper.Bottom("regular-array", 2.0)
    assert three.dt == two.dt == paper.PAPER_DT == 1e-4
    assert three.table_i is laws.TABLE_I_HERTZ and two.table_i is laws.TABLE_I_LINEAR
    # the paper's 3D linear runs keep "all other parameters fixed": the 3D row
    assert three.contact(laws.LINEAR.name) == {"law": laws.LINEAR.name,
                                               **laws.TABLE_I_HERTZ.as_dict()}
    assert two.box() == {"lx": 100.0} and three.box(8.3, 4.7) == {"lx": 8.3, "ly": 4.7}
    with pytest.raises(ValueError, match="dimension = 4"):
        paper.system(4)


def test_studies_build_the_papers_scenes_from_it() -> None:
    chute_two, chute_three = chute_scenes("paper")
    for scene, system in ((chute_two, paper.TWO_D), (chute_three, paper.THREE_D)):
        assert scene.box.lx == system.lx and scene.run.dt == system.dt
        assert scene.bottom.kind == system.bottom.kind
        assert scene.bottom.diameter == system.bottom.diameter
        assert scene.contact.kn == system.table_i.kn
        assert scene.contact.tau_n == system.table_i.tau_n
    preset = PRESETS["paper"]["3d-hertz"]
    assert (preset.lx, preset.ly, preset.count) == (18.6, 9.3, 8000)
    start = next(j for j in tilt_jobs("smoke", Path("x")) if j.labels["dimension"] == 2)
    assert start.scene.bottom.kind == paper.TWO_D.bottom.kind
    assert start.scene.contact.tau_n == paper.TWO_D.table_i.tau_n
