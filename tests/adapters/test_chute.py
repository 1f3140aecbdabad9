"""A short dense chute from the same initial state on every engine.

The reference engine pours 300 spheres on a rough fixed base (random fill settled at tilt 0,
then flowing at 25 degrees for 3 time units); its final state is the ``[init] state_file``
of the comparison, so every engine starts from the same flowing configuration. Each engine
then runs 2 time units (2 x 10^4 steps, 7 x 10^6 particle-steps: seconds per engine),
sampled every 500 steps. The pile is about 7 layers deep and still slowly accelerating:
this checks that the engines reproduce the same dynamics from the same state, not the
paper's steady state.

Compared: the packing fraction phi in the slab 3 <= z < 6 (the middle of the pile, away from
the base and the dilute surface) and the mean velocity of the flowing particles, each a time
average with the error the analysis reports (:func:`bagnold.analysis.statistics.
mean_with_error`: autocorrelation-corrected, Student t with its degrees of freedom). Engine
and reference must agree within the 99 % interval of their combined error.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from bagnold.adapters import get_adapter
from bagnold.analysis.statistics import Estimate, estimates_agree, mean_with_error
from bagnold.rundir import read_series, read_snapshots
from bagnold.scene import Scene, laws
from tests.engines import require_executable

pytestmark = [pytest.mark.engines, pytest.mark.slow]

TAU_N = {law.name: law.defaults.tau_n for law in (laws.LINEAR, laws.HERTZ)}  # Table I
TILT = 25.0
BOX = {"lx": 6.3, "ly": 5.7}  # not commensurate with a lattice (see notes: crystallisation)
BULK_SLAB = (3.0, 6.0)
CONFIDENCE = 0.99




def mean_and_error(series: np.ndarray) -> tuple[float, float, float]:
    """(mean, one-sigma error, degrees of freedom) of a correlated time series."""
    estimate = mean_with_error(series)
    return estimate.value, estimate.error, estimate.dof


def agree(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[bool, float]:
    """Whether two estimates agree within the CONFIDENCE interval of their difference
    (bagnold's one rule: Welch, dof from the Welch-Satterthwaite formula); and that limit."""
    va, vb = a[1] ** 2, b[1] ** 2
    dof = (va + vb) ** 2 / (va**2 / a[2] + vb**2 / b[2]) if va + vb > 0 else math.inf
    limit = stats.t.ppf(0.5 + CONFIDENCE / 2, dof) * math.sqrt(va + vb)
    verdict = estimates_agree(Estimate(*a), Estimate(*b), CONFIDENCE)
    return bool(verdict), limit


def test_agree_can_fail():
    assert agree((1.0, 0.01, 20), (1.02, 0.01, 20))[0]
    assert not agree((1.0, 0.01, 20), (1.06, 0.01, 20))[0]


@pytest.fixture(scope="module", params=["linear", "hertz"])
def flowing_state(request, tmp_path_factory) -> tuple[str, Path]:
    """The shared initial state: poured, settled, then flowing, on the reference engine."""
    law = request.param
    root = tmp_path_factory.mktemp(f"chute-{law}")
    common = {"dimension": 3, "seed": 7, "box": BOX,
              "contact": {"law": law, "tau_n": TAU_N[law]}}
    settle = Scene.from_dict({
        **common, "name": "settle", "gravity": {"tilt_deg": 0.0},
        "bottom": {"kind": "rough-rcp", "thickness": 1.5},
        "fill": {"count": 300, "packing_fraction": 0.35},
        "run": {"dt": 1e-4, "steps": 60000, "sample_every": 60000}})
    get_adapter("reference").run_scene(settle, root / "settle")
    tilt = Scene.from_dict({
        **common, "name": "tilt", "gravity": {"tilt_deg": TILT},
        "init": {"state_file": str(root / "settle" / "final_state.csv")},
        "run": {"dt": 1e-4, "steps": 30000, "sample_every": 30000}})
    get_adapter("reference").run_scene(tilt, root / "tilt")
    return law, root / "tilt" / "final_state.csv"


def comparison_scene(law: str, state_file: Path) -> Scene:
    return Scene.from_dict({
        "name": f"chute-{law}", "dimension": 3, "box": BOX,
        "contact": {"law": law, "tau_n": TAU_N[law]}, "gravity": {"tilt_deg": TILT},
        "init": {"state_file": str(state_file)},
        "run": {"dt": 1e-4, "steps": 20000, "sample_every": 500, "series_every": 500}})


def bulk_measures(run_dir: Path) -> dict[str, tuple[float, float, float]]:
    series = read_series(run_dir)
    phi = []
    for snap in read_snapshots(run_dir):
        z = snap.positions[~snap.fixed, 2]
        d = snap.diameters[~snap.fixed]
        inside = (z >= BULK_SLAB[0]) & (z < BULK_SLAB[1])
        volume = snap.box[0] * snap.box[1] * (BULK_SLAB[1] - BULK_SLAB[0])
        phi.append(np.sum(np.pi / 6.0 * d[inside] ** 3) / volume)
    return {"phi": mean_and_error(np.array(phi)),
            "mean_vx": mean_and_error(series["mean_vx"][1:])}


@pytest.fixture(scope="module")
def reference_chute(flowing_state, tmp_path_factory):
    law, state_file = flowing_state
    out = tmp_path_factory.mktemp(f"reference-{law}")
    get_adapter("reference").run_scene(comparison_scene(law, state_file), out)
    return bulk_measures(out)


@pytest.mark.parametrize("engine", ["lammps", "liggghts", "yade"])
def test_chute_bulk_phi_and_velocity_agree(engine, flowing_state, reference_chute, tmp_path):
    require_executable(engine)
    law, state_file = flowing_state
    summary = get_adapter(engine).run_scene(comparison_scene(law, state_file), tmp_path)
    assert summary["completed"] and summary["steps"] == 20000
    measured = bulk_measures(tmp_path)
    assert 0.5 < reference_chute["phi"][0] < 0.64  # a dense pile
    assert reference_chute["mean_vx"][0] > 0.05  # flowing
    for name in ("phi", "mean_vx"):
        ok, limit = agree(measured[name], reference_chute[name])
        assert ok, (engine, law, name, measured[name], reference_chute[name], limit)
