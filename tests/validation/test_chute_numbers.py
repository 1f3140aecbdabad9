"""The paper's force balance (Eqs 10-11) and Fig 1's flat packing fraction on reduced-size
3D Hertz piles with Table I's constants, on the reference engine. Sources and sizes:
tests/validation/README.md.

* A settled static pile, tilted to 15 degrees (below the angle of repose): at rest, every
  layer carries the weight above it, sigma_zz = weight (Eq 10), and the down-slope part of
  it, sigma_xz = -tan(theta) sigma_zz (Eq 11), slice by slice within the analysis's own
  jackknife errors; a tilt wrong by half a degree is rejected at that precision.
* A short flowing chute at 24 degrees, from a loose fill: Eq 10 needs no vertical
  acceleration only, so it holds while the flow is still developing (Eq 11 does not: the
  down-slope balance includes the layers' acceleration until the flow is steady). Fig 1: below
  a dilatant surface layer a few diameters thick, phi is constant in depth within the paper's
  precision (0.01), and no denser than phi_max(3D) = 0.60(1) (Eq 9).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bagnold.analysis import FlowRegime, analyze_run_dir, check_eq11
from bagnold.reference_engine import ReferenceEngine, run_scene
from bagnold.scene import ParticleState, Scene, laws

pytestmark = pytest.mark.validate

BOX = {"lx": 6.2, "ly": 5.3}  # not commensurate with a lattice (no crystallisation)
PHI_PRECISION = 0.01  # the paper quotes phi_max = 0.81(1), 0.60(1)
PHI_MAX_3D = 0.60  # Eq 9


def hertz_scene(name: str, count: int, tilt: float, steps: int, sample_every: int) -> Scene:
    return Scene.from_dict({
        "name": name, "dimension": 3, "seed": 11, "box": BOX,
        "gravity": {"tilt_deg": tilt}, "contact": {"law": laws.HERTZ.name},  # Table I
        "bottom": {"kind": "rough-rcp"}, "fill": {"count": count},
        "run": {"dt": 1e-4, "steps": steps, "sample_every": sample_every},
    })


@pytest.fixture(scope="module")
def static_pile(tmp_path_factory: pytest.TempPathFactory):
    """400 spheres (~12 layers) land and settle untilted for 30 t_0, then rest at 15 degrees
    for 6 t_0 (the analysis uses the last half)."""
    scene = hertz_scene("validation-static-pile", 400, 0.0, 60_000, 1000)
    engine = ReferenceEngine(scene)
    engine.step(300_000)
    state = ParticleState(
        ids=np.array(engine.ids), positions=np.array(engine.positions),
        velocities=np.array(engine.velocities),
        angular_velocities=np.array(engine.angular_velocities),
        diameters=np.array(engine.diameters), fixed=np.array(engine.fixed))
    out = tmp_path_factory.mktemp("static-pile")
    summary = run_scene(scene.with_tilt(15.0), out, threads=1, state=state)
    assert summary["completed"], summary.get("failure")
    return analyze_run_dir(out, write=False)


@pytest.fixture(scope="module")
def flowing_chute(tmp_path_factory: pytest.TempPathFactory):
    """800 spheres (~22 layers) poured at 24 degrees, 26 t_0."""
    out = tmp_path_factory.mktemp("flowing-chute")
    summary = run_scene(hertz_scene("validation-flowing-chute", 800, 24.0, 260_000, 2000),
                        out, threads=1)
    assert summary["completed"], summary.get("failure")
    return analyze_run_dir(out, write=False)


def test_eq10_and_eq11_in_a_static_pile(static_pile) -> None:
    assert static_pile.steady_state.regime is FlowRegime.STOPPED, static_pile.steady_state
    pile_height = static_pile.bulk.region.surface_z - static_pile.bulk.region.bottom_z
    for check in (static_pile.bulk.eq10, static_pile.bulk.eq11):
        assert check.holds, f"{check.equation}: {check.reason}"
        # every slice between the bed and the surface is tested
        assert check.n_slices >= int(pile_height), (check.n_slices, pile_height)
    wrong = dataclasses.replace(static_pile.profiles, tilt_deg=15.5)
    assert not check_eq11(wrong).holds


def test_eq10_in_a_short_flowing_chute(flowing_chute) -> None:
    assert flowing_chute.steady_state.regime is not FlowRegime.STOPPED
    eq10 = flowing_chute.bulk.eq10
    assert eq10.holds, eq10.reason
    pile_height = flowing_chute.bulk.region.surface_z - flowing_chute.bulk.region.bottom_z
    assert eq10.n_slices >= int(pile_height), (eq10.n_slices, pile_height)


def test_fig1_flat_phi_in_the_bulk(flowing_chute) -> None:
    region = flowing_chute.bulk.region
    # phi constant within the paper's precision plus its 95% interval over at least three
    # layers (analysis.find_bulk_region), below a dilatant surface layer thinner than it
    assert region.found, region.reason
    surface_layer = region.surface_z - region.z_high
    bulk = region.z_high - region.z_low
    assert 0 < surface_layer < bulk, (surface_layer, bulk)
    # the flowing bulk is no denser than Eq 9's phi_max (the pile's tilt is above theta_r)
    phi = flowing_chute.bulk.phi
    assert phi.value < PHI_MAX_3D + PHI_PRECISION, phi

