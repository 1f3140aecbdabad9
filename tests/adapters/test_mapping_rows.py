"""One test per row of every engine's mapping table (bagnold.adapters.mapping).

Each row says: our quantity -> the engine's parameter, by a formula, for a reason. Its test
writes the engine's own force term with the mapped value (transcribed from the engines'
sources: LAMMPS pair_gran_*_history.cpp, LIGGGHTS normal_model_*_stiffness.h, YADE
ViscoelasticPM.cpp / HertzMindlin.cpp) and compares it with the paper's term (Eqs 5-6, the
law's f from the registry). No engine is run. Force terms agree to rounding (rel 1e-12,
a few operations in double precision); matched restitutions to the ODE tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
from scipy.integrate import solve_ivp

from bagnold.adapters import mapping
from bagnold.scene import Scene, laws
from bagnold.scene.model import Contact

ROUNDING = 1e-12
OVERLAPS = (1e-4, 1e-3, 5e-3)  # delta/d across the chute's range (mg depth/kn to fast impacts)
SPEED = 0.3  # a normal or tangential speed for damping terms, sqrt(g d)
DISPLACEMENT = 1e-4  # a tangential displacement u_t


def variants(law: str) -> list[Scene]:
    """Scenes a row must be right for: Table I (3D, equal base), with tangential damping and
    the clamp, frictionless, and (2D) a base of diameter 2."""
    out = []
    for extra, dimension, base in (({}, 3, 1.0),
                                   ({"tau_t_over_tau_n": 0.5, "clamp_attractive": True}, 3, 1.0),
                                   # frictionless: no tangential spring, so mu = 0 too
                                   # (mu > 0 with kt = 0 is refused by the Scene)
                                   ({"kt_over_kn": 0.0, "mu": 0.0}, 3, 1.0),
                                   ({"tau_t_over_tau_n": 0.5}, 2, 2.0)):
        out.append(Scene.from_dict({
            "dimension": dimension, "box": {"lx": 8.0, "ly": 8.0},
            "contact": {"law": law, **extra}, "fill": {"count": 5},
            "bottom": {"kind": "rough-rcp" if dimension == 3 else "regular-array",
                       "diameter": base}}))
    return out


# ---- the paper's terms (Eqs 5-6) -----------------------------------------------------------
def f(contact: Contact, overlap: float, d_eff: float) -> float:
    return contact.force_law.stiffness_factor(overlap / d_eff)


def paper_damping_normal(c: Contact, overlap: float, d_eff: float) -> float:
    """kn f tau_n v_n: the damping part of Eq 5 (force per SPEED)."""
    return c.kn * f(c, overlap, d_eff) * c.tau_n * SPEED


def paper_damping_tangential(c: Contact, overlap: float, d_eff: float) -> float:
    return c.kt * f(c, overlap, d_eff) * c.tau_t * SPEED


def reduced_radius(d_eff: float) -> float:
    return d_eff / 4.0  # R_eff = R_i R_j/(R_i + R_j) = d_eff/4


def lammps_k(style: str, overlap: float, d_eff: float) -> float:
    """LAMMPS's (and LIGGGHTS's) polynomial factor: 1 (hooke) or sqrt(delta R_eff) (hertz)."""
    if style in ("gran/hooke/history", "hooke/stiffness"):
        return 1.0
    assert style in ("gran/hertz/history", "hertz/stiffness"), style
    return math.sqrt(overlap * reduced_radius(d_eff))


def pair_diameters(scales: mapping.ParticleScales, all_pairs: bool) -> list[tuple[int, float]]:
    """(LIGGGHTS type-pair index, d_eff): (1,1) mobile; (1,2) mobile-fixed."""
    pairs = [(0, scales.effective_diameter)]
    if all_pairs and scales.base_effective_diameters():
        pairs.append((1, scales.base_effective_diameters()[0]))
    return pairs


# ---- oracles, by (engine, engine parameter) ------------------------------------------------
Oracle = Callable[[dict[str, Any], Contact, mapping.ParticleScales], None]


def lammps_style(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    # the style's K(delta) has the law's shape: K/f is one constant over the overlaps
    key = "pair_style" if "pair_style" in p else "model"
    ratios = [lammps_k(p[key], x, s.effective_diameter) / f(c, x, s.effective_diameter)
              for x in OVERLAPS]
    assert ratios == pytest.approx([ratios[0]] * len(ratios), rel=ROUNDING)


def per_pair(p: dict, name: str, pair: int) -> float:
    value = p[name]
    return value[pair] if isinstance(value, list) else value


def stiffness_oracle(name: str, paper: Callable[[Contact], float], all_pairs: bool) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        style = p.get("pair_style", p.get("model"))
        for pair, d_eff in pair_diameters(s, all_pairs):
            for x in OVERLAPS:
                engine = lammps_k(style, x, d_eff) * per_pair(p, name, pair) * x
                assert engine == pytest.approx(paper(c) * f(c, x, d_eff) * x, rel=ROUNDING)
    return check


def damping_oracle(name: str, tangential: bool, per_mass: bool, all_pairs: bool) -> Oracle:
    """Engine damping force K [m_eff] gamma v (per_mass) or gamma v (absolute) = the paper's."""
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        style = p.get("pair_style", p.get("model"))
        for pair, d_eff in pair_diameters(s, all_pairs):
            for x in OVERLAPS:
                gamma = per_pair(p, name, pair)
                if per_mass:
                    engine = lammps_k(style, x, d_eff) * s.effective_mass * gamma * SPEED
                else:
                    engine = gamma * SPEED
                paper = (paper_damping_tangential if tangential else paper_damping_normal)(
                    c, x, d_eff)
                assert engine == pytest.approx(paper, rel=ROUNDING, abs=0.0)
    return check


def flag_oracle(name: str, expected: Callable[[Contact], Any]) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        assert p[name] == expected(c)
    return check


def friction_oracle(name: str, to_mu: Callable[[float], float]) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        values = p[name] if isinstance(p[name], list) else [p[name]]
        # Coulomb cap |F_t| <= mu |F_n| (Eq 6); without a tangential spring no cap is needed
        mu = c.mu if c.kt > 0 and c.mu > 0 else 0.0
        assert [to_mu(v) for v in values] == pytest.approx([mu] * len(values), rel=ROUNDING)
    return check


def yade_series(name: str, paper: Callable[[Contact], float]) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        # YADE contactParameterCalculation for two equal materials: 1/(1/a + 1/a)
        contact_value = 1.0 / (1.0 / p[name] + 1.0 / p[name]) if p[name] else 0.0
        assert contact_value == pytest.approx(paper(c), rel=ROUNDING)
    return check


def mindlin_stiffnesses(p: dict, d_eff: float) -> tuple[float, float]:
    """YADE Ip2_FrictMat_FrictMat_MindlinPhys for two equal materials: (kno, kso)."""
    young, nu = p["young"], p["poisson"]
    e_star = young * young / ((1 - nu**2) * young + (1 - nu**2) * young)
    shear = young / (2 * (1 + nu))
    r_star = d_eff / 4.0
    return (4.0 / 3.0 * e_star * math.sqrt(r_star),
            2.0 * math.sqrt(4.0 * r_star) * shear / (2.0 - nu))


def yade_mindlin_restitution(kno: float, beta_n: float, mbar: float, m: float,
                             speed: float) -> float:
    """Head-on collision with YADE's formulas: c_n = 2 beta_n sqrt(mbar kn_t),
    kn_t = 3/2 kno sqrt(delta), force clipped at zero; m the reduced mass of the motion."""

    def rhs(_t: float, y: list[float]) -> list[float]:
        delta, rate = y
        x = max(delta, 0.0)
        cn = 2.0 * beta_n * math.sqrt(mbar * 1.5 * kno * math.sqrt(x))
        return [rate, -max(kno * x**1.5 + cn * rate, 0.0) / m]

    def separated(_t: float, y: list[float]) -> float:
        return y[0]

    separated.terminal, separated.direction = True, -1
    sol = solve_ivp(rhs, (0, 1.0), [0.0, speed], method="DOP853", rtol=1e-11, atol=1e-16,
                    events=separated, first_step=1e-7)
    return -sol.y_events[0][-1][1] / speed


MATCH_AGREEMENT = 1e-7  # two DOP853 integrations at rtol 1e-11, and brentq's xtol 1e-12


def yade_law_shape(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    if p["law"] == "ViscElMat":  # F = kn delta: f = 1
        shape = [1.0] * len(OVERLAPS)
    else:  # Mindlin: F = kno delta^(3/2) = (kno sqrt(delta)) delta
        assert p["law"] == "Mindlin"
        shape = [math.sqrt(x) for x in OVERLAPS]
    ratios = [g / f(c, x, s.effective_diameter) for g, x in zip(shape, OVERLAPS)]
    assert ratios == pytest.approx([ratios[0]] * len(ratios), rel=ROUNDING)


def yade_young(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    kno, _ = mindlin_stiffnesses(p, s.effective_diameter)
    assert kno == pytest.approx(c.kn / math.sqrt(s.effective_diameter), rel=ROUNDING)


def yade_poisson(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    kno, kso = mindlin_stiffnesses(p, s.effective_diameter)
    ratio = c.kt_over_kn if c.kt_over_kn > 0 else laws.TABLE_I_KT_OVER_KN
    assert kso / kno == pytest.approx(ratio, rel=ROUNDING)


def yade_betan_mobile(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    kno, _ = mindlin_stiffnesses(p, s.effective_diameter)
    m = s.effective_mass
    e = yade_mindlin_restitution(kno, p["betan_mobile"], m, m, p["match_speed"])
    paper = laws.HERTZ.restitution(c.kn, c.tau_n, m, p["match_speed"], s.effective_diameter)
    assert e == pytest.approx(paper, abs=MATCH_AGREEMENT)


def yade_betan_fixed(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    # against a fixed body YADE's mbar is the mobile mass; the damping force (prop. to
    # beta sqrt(mbar)) must equal that of a mobile pair at the same overlap and speed
    assert p["betan_fixed"] * math.sqrt(s.frozen_partner_mass) == pytest.approx(
        p["betan_mobile"] * math.sqrt(s.effective_mass), rel=ROUNDING)


def yade_betas(name: str, mbar: Callable[[mapping.ParticleScales], float]) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        d_eff = s.effective_diameter
        delta = laws.HERTZ.collision(c.kn, c.tau_n, s.effective_mass, p["match_speed"],
                                     d_eff).max_overlap
        _, kso = mindlin_stiffnesses(p, d_eff)
        # YADE: cs = 2 beta_s sqrt(mbar ks_tangent), ks_tangent = kso sqrt(delta)
        yade = 2.0 * p[name] * math.sqrt(mbar(s) * kso * math.sqrt(delta)) * SPEED
        paper = c.kt * math.sqrt(delta / d_eff) * c.tau_t * SPEED if c.has_friction else 0.0
        assert yade == pytest.approx(paper, rel=ROUNDING, abs=0.0)
    return check


def yade_match_speed(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    # relative normal speeds in dense chute flow: the velocity fluctuations, 0.1-1 sqrt(g d)
    assert 0.1 <= p["match_speed"] <= 1.0


def yade_matched_restitution(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
    m = s.effective_mass
    assert p["matched_restitution"] == laws.HERTZ.restitution(
        c.kn, c.tau_n, m, p["match_speed"], s.effective_diameter)


# YADE's own law (hertz-mindlin-yade): its damping is YADE's at every overlap and pair,
# c = 2 beta sqrt(mbar k_tangent), against the registry's normal force (and, for the shear,
# the same form with kt, tau_t: laws.ForceLaw.incremental_shear)
def law_damping(c: Contact, tau: float, overlap: float, m_eff: float, d_eff: float) -> float:
    law = c.force_law
    return (law.normal_force(overlap, SPEED, c.kn, tau, m_eff, d_eff)
            - law.normal_force(overlap, 0.0, c.kn, tau, m_eff, d_eff))


def yade_own_betan(name: str, mbar: Callable[[mapping.ParticleScales], float]) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        d_eff = s.effective_diameter
        kno, _ = mindlin_stiffnesses(p, d_eff)
        for x in OVERLAPS:
            # YADE: cn = 2 beta_n sqrt(mbar kn_tangent), kn_tangent = 3/2 kno sqrt(delta)
            yade = 2.0 * p[name] * math.sqrt(mbar(s) * 1.5 * kno * math.sqrt(x)) * SPEED
            assert yade == pytest.approx(law_damping(c, c.tau_n, x, mbar(s), d_eff),
                                         rel=ROUNDING)
    return check


def yade_own_betas(name: str, mbar: Callable[[mapping.ParticleScales], float]) -> Oracle:
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        d_eff = s.effective_diameter
        _, kso = mindlin_stiffnesses(p, d_eff)
        for x in OVERLAPS:
            # YADE: cs = 2 beta_s sqrt(mbar ks_tangent), ks_tangent = kso sqrt(delta)
            yade = 2.0 * p[name] * math.sqrt(mbar(s) * kso * math.sqrt(x)) * SPEED
            law = (c.kt / c.kn * law_damping(c, c.tau_t, x, mbar(s), d_eff)
                   if c.has_friction else 0.0)
            assert yade == pytest.approx(law, rel=ROUNDING, abs=0.0)
    return check


def by_law(default: Oracle, **own: Oracle) -> Oracle:
    """The oracle of the scene's law: ``own`` keyed by law name (- for _), else default."""
    def check(p: dict, c: Contact, s: mapping.ParticleScales) -> None:
        own.get(c.law.replace("-", "_"), default)(p, c, s)
    return check


def mobile_mass(s: mapping.ParticleScales) -> float:
    return s.effective_mass


def frozen_mass(s: mapping.ParticleScales) -> float:
    return s.frozen_partner_mass


def kn_of(c: Contact) -> float:
    return c.kn


def kt_of(c: Contact) -> float:
    return c.kt


ORACLES: dict[tuple[str, str], Oracle] = {
    ("lammps", "pair_style"): lammps_style,
    ("lammps", "kn"): stiffness_oracle("kn", kn_of, all_pairs=False),
    ("lammps", "kt"): stiffness_oracle("kt", kt_of, all_pairs=False),
    ("lammps", "gamma_n"): damping_oracle("gamma_n", False, per_mass=True, all_pairs=False),
    ("lammps", "gamma_t"): damping_oracle("gamma_t", True, per_mass=True, all_pairs=False),
    ("lammps", "dampflag"): flag_oracle("dampflag", lambda c: int(c.kt * c.tau_t > 0)),
    ("lammps", "xmu"): friction_oracle("xmu", lambda v: v),
    ("lammps", "limit_damping"): flag_oracle("limit_damping", lambda c: c.clamp_attractive),
    ("liggghts", "model"): lammps_style,
    ("liggghts", "kn"): stiffness_oracle("kn", kn_of, all_pairs=True),
    ("liggghts", "kt"): stiffness_oracle("kt", kt_of, all_pairs=True),
    ("liggghts", "gamman_abs"): damping_oracle("gamman_abs", False, False, all_pairs=True),
    ("liggghts", "gammat_abs"): damping_oracle("gammat_abs", True, False, all_pairs=True),
    ("liggghts", "gamman"): damping_oracle("gamman", False, per_mass=True, all_pairs=True),
    ("liggghts", "gammat"): damping_oracle("gammat", True, per_mass=True, all_pairs=True),
    # LIGGGHTS reads gamman_abs (force per velocity) exactly when absolute_damping is on
    ("liggghts", "absolute_damping"): lambda p, c, s: (
        None if p["absolute_damping"] == ("gamman_abs" in p) else pytest.fail(str(p))),
    ("liggghts", "coefficientFriction"): friction_oracle("coefficientFriction", lambda v: v),
    ("liggghts", "tangential_damping"): flag_oracle("tangential_damping",
                                                    lambda c: c.kt * c.tau_t > 0),
    ("liggghts", "limitForce"): flag_oracle("limitForce", lambda c: c.clamp_attractive),
    ("yade", "law"): yade_law_shape,
    ("yade", "kn"): yade_series("kn", kn_of),
    ("yade", "ks"): yade_series("ks", kt_of),
    ("yade", "cn"): yade_series("cn", lambda c: c.kn * c.tau_n),
    ("yade", "cs"): yade_series("cs", lambda c: c.kt * c.tau_t),
    ("yade", "frictionAngle"): friction_oracle("frictionAngle", math.tan),
    ("yade", "young"): yade_young,
    ("yade", "poisson"): yade_poisson,
    ("yade", "betan_mobile"): by_law(yade_betan_mobile, hertz_mindlin_yade=yade_own_betan(
        "betan_mobile", mobile_mass)),
    ("yade", "betan_fixed"): by_law(yade_betan_fixed, hertz_mindlin_yade=yade_own_betan(
        "betan_fixed", frozen_mass)),
    ("yade", "betas_mobile"): by_law(yade_betas("betas_mobile", mobile_mass),
                                     hertz_mindlin_yade=yade_own_betas("betas_mobile",
                                                                       mobile_mass)),
    ("yade", "betas_fixed"): by_law(yade_betas("betas_fixed", frozen_mass),
                                    hertz_mindlin_yade=yade_own_betas("betas_fixed",
                                                                      frozen_mass)),
    ("yade", "match_speed"): yade_match_speed,
    ("yade", "matched_restitution"): yade_matched_restitution,
}

ROWS = [(engine, law, row) for engine, table in mapping.ENGINE_MAPPINGS.items()
        for law, rows in table.tables.items() for row in rows]


def test_every_row_has_a_test_and_every_test_a_row() -> None:
    keys = {(engine, row.theirs) for engine, _law, row in ROWS}
    assert keys == set(ORACLES), (keys ^ set(ORACLES))


def test_every_row_says_what_and_why() -> None:
    for engine, law, row in ROWS:
        assert row.ours in {"law", "kn", "kt_over_kn", "tau_n", "tau_t_over_tau_n", "mu",
                            "clamp_attractive"}, (engine, law, row)
        assert row.formula.strip() and row.reason.strip(), (engine, law, row)


@pytest.mark.parametrize(("engine", "law", "row"), ROWS,
                         ids=[f"{e}-{law}-{r.theirs}" for e, law, r in ROWS])
def test_row(engine: str, law: str, row: mapping.MappingRow) -> None:
    oracle = ORACLES[(engine, row.theirs)]
    for scene in variants(law):
        scales = mapping.particle_scales(scene)
        params = mapping.ENGINE_MAPPINGS[engine].evaluate(scene.contact, scales)
        assert params[row.theirs] == row.value(scene.contact, scales)
        oracle(params, scene.contact, scales)


def test_an_oracle_can_fail() -> None:
    """A wrong mapped value (LAMMPS gamma_n without the 1/m_eff) is caught by its oracle."""
    scene = variants(laws.LINEAR.name)[0]
    scales = mapping.particle_scales(scene)
    params = mapping.LAMMPS.evaluate(scene.contact, scales)
    params["gamma_n"] = scene.contact.kn * scene.contact.tau_n
    with pytest.raises(AssertionError):
        ORACLES[("lammps", "gamma_n")](params, scene.contact, scales)


def test_yade_own_law_oracle_can_fail() -> None:
    """For hertz-mindlin-yade one beta_n serves every pair (YADE's mbar is the law's m_eff):
    the paper-Hertz table's reduced betan_fixed, which keeps Eq 5's mass-free damping, is
    caught by the own law's oracle."""
    scene = variants(laws.HERTZ_MINDLIN_YADE.name)[0]
    scales = mapping.particle_scales(scene)
    params = mapping.YADE.evaluate(scene.contact, scales)
    params["betan_fixed"] *= math.sqrt(scales.effective_mass / scales.frozen_partner_mass)
    with pytest.raises(AssertionError):
        ORACLES[("yade", "betan_fixed")](params, scene.contact, scales)
