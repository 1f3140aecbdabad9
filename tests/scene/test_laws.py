"""The contact-law registry: Table I defaults, closed forms against the ODE oracle, the
third built-in law (``hooke-mass-damped``, whose C++ policy reads the pair's masses)
everywhere a law is used (scene validation, closed forms, the time-step check, the engines'
mapping refusal, the reference engine), and registration of a law by a test fixture."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from bagnold.adapters import mapping
from bagnold.adapters.lammps import LammpsAdapter
from bagnold.adapters.liggghts import LiggghtsAdapter
from bagnold.adapters.yade import YadeAdapter
from bagnold.scene import Scene, SceneError, SceneWarning, contact_physics, laws, stability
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
                                       laws.HOOKE_MASS_DAMPED.name,
                                       laws.HERTZ_MINDLIN_YADE.name)
    assert set(_core.force_laws) == set(laws.names())


BUILT_IN = [laws.LINEAR, laws.HERTZ, laws.HOOKE_MASS_DAMPED, laws.HERTZ_MINDLIN_YADE]


@pytest.mark.parametrize("law", BUILT_IN)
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
    # (YADE maps its own law, hertz-mindlin-yade, too)
    expected = (rf"\[contact\] law = '{third_law.name}': engine '{name}' cannot express it "
                rf".*\['linear', 'hertz'[\],]")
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


# ---- the fourth law: YADE's Hertz-Mindlin ----------------------------------------------------
MINDLIN = laws.HERTZ_MINDLIN_YADE


def test_mindlin_default_tau_n_is_the_papers_hertz_restitution_at_the_match_speed() -> None:
    """τ_n = 2.4650062617e-5 is derived again: YADE clamps the normal force, so its clamped
    head-on restitution, which depends on τ_n √(2 kn) alone, is the paper's Hertz e at
    v_n = 0.5 (Table I); the same β_n as the YADE adapter's Hertz mapping for mobile pairs."""
    from scipy.optimize import brentq

    kn = MINDLIN.defaults.kn
    target = laws.HERTZ.restitution(kn, laws.HERTZ.defaults.tau_n, 0.5,
                                    laws.MINDLIN_YADE_MATCH_SPEED)
    ratio = brentq(lambda r: mapping.mindlin_restitution(r) - target, 0.0, 20.0, xtol=1e-14)
    assert MINDLIN.defaults.tau_n == pytest.approx(ratio / math.sqrt(2 * kn), rel=1e-9)
    assert laws.MINDLIN_YADE_MATCH_SPEED == mapping.HERTZ_MATCH_SPEED
    e = MINDLIN.restitution(kn, MINDLIN.defaults.tau_n, 0.5, 0.5, clamp_attractive=True)
    assert e == pytest.approx(target, abs=1e-9)
    beta_n, _ = mapping.mindlin_yade_betas(scene_with({"law": MINDLIN.name}).contact)
    assert beta_n == pytest.approx(mapping.mindlin_damping(
        kn, laws.HERTZ.defaults.tau_n, 0.5, 1.0).beta_n_mobile, rel=1e-9)
    assert MINDLIN.incremental_shear and not any(
        law.incremental_shear for law in (laws.LINEAR, laws.HERTZ, laws.HOOKE_MASS_DAMPED))


@pytest.mark.parametrize("clamp", [False, True])
def test_mindlin_restitution_is_the_same_at_every_speed_mass_and_size(clamp: bool) -> None:
    """Its damping grows as δ^(1/4) and √m_eff: scaling the head-on ODE leaves τ_n √(2 kn)
    as the only parameter, so e does not change with the speed, the masses (a sphere on a
    fixed one) or d_eff, where the paper's Hertz e rises as the impact slows."""
    kn, tau_n = MINDLIN.defaults.kn, MINDLIN.defaults.tau_n
    reference = MINDLIN.restitution(kn, tau_n, 0.5, 0.5, clamp_attractive=clamp)
    for speed, m_eff, d_eff in ((0.1, 0.5, 1.0), (2.0, 0.5, 1.0), (0.5, 1.0, 1.0),
                                (0.5, 4.0, 4.0 / 3.0)):
        e = MINDLIN.restitution(kn, tau_n, m_eff, speed, d_eff, clamp_attractive=clamp)
        assert e == pytest.approx(reference, abs=ODE_AGREEMENT)
    paper = [laws.HERTZ.restitution(kn, laws.HERTZ.defaults.tau_n, 0.5, v) for v in (0.1, 2.0)]
    assert paper[0] - paper[1] > 1e-3
    assert not MINDLIN.speed_dependent_restitution
    # the registry's force is YADE's: F = kno δ^(3/2) + 2 β_n √(m 3/2 kno √δ) δ', kno = kn/√d
    delta, rate, m_eff, d_eff = 2e-3, 0.3, 1.0, 4.0 / 3.0
    kno = kn / math.sqrt(d_eff)
    beta_n = tau_n * math.sqrt(kn / 3.0)
    yade = kno * delta**1.5 + 2 * beta_n * math.sqrt(m_eff * 1.5 * kno * math.sqrt(delta)) * rate
    assert MINDLIN.normal_force(delta, rate, kn, tau_n, m_eff, d_eff) == pytest.approx(
        yade, rel=1e-13)


def test_mindlin_law_runs_with_the_same_restitution_for_every_pair_of_masses() -> None:
    """The C++ policy reads the pair's reduced mass (YADE's mbar, the mobile mass against a
    fixed sphere): a sphere on a fixed one and a pair of flowing spheres bounce alike, each
    as the ODE says to within the step's damping impulse (see tests/reference_engine/
    test_collisions.py for the bound)."""
    kn, dt, speed = 2e5, 1e-5, 1.0
    tau_n = 5e-4  # e = 0.64, far from 1: a mass dependence would show
    results, bounds = [], []
    for m_eff, fixed in ((0.5, False), (1.0, True)):
        exact = MINDLIN.collision(kn, tau_n, m_eff, speed)
        got = _bounce(MINDLIN.name, tau_n, fixed, dt)
        # the step straddling the separation carries a damping impulse of at most
        # kn tau_n sqrt(2 m_eff f) v dt with f <= sqrt(v dt), over m_eff; plus (dt/t_c)^2
        bound = (kn * tau_n * math.sqrt(2.0 / m_eff) * (speed * dt) ** 0.25 * dt
                 + (dt / exact.contact_time) ** 2)
        assert got == pytest.approx(exact.restitution, abs=bound)
        results.append(got)
        bounds.append(bound)
    assert results[0] == pytest.approx(results[1], abs=sum(bounds))
    # the paper's mass-free damping (its Hertz law at the same tau_n) separates them
    hertz = [_bounce(laws.HERTZ.name, tau_n, fixed, dt) for fixed in (False, True)]
    assert hertz[1] - hertz[0] > 50 * sum(bounds)


# ---- per-law formulas: the registry's, used everywhere ------------------------------------
@pytest.mark.parametrize("law", BUILT_IN, ids=lambda law: law.name)
@pytest.mark.parametrize("d_eff", [1.0, 4.0 / 3.0])
def test_elastic_energy_is_the_integral_of_the_spring(law: laws.ForceLaw, d_eff: float) -> None:
    from scipy.integrate import quad

    kn = 2e5
    for overlap in (1e-5, 1e-3, 0.05):
        work, _ = quad(lambda x: law.normal_force(x, 0.0, kn, 1e-4, 0.5, d_eff), 0.0, overlap,
                       epsabs=0.0, epsrel=1e-12)
        assert law.elastic_energy(overlap, kn, d_eff) == pytest.approx(work, rel=1e-10)
    # arrays, as the studies pass them
    overlaps = np.array([0.0, 1e-3, 2e-3])
    assert np.allclose(law.elastic_energy(overlaps, kn, d_eff),
                       [law.elastic_energy(float(x), kn, d_eff) for x in overlaps], rtol=1e-14)


@pytest.mark.parametrize("law", BUILT_IN, ids=lambda law: law.name)
def test_elastic_energy_is_the_engines_contact_energy(law: laws.ForceLaw) -> None:
    # unequal spheres (d = 1 on d = 2: d_eff = 4/3), so that a d_eff of another definition
    # (half of it, say) shows; frictionless and unmoving, so the energy is the normal spring's
    from bagnold.reference_engine import ReferenceEngine

    overlap = 0.01
    with pytest.warns(SceneWarning):
        scene = Scene.from_dict({
            "dimension": 3, "box": {"lx": 20.0, "ly": 20.0}, "gravity": {"g": 0.0},
            "contact": {"law": law.name, "mu": 0.0},
            "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "diameter": 1.0},
                          {"x": 6.5 - overlap, "y": 5.0, "z": 5.0, "diameter": 2.0}]})
    engine = ReferenceEngine(scene)
    d_eff = contact_physics.effective_diameter(1.0, 2.0)
    assert engine._core.contact_energy() == pytest.approx(
        law.elastic_energy(overlap, scene.contact.kn, d_eff), rel=1e-9)


@pytest.mark.parametrize("law", BUILT_IN, ids=lambda law: law.name)
def test_linearised_contact_and_overlap_under_load(law: laws.ForceLaw) -> None:
    kn, tau_n, d_eff, overlap = 2e5, 1e-4, 1.0, 1e-3
    spring, damping, f = law.linearised(kn, tau_n, 0.5, d_eff, overlap)
    f_expected = law.stiffness_factor(overlap / d_eff)
    assert f == f_expected
    # Eq 5, F = kn f(δ) (δ + τ δ'): dF/dδ' = kn f τ for the paper's laws (mass-damped: √(2 m);
    # YADE's Mindlin: kn τ √(2 m f))
    expected_damping = {laws.HOOKE_MASS_DAMPED.name: kn * f * mass_damped_tau(tau_n, 0.5),
                        laws.HERTZ_MINDLIN_YADE.name: kn * tau_n * math.sqrt(2 * 0.5 * f)}
    assert damping == pytest.approx(expected_damping.get(law.name, kn * f * tau_n), rel=1e-8)
    # dF/dδ: kn for f = 1, 3/2 kn f for f = sqrt(x)
    hertzian = law.stiffness_factor is math.sqrt
    assert spring == pytest.approx(1.5 * kn * f if hertzian else kn, rel=1e-8)
    load = 3.0
    delta = law.overlap_under_load(load, kn, 0.5, d_eff)
    assert law.normal_force(delta, 0.0, kn, tau_n, 0.5, d_eff) == pytest.approx(load, rel=1e-12)
    with pytest.raises(ValueError, match=r"overlap = 0: must be > 0"):
        law.linearised(kn, tau_n, 0.5, d_eff, 0)
    with pytest.raises(ValueError, match=r"load = -1.0: must be finite and > 0"):
        law.overlap_under_load(-1.0, kn)


# Comparisons of a law with a registered law's name, or with a registry constant: a branch on
# the law, which belongs in the law's entry (docs/laws.md), not beside it.
REGISTRY_MODULES = ("scene/laws.py", "scene/contact_physics.py")


def _law_branches(text: str, names: tuple[str, ...]) -> list[str]:
    quoted = "|".join(re.escape(n) for n in names)
    patterns = [
        rf"""(==|!=)\s*(['"])({quoted})\2""",             # x == "hertz"
        rf"""(['"])({quoted})\1\s*(==|!=)""",             # "hertz" == x
        rf"""\bin\s*[(\[{{][^)\]}}]*(['"])({quoted})\1""",  # x in ("linear", ...)
        rf"""\bcase\s+(['"])({quoted})\1""",               # match law: case "hertz"
        r"""\blaw\w*\s*(==|!=)\s*laws\.[A-Z_]+""",       # law == laws.HERTZ(.name)
    ]
    found = []
    for number, line in enumerate(text.splitlines(), start=1):
        code = line.split("#", 1)[0]
        if any(re.search(p, code) for p in patterns):
            found.append(f"{number}: {line.strip()}")
    return found


def test_the_law_branch_finder_finds_branches() -> None:
    names = laws.names()
    sample = ('if law == "hertz":\n'
              "    pass\n"
              "x = 1 if 'linear' != scene.contact.law else 2\n"
              'if law in ("linear", "hooke-mass-damped"):\n'
              "    pass\n"
              "elif law_name == laws.HERTZ.name:\n"
              "    pass\n"
              'rows = table[table["law"] == main_law]   # a data filter, not a law name\n'
              'law = "hertz"  # a law named, not compared\n')
    assert [hit.split(":")[0] for hit in _law_branches(sample, names)] == ["1", "3", "4", "6"]


def test_no_module_branches_on_a_law_name_outside_the_registry() -> None:
    import bagnold

    package = Path(bagnold.__file__).parent
    hits = []
    for path in sorted(package.rglob("*.py")):
        relative = path.relative_to(package).as_posix()
        if relative in REGISTRY_MODULES:
            continue
        hits += [f"bagnold/{relative}:{hit}" for hit in _law_branches(path.read_text(),
                                                                      laws.names())]
    assert not hits, ("per-law branches outside the law registry (give the law's entry a "
                      "member instead, docs/laws.md):\n" + "\n".join(hits))
