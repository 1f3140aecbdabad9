"""The check oracle against the closed forms it must reproduce, and its switches doing what
each deviation says (fast)."""

from __future__ import annotations

import math

import pytest

from bagnold.check import oracle
from bagnold.check.cases import CaseResult
from bagnold.scene import contact_physics as cp
from bagnold.scene import laws
from bagnold.scene.model import Contact

LINEAR = Contact(law=laws.LINEAR.name, **laws.TABLE_I_LINEAR.as_dict())
HERTZ = Contact(law=laws.HERTZ.name, **laws.TABLE_I_HERTZ.as_dict())


@pytest.mark.parametrize("fixed", [False, True])
def test_integrated_head_on_matches_the_linear_closed_form(fixed):
    m_eff = 1.0 if fixed else 0.5
    result = oracle.impact(LINEAR, oracle.PAPER, 0.5, 0.0, (0.0, 0.0, 0.0), fixed)
    closed = cp.linear_collision(LINEAR.kn, LINEAR.tau_n, m_eff)
    assert abs(result.restitution - closed.restitution) <= 10 * result.error + 1e-9
    assert abs(result.contact_time - closed.contact_time) <= 1e-6


def test_integrated_head_on_matches_the_hertz_ode_and_the_clamped_form():
    result = oracle.impact(HERTZ, oracle.PAPER, 0.5, 0.0, (0.0, 0.0, 0.0), False)
    assert abs(result.restitution - cp.hertz_collision(2e5, 1.25e-4, 0.5, 0.5).restitution) < 1e-7
    clamped = oracle.impact(LINEAR, oracle.LawSwitches(clamp_normal=True), 0.5, 0.0,
                            (0.0, 0.0, 0.0), False)
    closed = cp.clamped_linear_collision(2e5, 8.375e-5, 0.5).restitution
    assert abs(clamped.restitution - closed) < 1e-7


def test_mindlin_switch_gives_yade_speed_independent_restitution():
    ids = {"hertz-damping-exponent", "clamped-normal-force"}
    switches = oracle.switches_for(ids, HERTZ)
    slow = oracle.head_on_restitution(HERTZ, switches, 0.1, 0.5)
    fast = oracle.head_on_restitution(HERTZ, switches, 2.0, 0.5)
    paper_slow = oracle.head_on_restitution(HERTZ, oracle.PAPER, 0.1, 0.5)
    assert abs(slow - fast) < 1e-9  # YADE: e(v) flat, matched at v = 0.5
    assert abs(slow - 0.97843) < 1e-5
    assert abs(paper_slow - 0.98431) < 1e-5  # the paper's e rises as the impact slows
    integrated = oracle.impact(HERTZ, switches, 0.1, 0.0, (0.0, 0.0, 0.0), False)
    assert abs(integrated.restitution - slow) < 1e-6


def test_lever_arm_and_incremental_shear_switches_change_an_oblique_impact():
    """Each switch moves the exit state by more than three times the oracle's own error
    (the twist with a larger spin about the normal, the x axis)."""
    spin = (1.0, 0.0, 0.3)
    paper = oracle.impact(HERTZ, oracle.PAPER, 0.5, 0.2, spin, False, 0.002)
    for switch in (oracle.LawSwitches(lever_arm_radius=True),
                   oracle.LawSwitches(incremental_shear=True),
                   oracle.LawSwitches(history_twist=True)):
        other = oracle.impact(HERTZ, switch, 0.5, 0.2, spin, False, 0.002)
        gap = abs(other.surface_vector() - paper.surface_vector()).max()
        assert gap > 3 * (paper.error + other.error), switch


def test_history_projection_equals_eq4_in_the_continuum():
    """Projection without rescaling equals Eq 4's rotation term to first order: the switch
    changes the exit state by no more than the oracle's own error."""
    paper = oracle.impact(LINEAR, oracle.PAPER, 0.5, 0.2, (0.2, 0.0, 0.3), False, 0.002)
    projected = oracle.impact(LINEAR, oracle.LawSwitches(history_projection=True), 0.5, 0.2,
                              (0.2, 0.0, 0.3), False, 0.002)
    assert abs(projected.surface_vector() - paper.surface_vector()).max() <= 10 * paper.error


def test_unknown_deviation_is_refused():
    with pytest.raises(ValueError, match="not modelled"):
        oracle.switches_for({"a-new-deviation"}, LINEAR)


def test_verlet_energy_error_is_second_order():
    coarse = oracle.verlet_collision_energy_error(2e5, 0.5, 1e-4)
    fine = oracle.verlet_collision_energy_error(2e5, 0.5, 5e-5)
    assert 3.5 < coarse / fine < 4.5


def test_step_tolerance_can_fail():
    """The clamped linear law's e is further from the free law's than dt = 1e-5 allows."""
    free = cp.linear_collision(2e5, 8.375e-5, 0.5)
    clamped = cp.clamped_linear_collision(2e5, 8.375e-5, 0.5)
    tol = oracle.step_tolerance(1e-5, free.contact_time, free.restitution, 1.0)
    assert abs(clamped.restitution - free.restitution) > tol


def test_case_result_fails_above_tolerance_and_on_nan():
    ok = CaseResult("a", "e", 0.9, 0.9005, 1e-3, "basis")
    bad = CaseResult("b", "e", 0.9, 0.902, 1e-3, "basis")
    nan = CaseResult("c", "e", 0.9, math.nan, 1e-3, "basis")
    assert ok.passed and not bad.passed and not nan.passed
    assert "expected 0.9" in bad.message() and "tolerance 0.001" in bad.message()


@pytest.mark.parametrize("vn,vt", [(0.5, 0.2), (0.2, 1.0)])
def test_yade_tolerance_separates_its_law_from_the_papers(vn, vt):
    """The tolerance of YADE's Hertz oblique cases (time step + first-order incremental shear
    + oracle error) is smaller than the difference between its documented law and the
    paper's: a YADE that computed the paper's law would fail, so the case can fail."""
    ids = {"clamped-normal-force", "hertz-damping-exponent", "hertz-incremental-shear",
           "history-incremental-rotation", "coulomb-elastic-force"}
    switches = oracle.switches_for(ids, HERTZ)
    spin = (0.2, 0.0, 0.3)
    law = oracle.impact(HERTZ, switches, vn, vt, spin, False, 0.002)
    paper = oracle.impact(HERTZ, oracle.PAPER, vn, vt, spin, False, 0.002)
    t_c = oracle.contact_duration(HERTZ, vn, 0.5)
    e = oracle.head_on_restitution(HERTZ, oracle.PAPER, vn, 0.5)
    surface = math.hypot(vn, vt) + 0.5 * math.hypot(*spin)
    tol = (oracle.step_tolerance(1e-4, t_c, e, surface) + law.error
           + oracle.incremental_shear_tolerance(HERTZ, 1e-4, vn, 0.5,
                                                vt + 0.5 * math.hypot(*spin),
                                                law.sticking_time))
    assert abs(law.surface_vector() - paper.surface_vector()).max() > tol


# ---- YADE's own law, hertz-mindlin-yade --------------------------------------------------------
MINDLIN = Contact(law=laws.HERTZ_MINDLIN_YADE.name, **laws.HERTZ_MINDLIN_YADE.defaults.as_dict())
YADE_HERTZ_IDS = {"clamped-normal-force", "hertz-damping-exponent", "hertz-incremental-shear",
                  "history-incremental-rotation", "coulomb-elastic-force"}
CLAMPED = oracle.LawSwitches(clamp_normal=True)


@pytest.mark.parametrize("fixed", [False, True])
@pytest.mark.parametrize("speed", [0.1, 0.5, 2.0])
def test_mindlin_yade_head_on_is_the_registered_laws_ode(speed, fixed):
    """The oracle integrates the registered law with the pair's m_eff (1 against a fixed
    sphere): its head-on restitution is the registry's ODE, the same at every speed and for
    both pairs, clamped or not."""
    m_eff = 1.0 if fixed else 0.5
    for switches in (oracle.PAPER, CLAMPED):
        result = oracle.impact(MINDLIN, switches, speed, 0.0, (0.0, 0.0, 0.0), fixed)
        ode = oracle.head_on_restitution(MINDLIN, switches, speed, m_eff)
        # the error estimate is in velocities, e = (v2 - v1)/v_n: 2 error/v_n. The damping's
        # delta^(1/4) at the touch makes the midpoint rule order 5/4 there, so the fine
        # run's own error is 1/(2^(5/4) - 1) = 0.72 of the step-halving difference
        assert abs(result.restitution - ode) <= 2 * result.error / speed + 1e-9
        assert abs(ode - oracle.head_on_restitution(MINDLIN, switches, 0.5, 0.5)) < 1e-9


@pytest.mark.parametrize("vn,vt", [(0.5, 0.0), (0.5, 0.2), (0.2, 1.0)])
def test_mindlin_yade_is_what_the_yade_hertz_switches_describe(vn, vt):
    """Between two mobile spheres the law is the paper's Hertz with YADE's deviations
    switched on (its tau_n gives the switches' eta): the same exit state to the oracle's
    error. Against a fixed sphere it is not (YADE's own beta_n acts on the mobile mass, the
    Hertz mapping reduces it to keep Eq 5's mass-free damping)."""
    yade_hertz = oracle.switches_for(YADE_HERTZ_IDS, HERTZ)
    spin = (0.2, 0.0, 0.3) if vt else (0.0, 0.0, 0.0)
    own = oracle.impact(MINDLIN, CLAMPED, vn, vt, spin, False, 0.002)
    described = oracle.impact(HERTZ, yade_hertz, vn, vt, spin, False, 0.002)
    assert abs(own.surface_vector() - described.surface_vector()).max() <= (
        3 * (own.error + described.error) + 1e-9)
    own_fixed = oracle.impact(MINDLIN, CLAMPED, vn, vt, spin, True, 0.002)
    described_fixed = oracle.impact(HERTZ, yade_hertz, vn, vt, spin, True, 0.002)
    gap = abs(own_fixed.surface_vector() - described_fixed.surface_vector()).max()
    assert gap > 10 * (own_fixed.error + described_fixed.error)


@pytest.mark.parametrize("fixed", [False, True])
def test_mindlin_yade_shear_is_incremental_beyond_the_check_tolerance(fixed):
    """The law's shear (incremental, twist, Coulomb on the elastic part) is part of the law:
    an engine that ran Eqs 4 and 6 with the law's normal force would leave a sticking impact
    with an exit state further from the oracle than the check's tolerance allows."""
    vn, vt, spin = 0.5, 0.2, (0.2, 0.0, 0.3)
    own = oracle.impact(MINDLIN, oracle.PAPER, vn, vt, spin, fixed, 0.002)
    eta = laws.HERTZ_MINDLIN_YADE.defaults.tau_n * MINDLIN.kn * math.sqrt(2 * (1.0 if fixed
                                                                              else 0.5))
    total_shear = oracle.impact(HERTZ, oracle.LawSwitches(mindlin_eta=eta), vn, vt, spin, fixed,
                                0.002)
    m_eff = 1.0 if fixed else 0.5
    t_c = oracle.contact_duration(MINDLIN, vn, m_eff)
    e = oracle.head_on_restitution(MINDLIN, oracle.PAPER, vn, m_eff)
    surface = math.hypot(vn, vt) + 0.5 * math.hypot(*spin)
    tol = oracle.step_tolerance(1e-4, t_c, e, surface) + own.error
    # the same normal force (checked head on), a different shear law
    head_on = [oracle.impact(c, s, vn, 0.0, (0.0, 0.0, 0.0), fixed) for c, s in
               ((MINDLIN, oracle.PAPER), (HERTZ, oracle.LawSwitches(mindlin_eta=eta)))]
    # (to the two integrations' errors, velocities: 2 error/v_n in e, see above)
    assert abs(head_on[0].restitution - head_on[1].restitution) <= 2 * (
        head_on[0].error + head_on[1].error) / vn
    assert abs(own.surface_vector() - total_shear.surface_vector()).max() > 10 * tol


def test_yade_own_law_deviations_switch_no_law_term():
    """YADE running its own law lists what remains (clamp, first-order frame rotation and
    shear increment): no damping switch, no incremental-shear switch."""
    ids = {"clamped-normal-force", "leapfrog-half-step-velocities",
           "history-incremental-rotation", oracle.FIRST_ORDER_SHEAR}
    switches = oracle.switches_for(ids, MINDLIN)
    assert switches.mindlin_eta is None and not switches.incremental_shear
    assert switches.clamp_normal and not switches.coulomb_elastic
    # the twist switch adds nothing to a law that twists
    spin = (1.0, 0.0, 0.3)
    with_switches = oracle.impact(MINDLIN, switches, 0.5, 0.2, spin, False, 0.002)
    plain = oracle.impact(MINDLIN, CLAMPED, 0.5, 0.2, spin, False, 0.002)
    assert abs(with_switches.surface_vector() - plain.surface_vector()).max() <= 10 * plain.error
