"""Parameter mappings (bagnold.adapters.mapping): each engine's force law, written with the
mapped parameters, must equal the paper's Eqs 5-6; closed forms against ODE oracles.

No engine is run here. Oracles: the engines' own force formulas transcribed from their
sources (LAMMPS pair_gran_*_history.cpp, LIGGGHTS normal_model_*_stiffness.h, YADE
ViscoelasticPM.cpp / HertzMindlin.cpp), and high-accuracy ODE integrations (DOP853).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bagnold.adapters import mapping
from bagnold.scene import Scene, laws
from bagnold.scene import contact_physics as cp

KN = laws.TABLE_I_KN
TAU_LINEAR, TAU_HERTZ = laws.LINEAR.defaults.tau_n, laws.HERTZ.defaults.tau_n  # Table I


def scene_with(law: str, tau_n: float, bottom_diameter: float | None = None,
               dimension: int = 3, tau_t_over_tau_n: float = 0.0) -> Scene:
    data = {"dimension": dimension, "box": {"lx": 8.0, "ly": 8.0},
            "contact": {"law": law, "tau_n": tau_n, "tau_t_over_tau_n": tau_t_over_tau_n},
            "fill": {"count": 5}}
    if bottom_diameter is not None:
        data["bottom"] = {"kind": "rough-rcp" if dimension == 3 else "regular-array",
                          "diameter": bottom_diameter}
    return Scene.from_dict(data)


def paper_normal_force(law: str, kn: float, tau_n: float, overlap: float, v_n: float,
                       d_eff: float) -> float:
    """Eq 5: kn f(delta/d_eff) (delta - tau_n v_n)."""
    f = laws.get(law).stiffness_factor(overlap / d_eff)
    return kn * f * (overlap - tau_n * v_n)


# ---- the documented numbers of docs/adapters.md --------------------------------------------
def test_table_one_numbers():
    lin = mapping.lammps_parameters(scene_with("linear", TAU_LINEAR).contact,
                                    mapping.particle_scales(scene_with("linear", TAU_LINEAR)))
    assert lin["gamma_n"] == pytest.approx(33.5, rel=1e-12)  # kn tau_n / m_eff, m_eff = 1/2
    assert lin["kn"] == KN and lin["kt"] == pytest.approx(KN * laws.TABLE_I_KT_OVER_KN)
    her = mapping.lammps_parameters(scene_with("hertz", TAU_HERTZ).contact,
                                    mapping.particle_scales(scene_with("hertz", TAU_HERTZ)))
    assert her["gamma_n"] == pytest.approx(100.0, rel=1e-12)  # 2 x 50 for sqrt(delta R_eff)
    assert her["kn"] == pytest.approx(4e5)
    assert her["kt"] == pytest.approx(4e5 * laws.TABLE_I_KT_OVER_KN)
    yade = mapping.yade_parameters(scene_with("linear", TAU_LINEAR).contact,
                                   mapping.particle_scales(scene_with("linear", TAU_LINEAR)))
    assert yade["kn"] == pytest.approx(4e5) and yade["cn"] == pytest.approx(33.5)
    assert yade["ks"] == pytest.approx(4e5 * laws.TABLE_I_KT_OVER_KN)
    assert yade["frictionAngle"] == pytest.approx(math.atan(0.5))


# ---- LAMMPS: F = K (kn delta - m_eff gamma_n v_n), K = 1 or sqrt(delta R_eff) ---------------
@pytest.mark.parametrize("law,tau_n", [(laws.LINEAR.name, TAU_LINEAR),
                                       (laws.HERTZ.name, TAU_HERTZ)])
def test_lammps_force_equals_paper(law, tau_n):
    scene = scene_with(law, tau_n)
    scales = mapping.particle_scales(scene)
    p = mapping.lammps_parameters(scene.contact, scales)
    r_i = r_j = 0.5
    r_eff = r_i * r_j / (r_i + r_j)
    m_eff = scales.effective_mass
    for overlap, v_n in [(1e-4, -0.5), (3e-3, 0.2), (5e-4, 0.0)]:
        k = 1.0 if law == laws.LINEAR.name else math.sqrt(overlap * r_eff)  # LAMMPS's K
        lammps = k * (p["kn"] * overlap - m_eff * p["gamma_n"] * v_n)
        paper = paper_normal_force(law, scene.contact.kn, tau_n, overlap, v_n, 1.0)
        assert lammps == pytest.approx(paper, rel=1e-12)
        # tangential: K (-kt u) against kt f u (Eq 6), u = 1e-4
        paper_t = scene.contact.kt * laws.get(law).stiffness_factor(overlap) * 1e-4
        assert k * p["kt"] * 1e-4 == pytest.approx(paper_t, rel=1e-12)


def test_lammps_frozen_partner_would_double_damping():
    """Why fixed particles stay out of the integrator: with fix freeze LAMMPS sets m_eff to
    the mobile mass at base contacts; with the mapped gamma_n that doubles the damping."""
    scene = scene_with("linear", TAU_LINEAR, bottom_diameter=1.0)
    scales = mapping.particle_scales(scene)
    p = mapping.lammps_parameters(scene.contact, scales)
    frozen = scales.frozen_partner_mass * p["gamma_n"]
    assert frozen == pytest.approx(2.0 * scene.contact.kn * scene.contact.tau_n)
    assert p["base_particle_mass"] == scales.mobile_mass  # m_eff = m/2 kept at base contacts


def test_lammps_hertz_unequal_sizes_is_a_listed_deviation():
    from bagnold.adapters.lammps import LammpsAdapter

    scene = scene_with("hertz", TAU_HERTZ, bottom_diameter=2.0, dimension=2)
    ids = {d["id"] for d in LammpsAdapter().deviations(scene)}
    assert "hertz-single-size-factor" in ids
    same = scene_with("hertz", TAU_HERTZ, bottom_diameter=1.0)
    assert "hertz-single-size-factor" not in {d["id"] for d in LammpsAdapter().deviations(same)}


# ---- LIGGGHTS: per type pair ---------------------------------------------------------------
def test_liggghts_hertz_per_type_pair_is_exact_for_a_two_size_base():
    scene = scene_with("hertz", TAU_HERTZ, bottom_diameter=2.0, dimension=2)
    scales = mapping.particle_scales(scene)
    p = mapping.liggghts_parameters(scene.contact, scales)
    m_eff = scales.effective_mass
    for pair, (r_i, r_j) in ((0, (0.5, 0.5)), (1, (0.5, 1.0))):
        r_eff = r_i * r_j / (r_i + r_j)
        d_eff = 4.0 * r_eff
        overlap, v_n = 2e-3, -0.3
        poly = math.sqrt(r_eff * overlap)
        liggghts = poly * p["kn"][pair] * overlap - poly * m_eff * p["gamman"][pair] * v_n
        paper = paper_normal_force("hertz", scene.contact.kn, TAU_HERTZ, overlap, v_n, d_eff)
        assert liggghts == pytest.approx(paper, rel=1e-12)
    assert p["kn"][1] == p["kn"][2]  # (1,2) and (2,1)


def test_liggghts_linear_absolute_damping_is_kn_tau_n():
    scene = scene_with("linear", TAU_LINEAR)
    p = mapping.liggghts_parameters(scene.contact, mapping.particle_scales(scene))
    assert p["absolute_damping"] and p["gamman_abs"] == [pytest.approx(16.75)] * 4


# ---- YADE ViscEl: series combination ---------------------------------------------------------
def test_yade_series_combination_gives_the_paper_contact():
    scene = scene_with("linear", TAU_LINEAR, tau_t_over_tau_n=0.5)
    p = mapping.yade_parameters(scene.contact, mapping.particle_scales(scene))

    def series(a: float, b: float) -> float:  # YADE contactParameterCalculation
        return 1.0 / (1.0 / a + 1.0 / b)

    c = scene.contact
    assert series(p["kn"], p["kn"]) == pytest.approx(c.kn)
    assert series(p["ks"], p["ks"]) == pytest.approx(c.kt)
    assert series(p["cn"], p["cn"]) == pytest.approx(c.kn * c.tau_n)
    assert series(p["cs"], p["cs"]) == pytest.approx(c.kt * c.tau_t)


# ---- YADE Mindlin -------------------------------------------------------------------------
@pytest.mark.parametrize("ratio", [2.0 / 7.0, 0.5, 1.0, 1.5])
def test_mindlin_constants_reproduce_kn_and_kt(ratio):
    kn, d_eff = KN, 1.0
    nu = mapping.mindlin_poisson_ratio(ratio)
    young = mapping.mindlin_young_modulus(kn, nu, d_eff)
    # YADE Ip2_FrictMat_FrictMat_MindlinPhys for two equal materials:
    e_star = young * young / ((1 - nu**2) * young + (1 - nu**2) * young)
    shear = young / (2 * (1 + nu))
    r_star = d_eff / 4.0
    kno = 4.0 / 3.0 * e_star * math.sqrt(r_star)
    kso = 2.0 * math.sqrt(4.0 * r_star) * shear / (2.0 - nu)
    assert kno == pytest.approx(kn / math.sqrt(d_eff), rel=1e-12)  # paper kn sqrt(delta/d)
    assert kso == pytest.approx(ratio * kn / math.sqrt(d_eff), rel=1e-12)
    if ratio == 2.0 / 7.0:
        assert nu == pytest.approx(17.0 / 19.0)


def test_mindlin_poisson_range_is_enforced():
    with pytest.raises(ValueError, match="kt/kn"):
        mapping.mindlin_poisson_ratio(2.5)


def _yade_mindlin_collision(kn: float, beta_n: float, mbar: float, m: float,
                            speed: float) -> float:
    """Head-on collision with YADE's formulas (dimensional): c_n = 2 beta_n sqrt(mbar kn_t),
    kn_t = 3/2 kno sqrt(delta), force clipped at zero; m the reduced mass of the motion."""

    def rhs(_t, y):
        delta, rate = y
        x = max(delta, 0.0)
        kn_tangent = 1.5 * kn * math.sqrt(x)
        cn = 2.0 * beta_n * math.sqrt(mbar * kn_tangent)
        force = kn * x**1.5 + cn * rate
        return [rate, -max(force, 0.0) / m]

    def separated(_t, y):
        return y[0]

    separated.terminal, separated.direction = True, -1
    sol = solve_ivp(rhs, (0, 1.0), [0.0, speed], method="DOP853", rtol=1e-11, atol=1e-16,
                    events=separated, first_step=1e-7)
    return -sol.y_events[0][-1][1] / speed


def test_mindlin_damping_matches_the_paper_at_the_match_speed_only():
    kn, tau_n, m_eff = KN, TAU_HERTZ, 0.5
    d = mapping.mindlin_damping(kn, tau_n, m_eff, m_frozen=1.0)
    e_yade = _yade_mindlin_collision(kn, d.beta_n_mobile, m_eff, m_eff, d.match_speed)
    paper = cp.hertz_collision(kn, tau_n, m_eff, d.match_speed).restitution
    assert e_yade == pytest.approx(paper, abs=1e-7)
    # Against a fixed body YADE takes mbar = mobile mass: beta_n_fixed gives the same force
    e_fixed = _yade_mindlin_collision(kn, d.beta_n_fixed, 1.0, 1.0, d.match_speed)
    force_mobile = d.beta_n_mobile * math.sqrt(m_eff)
    assert d.beta_n_fixed * math.sqrt(1.0) == pytest.approx(force_mobile, rel=1e-12)
    assert 0.9 < e_fixed < 1.0
    # the listed deviation: YADE's e does not depend on speed, the paper's does
    fast = 4.0 * d.match_speed
    e_yade_fast = _yade_mindlin_collision(kn, d.beta_n_mobile, m_eff, m_eff, fast)
    paper_fast = cp.hertz_collision(kn, tau_n, m_eff, fast).restitution
    assert e_yade_fast == pytest.approx(e_yade, abs=1e-6)
    assert abs(paper_fast - paper) > 1e-3


# ---- the clamped linear law ----------------------------------------------------------------
@pytest.mark.parametrize("tau_n", [TAU_LINEAR, 3e-4])
def test_clamped_linear_closed_form_against_ode(tau_n):
    kn, m_eff = KN, 0.5

    def rhs(_t, y):
        delta, rate = y
        force = kn * (max(delta, 0.0) + tau_n * rate)
        return [rate, -max(force, 0.0) / m_eff]

    def separated(_t, y):
        return y[0]

    separated.terminal, separated.direction = True, -1
    sol = solve_ivp(rhs, (0, 0.1), [0.0, 1.0], method="DOP853", rtol=1e-12, atol=1e-16,
                    events=separated, first_step=1e-8, max_step=1e-5)
    clamped = cp.clamped_linear_collision(kn, tau_n, m_eff)
    assert clamped.restitution == pytest.approx(-sol.y_events[0][-1][1], abs=1e-8)
    assert clamped.contact_time == pytest.approx(sol.t_events[0][-1], abs=1e-8)
    free = cp.linear_collision(kn, tau_n, m_eff)
    assert clamped.restitution > free.restitution  # no attraction: less dissipation


# ---- particle scales ----------------------------------------------------------------------
def test_particle_scales_reads_sizes_without_building_the_packing():
    scene = scene_with("linear", TAU_LINEAR, bottom_diameter=2.0, dimension=2)
    s = mapping.particle_scales(scene)
    assert s.mobile_diameters == (1.0,) and s.fixed_diameters == (2.0,)
    assert s.mobile_mass == 1.0 and s.effective_mass == 0.5 and s.frozen_partner_mass == 1.0
    assert s.base_effective_diameters() == (pytest.approx(4.0 / 3.0),)
    assert not s.uniform_sizes


def test_derivations_name_their_numbers():
    scene = scene_with("hertz", TAU_HERTZ)
    scales = mapping.particle_scales(scene)
    for params in (mapping.lammps_parameters(scene.contact, scales),
                   mapping.liggghts_parameters(scene.contact, scales),
                   mapping.yade_parameters(scene.contact, scales)):
        assert isinstance(params["derivation"], str) and len(params["derivation"]) > 100
    text = mapping.lammps_parameters(scene.contact, scales)["derivation"]
    assert "gamma_n = kn tau_n / m_eff" in text and "= 100\n" in text and "= 400000\n" in text


def test_hertz_scale():
    assert mapping.hertz_scale(1.0) == 2.0
    assert np.isclose(mapping.hertz_scale(4.0 / 3.0), 1.5)
