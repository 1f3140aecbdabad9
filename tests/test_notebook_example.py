"""examples/notebook_profile.py, the notebook-style example, runs as CI would run it (a
script, in a fresh folder) and gives a plotted profile whose numbers are physical."""

from __future__ import annotations

import runpy
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "notebook_profile.py"


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("notebook")
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(folder)
        patch.delenv("BAGNOLD_EXAMPLE_OUT", raising=False)
        found = runpy.run_path(str(EXAMPLE), run_name="__main__")
    found["folder"] = folder
    return found


def test_the_example_writes_its_run_directory_and_figure(example: dict[str, Any]) -> None:
    folder = example["folder"]
    assert isinstance(folder, Path)
    run = folder / "runs" / "notebook_profile"
    for name in ("summary.json", "series.csv", "profiles.csv", "bulk.json"):
        assert (run / name).is_file(), name
    png = folder / "runs" / "notebook_profile.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(png)
    assert image.shape[:2] == (400, 1000)  # 10 x 4 in at 100 dpi
    assert image[..., :3].std() > 0.05  # something is drawn on it


def test_the_progress_callback_saw_the_whole_run(example: dict[str, Any]) -> None:
    records = example["records"]
    scene = example["scene"]
    assert isinstance(records, list) and records
    steps = [p.step for p in records]
    assert steps == sorted(set(steps)) and steps[-1] == scene.run.steps
    assert all(p.kinetic_energy is not None and p.kinetic_energy >= 0 for p in records)


def test_the_profile_is_a_dense_flowing_pile(example: dict[str, Any]) -> None:
    analysis = example["analysis"]
    profile = example["profile"]
    bulk = analysis.bulk
    assert bulk.region.found, bulk.region.reason
    assert 0.3 < bulk.phi.value < 0.9  # 2D disks: dense, not overlapping
    assert 0.0 < bulk.phi.error < 0.05
    inside = (profile["z"] >= bulk.region.z_low) & (profile["z"] <= bulk.region.z_high)
    phi = profile.loc[inside, "phi"].to_numpy()
    vx = profile.loc[inside, "vx"].to_numpy()
    assert np.all((phi > 0.3) & (phi < 0.9))
    assert np.all(np.isfinite(vx)) and np.all(vx > 0)  # flowing down +x
    # sheared: the flow is faster above the bulk than below it, and no faster than free fall
    # down the incline for the run's time (g sin(theta) t)
    occupied = profile[profile["phi"] > 0.3].dropna(subset=["vx"])
    assert occupied["vx"].iloc[-1] > occupied["vx"].iloc[0]
    run = example["scene"].run
    free_fall = np.sin(np.radians(22.0)) * run.steps * run.dt
    assert occupied["vx"].max() < free_fall
