"""``[run] precision = "mixed"``: the float batch kernel against the double one.

Two-body collisions are compared within a bound derived from float's epsilon and the
contact's stiffness; a short pile run statistically, as ensembles of realisations with an
equivalence margin; and the kernel's bits are fixed for a build choice and a thread count.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from bagnold.analysis.statistics import Ensemble, Equivalence, equivalence_test
from bagnold.reference_engine import ReferenceEngine, _core
from bagnold.scene import ParticleState, Scene, laws
from bagnold.scene.model import SceneError
from tests.reference_engine.chutes import _settled_state, chute_scene
from tests.reference_engine.test_collisions import TABLE_I_2D, TABLE_I_3D, head_on

FLOAT_EPSILON = float(np.finfo(np.float32).eps)  # 2^-23


def float_position_bound(law: str, contact: dict, speed: float) -> float:
    """How far the float kernel's restitution may lie from the double kernel's.

    The kernel rounds r12 (|r12| ~ d) to float and forms |r12| in float, so each step's
    overlap carries an error of at most ~2 eps d (eps = 2^-23, rounding of r12 and of its
    length; the subtraction from (d1 + d2)/2 is exact near contact). Through the tangent
    stiffness k' = dF/d(delta) at the peak overlap that is a force error k' 2 eps d per step,
    and, adding up with one sign over the whole contact (the worst case), a change of the
    rebound velocity t_c k' 2 eps d / m_eff: relative to the impact speed, the bound below.
    The float rounding of the force itself (a few eps relative, per step) adds 4 eps e.
    Velocities rounded to float change the damping by eps relative: of the same order.
    """
    m_eff = 0.5
    kn, tau_n = contact["kn"], contact["tau_n"]
    force_law = laws.get(law)
    collision = force_law.collision(kn, tau_n, m_eff, speed)
    peak = collision.max_overlap
    h = 1e-6 * peak
    tangent = (force_law.normal_force(peak + h, 0.0, kn, tau_n, m_eff, 1.0)
               - force_law.normal_force(peak - h, 0.0, kn, tau_n, m_eff, 1.0)) / (2 * h)
    return (collision.contact_time * tangent * 2 * FLOAT_EPSILON / (m_eff * speed)
            + 4 * FLOAT_EPSILON * collision.restitution)


@pytest.mark.parametrize("speed", [0.1, 0.5, 2.0])
@pytest.mark.parametrize("law, contact", [(laws.LINEAR.name, TABLE_I_2D),
                                          (laws.HERTZ.name, TABLE_I_3D)])
def test_head_on_restitution_of_the_float_kernel_is_within_floats_bound(
        law: str, contact: dict, speed: float) -> None:
    dt = 1e-4
    e_double, t_double = head_on(contact, speed, dt)
    e_mixed, t_mixed = head_on(contact, speed, dt, precision="mixed")
    bound = float_position_bound(law, contact, speed)
    assert abs(e_mixed - e_double) <= bound, (e_mixed, e_double, bound)
    assert bound < 0.01  # and the bound itself says float is enough for a restitution
    # the contact lasts the same number of steps to within the interpolation of one step
    assert abs(t_mixed - t_double) <= dt


def test_oblique_frictional_impact_keeps_its_spin_to_float_precision() -> None:
    """Eq 4's rotation and increment, Eq 6 and the Coulomb cut, in float: an oblique impact
    (sliding, then sticking) leaves the same spin and tangential rebound within the float
    rounding of u_t and F_t over the contact's steps."""
    out = {}
    for precision in ("double", "mixed"):
        scene = Scene.from_dict({
            "name": "oblique", "dimension": 3, "seed": 1, "box": {"lx": 20.0, "ly": 20.0},
            "gravity": {"g": 0.0, "tilt_deg": 0.0},
            "contact": {**TABLE_I_3D, "tau_t_over_tau_n": 1.0},
            "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": 0.25, "vz": 0.2},
                          {"x": 6.0, "y": 5.0, "z": 5.0, "vx": -0.25, "vz": -0.2}],
            "run": {"dt": 1e-4, "precision": precision},
        })
        engine = ReferenceEngine(scene)
        engine.step(800)
        assert engine.contact_count == 0  # the contact is over
        out[precision] = (np.array(engine.velocities), np.array(engine.angular_velocities))
    v_d, w_d = out["double"]
    v_m, w_m = out["mixed"]
    assert np.abs(w_d).max() > 0.05  # friction spun them up
    # ~200 contact steps, each rounding F (|F| <~ 10) to float: ~200 * 10 * eps * dt / m
    # in v, and that over a lever of d/2 with I = m d^2/10 in w: bounds far below the spins
    steps = 200
    dv = steps * 10.0 * 4 * FLOAT_EPSILON * 1e-4 / (math.pi / 6)
    assert np.abs(v_m - v_d).max() <= dv + 1e-6 * np.abs(v_d).max()
    assert np.abs(w_m - w_d).max() <= 5 * dv / 0.5 + 1e-5 * np.abs(w_d).max()


def _pile_means(precision: str, seed: int, steps: int = 12000, every: int = 400
                ) -> tuple[float, float]:
    """Mean v_x and kinetic energy per grain over a short run of the settled 3D Hertz test
    pile, from a realisation of its state (velocities perturbed by 1e-6 with ``seed``)."""
    state = _settled_state(3, laws.HERTZ.name, 24.0, 60000)
    rng = np.random.default_rng(seed)
    moving = ~state.fixed
    velocities = state.velocities.copy()
    velocities[moving] += 1e-6 * rng.standard_normal(velocities[moving].shape)
    perturbed = ParticleState(ids=state.ids, positions=state.positions, velocities=velocities,
                              angular_velocities=state.angular_velocities,
                              diameters=state.diameters, fixed=state.fixed)
    scene = chute_scene(3, laws.HERTZ.name, 24.0, precision=precision)
    engine = ReferenceEngine(scene, state=perturbed)
    vx, ke = [], []
    for _ in range(steps // every):
        engine.step(every)
        v = np.array(engine.velocities)[~np.array(engine.fixed)]
        vx.append(v[:, 0].mean())
        ke.append(0.5 * (v**2).sum(axis=1).mean())
    return float(np.mean(vx)), float(np.mean(ke))


def test_short_pile_run_of_the_float_kernel_is_equivalent_to_double() -> None:
    """Ensembles of 3 realisations each: the mixed kernel's mean v_x and kinetic energy
    are equivalent to double's within 2 % (the tilt study's v_x precision, a few per cent),
    by two one-sided tests on the realisations' spread."""
    double = [_pile_means("double", seed) for seed in (1, 2, 3)]
    mixed = [_pile_means("mixed", seed) for seed in (1, 2, 3)]
    for k, name in enumerate(("mean v_x", "kinetic energy")):
        a = Ensemble.of([m[k] for m in double])
        b = Ensemble.of([m[k] for m in mixed])
        verdict = equivalence_test(a, b, 0.02 * abs(a.mean), quantity=name)
        assert verdict.outcome is Equivalence.EQUIVALENT, verdict.text


def _pile_bits(threads: int) -> np.ndarray:
    state = _settled_state(3, laws.HERTZ.name, 24.0, 60000)
    scene = chute_scene(3, laws.HERTZ.name, 24.0, precision="mixed")
    engine = ReferenceEngine(scene, state=state, threads=threads)
    engine.step(300)
    return np.concatenate([np.array(engine.positions).ravel(),
                           np.array(engine.velocities).ravel(),
                           np.array(engine.angular_velocities).ravel()])


def test_mixed_bits_are_fixed_for_a_thread_count() -> None:
    for threads in (1, 2):
        first, second = _pile_bits(threads), _pile_bits(threads)
        assert np.array_equal(first.view(np.uint64), second.view(np.uint64)), threads


def test_avx2_and_portable_builds_give_the_same_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    if _core.mixed_kernel_build() != "avx2":
        pytest.skip("this processor runs the portable build only: nothing to compare")
    avx2 = _pile_bits(1)
    monkeypatch.setenv("BAGNOLD_MIXED_KERNEL", "portable")
    assert _core.mixed_kernel_build() == "portable"
    portable = _pile_bits(1)
    assert np.array_equal(avx2.view(np.uint64), portable.view(np.uint64))
    assert os.environ["BAGNOLD_MIXED_KERNEL"] == "portable"


def test_mixed_differs_from_double_but_only_in_float_digits() -> None:
    """The option does something: after 300 steps the two kernels' positions differ, by
    far less than a grain's displacement over those steps."""
    state = _settled_state(3, laws.HERTZ.name, 24.0, 60000)
    out = {}
    for precision in ("double", "mixed"):
        engine = ReferenceEngine(chute_scene(3, laws.HERTZ.name, 24.0, precision=precision),
                                 state=state)
        engine.step(300)
        out[precision] = np.array(engine.positions)
    difference = np.abs(out["mixed"] - out["double"]).max()
    assert 0.0 < difference < 1e-4


def test_precision_is_refused_by_name_where_no_float_kernel_exists() -> None:
    with_kernel = {n for n in laws.names() if laws.get(n).mixed_kernel}
    assert with_kernel == {laws.LINEAR.name, laws.HERTZ.name}
    for name in laws.names():
        base = {"name": "x", "dimension": 3, "box": {"lx": 6.0, "ly": 6.0},
                "fill": {"count": 4}, "contact": {"law": name},
                "run": {"precision": "mixed"}}
        if name in with_kernel:
            Scene.from_dict(base)
        else:
            with pytest.raises(SceneError, match=r"\[run\] precision = 'mixed'.*" + name):
                Scene.from_dict(base)
        # the C++ core's own guard agrees with the registry, law by law
        settings = _core.EngineSettings()
        settings.precision = "mixed"
        if name in with_kernel:
            _core.Engine(settings, name)
        else:
            with pytest.raises(ValueError, match="precision = 'mixed'"):
                _core.Engine(settings, name)
    with pytest.raises(SceneError, match="must be one of"):
        Scene.from_dict({"name": "x", "dimension": 3, "box": {"lx": 6.0, "ly": 6.0},
                         "fill": {"count": 4}, "run": {"precision": "single"}})


def test_default_precision_leaves_scene_text_and_hash_unchanged() -> None:
    """Scenes written before the option keep their keys (job keys, run directories)."""
    scene = chute_scene(3, laws.HERTZ.name, 24.0)
    assert "precision" not in scene.to_dict()["run"]
    mixed = chute_scene(3, laws.HERTZ.name, 24.0, precision="mixed")
    assert mixed.to_dict()["run"]["precision"] == "mixed"
    assert Scene.from_dict(mixed.to_dict()).run.precision == "mixed"
    assert mixed.hash() != scene.hash()
