"""The contact-law registry: Table I defaults, closed forms against the ODE oracle, the
third built-in law (``hooke-mass-damped``, whose C++ policy reads the pair's masses)
everywhere a law is used (scene validation, closed forms, the time-step check, the engines'
mapping refusal, the reference engine), and registration of a law by a test fixture."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest

from bagnold.adapters import mapping
from bagnold.adapters.lammps import LammpsAdapter
from bagnold.adapters.liggghts import LiggghtsAdapter
from bagnold.adapters.yade import YadeAdapter
from bagnold.scene import Scene, SceneError, contact_physics, laws, stability
from bagnold.scene.laws import mass_damped_relaxation_time as mass_damped_tau
from tests.scene import fixture_laws

CORE = Path(__file__).parents[2] / "bagnold" / "reference_engine" / "core"
# The ODE oracle runs at rtol 1e-12; a closed form and the integration agree to that times
# the number of e-folds of the error over a collision (a few): 1e-10 leaves a factor 100.
ODE_AGREEMENT = 1e-10


def scene_with(contact: dict, **run: object) -> Scene:
    return Scene.from_dict({"dimension": 3, "box": {"lx": 8.0, "ly": 8.0},
                            "contact": contact, "fill": {"count": 5}, "run": dict(run)})


@pytest.fixture
def third_law() -> laws.ForceLaw:
    return laws.HOOKE_MASS_DAMPED


@pytest.fixture
def unbuilt_law():
    law = laws.register(fixture_laws.UNBUILT)
    yield law
    laws.unregister(law.name)


# ---- Table I -------------------------------------------------------------------------------
@pytest.mark.parametrize(("law", "tau_n"), [(laws.LINEAR, 8.375e-5), (laws.HERTZ, 1.25e-4)])
def test_table_one_defaults(law: laws.ForceLaw, tau_n: float) -> None:
    # Table I of the paper, written out here independently of the registry
    assert law.defaults.as_dict() == {"kn": 2e5, "kt_over_kn": 2 / 7, "tau_n": tau_n,
                                      "tau_t_over_tau_n": 0.0, "mu": 0.5}
    contact = scene_with({"law": law.name}).contact
    assert (contact.kn, contact.kt_over_kn, contact.tau_n, contact.tau_t_over_tau_n,
            contact.mu) == (2e5, 2 / 7, tau_n, 0.0, 0.5)
    assert contact.force_law is law


def test_table_one_linear_restitution_is_the_captions_092() -> None:
    e = laws.LINEAR.restitution(2e5, laws.LINEAR.defaults.tau_n, 0.5, impact_speed=1.0)
    assert abs(e - laws.TABLE_I_LINEAR_RESTITUTION) <= 0.005  # the caption gives two digits


def test_hertz_contact_time_coefficient() -> None:
    assert round(contact_physics.HERTZ_CONTACT_TIME_COEFFICIENT, 4) == 3.2181  # Johnson 11.2
    # undamped Hertz collision (tau_n = 0) from the ODE: t_c = C (m^2/(k^2 v))^(1/5)
    for speed, m_eff in ((0.5, 0.5), (3.0, 1.0)):
        ode = laws.HERTZ.integrated_collision(2e5, 0.0, m_eff, speed)
        expected = contact_physics.hertz_undamped_contact_time(2e5, m_eff, speed)
        assert ode.contact_time == pytest.approx(expected, rel=ODE_AGREEMENT)
        assert ode.restitution == pytest.approx(1.0, abs=ODE_AGREEMENT)


# ---- closed forms against the ODE oracle ---------------------------------------------------
@pytest.mark.parametrize("clamp", [False, True])
@pytest.mark.parametrize("m_eff", [0.5, 1.0, 4.0])
def test_linear_closed_form_equals_ode(clamp: bool, m_eff: float) -> None:
    tau_n = laws.LINEAR.defaults.tau_n
    exact = laws.LINEAR.collision(2e5, tau_n, m_eff, 0.7, clamp_attractive=clamp)
    ode = laws.LINEAR.integrated_collision(2e5, tau_n, m_eff, 0.7, clamp_attractive=clamp)
    assert exact.restitution == pytest.approx(ode.restitution, abs=ODE_AGREEMENT)
    assert exact.contact_time == pytest.approx(ode.contact_time, rel=ODE_AGREEMENT)
    assert exact.max_overlap == pytest.approx(ode.max_overlap, rel=ODE_AGREEMENT)


def test_clamp_raises_restitution_of_each_law() -> None:
    """Clamping removes the attractive tail of Eq 5: less dissipation for every law."""
    for law in (laws.LINEAR, laws.HERTZ):
        free = law.restitution(2e5, law.defaults.tau_n, 0.5, 0.5)
        clamped = law.restitution(2e5, law.defaults.tau_n, 0.5, 0.5, clamp_attractive=True)
        assert clamped > free


def test_hertz_restitution_depends_on_speed_linear_does_not() -> None:
    for law in (laws.LINEAR, laws.HERTZ):
        slow, fast = (law.restitution(2e5, law.defaults.tau_n, 0.5, v) for v in (0.1, 2.0))
        assert (abs(slow - fast) > 1e-3) == law.speed_dependent_restitution


# ---- the registry and the reference engine's C++ policies ----------------------------------
def test_registry_refuses_unknown_and_duplicate_names() -> None:
    with pytest.raises(laws.UnknownLawError, match=r"'hooke'.*\['linear', 'hertz'"):
        laws.get("hooke")
    with pytest.raises(ValueError, match="already registered"):
        laws.register(laws.LINEAR)
    with pytest.raises(ValueError, match="cannot be unregistered"):
        laws.unregister(laws.HERTZ.name)
    for bad in ("Hooke", "hooke mass", ""):
        with pytest.raises(ValueError, match="lower case, no spaces"):
            laws.register(dataclasses.replace(fixture_laws.UNBUILT, name=bad))
    assert fixture_laws.NAME not in laws.names()


def test_registry_and_cpp_list_the_same_laws() -> None:
    """The C++ dispatches on a law's name through its one list (``_core.force_laws``); the
    registry's paper laws are exactly that list."""
    from bagnold.reference_engine import _core

    assert tuple(_core.force_laws) == (laws.LINEAR.name, laws.HERTZ.name,
                                       laws.HOOKE_MASS_DAMPED.name)
    assert set(_core.force_laws) == set(laws.names())


@pytest.mark.parametrize("law", [laws.LINEAR, laws.HERTZ, laws.HOOKE_MASS_DAMPED])
def test_each_built_in_law_names_its_cpp_policy(law: laws.ForceLaw) -> None:
    """The registry's policy name is a struct of the core whose ``name`` string is the
    registry's name, and the engine builds a scene with it."""
    headers = "\n".join(p.read_text() for p in sorted(CORE.glob("*.hpp")))
    struct = re.search(r"struct " + law.cpp_policy + r" \{(.*?)\n\};", headers, re.S)
    assert struct is not None, f"struct {law.cpp_policy} not in {CORE}/*.hpp"
    assert f'name = "{law.name}"' in struct.group(1)
    from bagnold.reference_engine import ReferenceEngine

    engine = ReferenceEngine(scene_with({"law": law.name}))
    assert engine.scene.contact.law == law.name


# ---- the third law, and a law registered by a fixture ------------------------------------
def test_a_law_is_refused_before_registration() -> None:
    with pytest.raises(SceneError, match=r"\[contact\] law.*hooke-unbuilt.*'linear', "
                                         r"'hertz', 'hooke-mass-damped'"):
        scene_with({"law": fixture_laws.NAME})


def test_third_law_in_scene_validation(third_law: laws.ForceLaw) -> None:
    scene = scene_with({"law": third_law.name})
    assert scene.contact.force_law is third_law
    assert scene.contact.tau_n == third_law.defaults.tau_n
    with pytest.raises(SceneError, match=r"'hooke'.*'hooke-mass-damped'"):
        scene_with({"law": "hooke"})
    # round trip through TOML keeps the law
    assert Scene.from_dict(scene.to_dict()).contact.law == third_law.name


def test_third_law_closed_form_and_time_step_check(third_law: laws.ForceLaw) -> None:
    kn, tau_n = third_law.defaults.kn, third_law.defaults.tau_n
    for m_eff in (0.5, 1.0):  # a mobile pair, and a sphere on a fixed one
        exact = third_law.collision(kn, tau_n, m_eff, 0.5)
        ode = third_law.integrated_collision(kn, tau_n, m_eff, 0.5)
        assert exact.restitution == pytest.approx(ode.restitution, abs=ODE_AGREEMENT)
        assert exact.contact_time == pytest.approx(ode.contact_time, rel=ODE_AGREEMENT)
    # LIGGGHTS-style damping: the same restitution for every m_eff; the paper's law does not
    # share it (its damping kn tau_n is mass free, so heavier pairs are less damped)
    pair, wall = (third_law.restitution(kn, tau_n, m, 0.5) for m in (0.5, 1.0))
    assert wall == pytest.approx(pair, abs=ODE_AGREEMENT)
    assert laws.LINEAR.restitution(kn, tau_n, 1.0, 0.5) - pair > 1e-2
    # at m_eff = 1/2 it is the paper's linear law
    assert pair == pytest.approx(laws.LINEAR.restitution(kn, tau_n, 0.5, 0.5), abs=1e-15)
    # the time-step check uses the law's own force (bagnold.scene.stability): with Table I
    # damping its spring kn limits, omega dt <= 2/MARGIN at m_eff = 1/2 ...
    omega = math.sqrt(kn / 0.5)
    limit = stability.STABILITY_LIMITS["velocity-verlet"][0] / stability.MARGIN / omega
    scene_with({"law": third_law.name}, dt=0.99 * limit)
    with pytest.raises(SceneError, match=r"\[run\] dt.*normal stiffness"):
        scene_with({"law": third_law.name}, dt=1.01 * limit)
    # ... and at a heavy tau_n its own damping kn tau_n sqrt(2 m_eff), rate c = 2 kn tau_n at
    # m_eff = 1/2, sets velocity Verlet's c dt <= 1/MARGIN
    heavy = 5e-3
    limit = stability.STABILITY_LIMITS["velocity-verlet"][1] / (2 * kn * heavy)
    limit /= stability.MARGIN
    scene_with({"law": third_law.name, "tau_n": heavy}, dt=0.99 * limit)
    with pytest.raises(SceneError, match=r"\[run\] dt.*normal damping rate"):
        scene_with({"law": third_law.name, "tau_n": heavy}, dt=1.01 * limit)


@pytest.mark.parametrize("adapter", [LammpsAdapter, LiggghtsAdapter, YadeAdapter])
def test_third_law_is_refused_by_engines_without_a_table(third_law: laws.ForceLaw,
                                                         adapter: type) -> None:
    scene = scene_with({"law": third_law.name})
    name = adapter.name
    scales = mapping.particle_scales(scene)
    expected = (rf"\[contact\] law = '{third_law.name}': engine '{name}' cannot express it "
                rf".*\['linear', 'hertz'\]")
    with pytest.raises(mapping.UnmappedLawError, match=expected):
        mapping.ENGINE_MAPPINGS[name].rows(scene.contact)
    parameters = {"lammps": mapping.lammps_parameters, "liggghts": mapping.liggghts_parameters,
                  "yade": mapping.yade_parameters}[name]
    with pytest.raises(SceneError, match=expected):
        parameters(scene.contact, scales)
    # the study reports a SceneError from check_scene as 'unsupported'
    with pytest.raises(SceneError, match=expected):
        adapter().check_scene(scene, None)


def test_a_law_without_cpp_policy_is_refused_by_the_reference_engine(
        unbuilt_law: laws.ForceLaw) -> None:
    from bagnold.reference_engine import ReferenceEngine

    with pytest.raises(ValueError, match=unbuilt_law.name):
        ReferenceEngine(scene_with({"law": unbuilt_law.name}))


def _bounce(law: str, tau_n: float, partner_fixed: bool, dt: float) -> float:
    """Restitution of a unit sphere hitting a unit sphere head on at unit speed: a mobile
    partner (m_eff = 1/2) or a fixed one (m_eff = 1), with no gravity."""
    from bagnold.reference_engine import ReferenceEngine

    speed = 1.0
    partner = {"x": 6.0, "y": 5.0, "z": 5.0, "fixed": True} if partner_fixed else {
        "x": 6.0, "y": 5.0, "z": 5.0, "vx": -speed / 2}
    mover = {"x": 5.0, "y": 5.0, "z": 5.0, "vx": speed if partner_fixed else speed / 2}
    scene = Scene.from_dict({
        "dimension": 3, "box": {"lx": 20.0, "ly": 20.0}, "gravity": {"g": 0.0},
        "bottom": {"kind": "none"}, "particles": [mover, partner],
        "contact": {"law": law, "tau_n": tau_n, "mu": 0.0}, "run": {"dt": dt}})
    engine = ReferenceEngine(scene)
    rows = [list(engine.ids).index(k) for k in (0, 1)]
    for _ in range(100_000):
        engine.step(1)
        if engine.positions[rows[1], 0] - engine.positions[rows[0], 0] > 1.0:
            break
    v = engine.velocities
    return float(v[rows[1], 0] - v[rows[0], 0]) / speed


def test_third_law_runs_with_the_same_restitution_for_every_pair_of_masses() -> None:
    """The C++ policy reads the pair's reduced mass: a sphere on the fixed bottom bounces as
    a pair of flowing spheres does, as the closed form says; the paper's linear law (damping
    mass free) gives the heavier pair a higher restitution."""
    kn, dt = 2e5, 1e-5
    tau_n = 5e-4  # e = 0.61: the mass dependence of the linear law is far above the step error
    for m_eff, fixed in ((0.5, False), (1.0, True)):
        exact = laws.HOOKE_MASS_DAMPED.restitution(kn, tau_n, m_eff, 1.0)
        # one step's damping impulse bounds the error of the restitution: 2 gamma dt
        gamma = kn * mass_damped_tau(tau_n, m_eff) / (2 * m_eff)
        got = _bounce(laws.HOOKE_MASS_DAMPED.name, tau_n, fixed, dt)
        assert got == pytest.approx(exact, abs=2 * gamma * dt)
    pair, wall = (laws.HOOKE_MASS_DAMPED.restitution(kn, tau_n, m, 1.0) for m in (0.5, 1.0))
    assert wall == pytest.approx(pair, rel=1e-12)
    linear_pair, linear_wall = (_bounce("linear", tau_n, fixed, dt) for fixed in (False, True))
    assert linear_wall - linear_pair > 0.05


def test_unregistering_removes_the_law_everywhere() -> None:
    law = laws.register(fixture_laws.UNBUILT)
    assert law.name in laws.names()
    laws.unregister(law.name)
    assert law.name not in laws.names()
    with pytest.raises(SceneError, match=r"\[contact\] law"):
        scene_with({"law": law.name})
