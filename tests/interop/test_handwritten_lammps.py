"""A LAMMPS run from an input written by hand, imported, against the same run via the adapter.

The scene: the paper's 2D system (Table I, linear law) at 20°, 250 disks on a base of
diameter-2 disks, started from a flowing state (``data/chute2d-flowing-20deg.csv``, see the
README there) and run 20 time units (2 x 10^5 steps, sampled every 1000).

Run A: ``bagnold run --engine lammps`` (the adapter writes input and data file, reads the
dumps). Run B: ``lmp -in examples/lammps/in.chute-handwritten`` with the same data file (the
initial state in LAMMPS's format, from run A), whose per-atom and per-contact dumps use their
own column order, radius instead of diameter, and a mass column; ``bagnold import`` turns them
into a run directory. The two trajectories separate within a few time units (floating-point
order), so the comparison is statistical: depth profiles of phi, v_x, sigma_zz, sigma_xz and the
granular temperature, slab by slab over the occupied slabs, must agree within the 99 %
interval of their combined jackknife errors (Student t, ``n_blocks - 1`` degrees of freedom),
Bonferroni-corrected for the number of comparisons.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from bagnold.analysis import analyze_run_dir
from bagnold.analysis.profiles import DepthProfiles, SlabKernel, compute_profiles, height_range
from bagnold.interop import ImportSettings, import_dumps
from bagnold.rundir import Snapshot, read_snapshots
from bagnold.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]
INPUT = ROOT / "examples" / "lammps" / "in.chute-handwritten"
STATE = Path(__file__).parent / "data" / "chute2d-flowing-20deg.csv"
FIELDS = ("phi", "vx", "szz", "sxz", "temperature")
CONFIDENCE = 0.99
SCENE = f"""
name = "chute2d-handwritten"
dimension = 2
seed = 5
[box]
lx = 20.3
[gravity]
tilt_deg = 20.0
[contact]
law = "linear"
[init]
state_file = "{STATE}"
[run]
steps = 200000
sample_every = 1000
"""


def profile_disagreements(a: DepthProfiles, b: DepthProfiles, fields: tuple[str, ...],
                          min_phi: float = 0.3, confidence: float = CONFIDENCE
                          ) -> list[str]:
    """Slabs where a field of ``a`` and ``b`` differ by more than the ``confidence``
    interval of the difference (Bonferroni over all fields x slabs compared); [] if none."""
    occupied = (a.value("phi") > min_phi) & (b.value("phi") > min_phi)
    comparisons = len(fields) * int(np.count_nonzero(occupied))
    dof = max(min(a.n_blocks, b.n_blocks) - 1, 1)
    critical = stats.t.ppf(1.0 - (1.0 - confidence) / (2.0 * comparisons), dof)
    found = []
    for name in fields:
        diff = a.value(name) - b.value(name)
        sigma = np.hypot(a.error(name), b.error(name))
        for k in np.nonzero(occupied)[0]:
            if not abs(diff[k]) <= critical * sigma[k]:
                found.append(f"{name} at z = {a.z[k]:.2f}: {a.value(name)[k]:.4g} vs "
                             f"{b.value(name)[k]:.4g} (limit {critical * sigma[k]:.3g})")
    return found


def same_kernel_profiles(a: list[Snapshot], b: list[Snapshot]
                         ) -> tuple[DepthProfiles, DepthProfiles]:
    low, high = height_range(a + b)
    kernel = SlabKernel.uniform(low, high, 1.0)
    return compute_profiles(a, kernel=kernel), compute_profiles(b, kernel=kernel)


def test_profile_comparison_can_fail() -> None:
    rng = np.random.default_rng(3)

    def snapshots(shift: float) -> list[Snapshot]:
        out = []
        for step in range(1, 41):
            z = np.repeat(np.arange(0.5, 8.0, 1.0), 20) + rng.normal(0, 0.05, 160)
            n = z.size
            v = np.column_stack([0.3 * z + shift + rng.normal(0, 0.1, n),
                                 np.zeros(n), rng.normal(0, 0.1, n)])
            out.append(Snapshot(step, step * 0.1, 2, (20.0, 0.0), 20.0, 1.0, np.arange(n),
                                np.column_stack([rng.uniform(0, 20, n), np.zeros(n), z]), v,
                                np.zeros((n, 3)), np.ones(n), np.ones(n),
                                np.zeros(n, dtype=bool)))
        return out

    base, same, shifted = snapshots(0.0), snapshots(0.0), snapshots(0.5)
    a, b = same_kernel_profiles(base, same)
    assert profile_disagreements(a, b, ("phi", "vx")) == []
    a, c = same_kernel_profiles(base, shifted)
    assert any(item.startswith("vx") for item in profile_disagreements(a, c, ("vx",)))


@pytest.mark.engines
@pytest.mark.slow
def test_handwritten_lammps_input_imports_to_the_adapters_profiles(tmp_path: Path) -> None:
    if shutil.which("lmp") is None:
        pytest.skip("lammps is not installed ('lmp' not on PATH; CI installs it with apt-get)")
    from bagnold.adapters import get_adapter

    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SCENE)
    scene = load_scene(scene_file)
    adapter_run = tmp_path / "adapter"
    get_adapter("lammps").run_scene(scene, adapter_run)

    hand = tmp_path / "handwritten"
    hand.mkdir()
    done = subprocess.run(
        ["lmp", "-in", str(INPUT), "-var", "datafile",
         str(adapter_run / "engine_output" / "data.lammps"), "-var", "tilt", "20.0",
         "-var", "steps", "200000", "-var", "every", "1000", "-log", "none", "-nocite"],
        cwd=hand, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]

    imported = tmp_path / "imported"
    summary = import_dumps([hand / "grains.dump"], imported,
                           ImportSettings(fixed_types=(2,), scene_file=scene_file),
                           contact_dumps=[hand / "pairs.dump"])
    assert summary["contacts_recorded"] and summary["units"]["masses"].startswith("checked")
    assert summary["snapshots"] == 201  # steps 0, 1000, ..., 200000

    # the analysis accepts the imported run, with the contact stress
    result = analyze_run_dir(imported)
    bulk = json.loads((imported / "bulk.json").read_text())
    assert bulk["stress_contributions"]["contact"] is True
    assert np.nanmax(result.profiles.value("szz_contact")) > 1.0

    a = [s for s in read_snapshots(adapter_run) if s.step >= 1000]
    b = [s for s in read_snapshots(imported) if s.step >= 1000]
    assert [s.step for s in a] == [s.step for s in b]
    assert all(s.contact_count > 0 for s in b)
    profiles_a, profiles_b = same_kernel_profiles(a, b)
    assert profiles_a.n_blocks >= 4 and profiles_b.n_blocks >= 4
    assert profile_disagreements(profiles_a, profiles_b, FIELDS) == []
