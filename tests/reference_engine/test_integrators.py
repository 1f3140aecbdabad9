"""Integrators show their formal order; energy is conserved without damping and friction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bagnold.reference_engine import ReferenceEngine
from bagnold.scene import contact_physics, laws
from tests.reference_engine.helpers import order_tolerance, particle_scene, row_of

GAP = 0.99  # centre distance of the trapped sphere to each fixed neighbour: overlap 0.01
SPEED = 0.5  # small enough that both contacts stay closed (smooth dynamics)
T_END = 0.05


def trapped_sphere(dt: float, integrator: str, law: str) -> tuple[float, float]:
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "fixed": True},
         {"x": 5.0 + GAP, "y": 5.0, "z": 5.0, "vx": SPEED},
         {"x": 5.0 + 2 * GAP, "y": 5.0, "z": 5.0, "fixed": True}],
        contact={"law": law, "tau_n": 0.0, "mu": 0.0},
        run={"dt": dt, "integrator": integrator},
    )
    engine = ReferenceEngine(scene)
    engine.step(int(round(T_END / dt)))
    row = row_of(engine, 1)
    return engine.positions[row, 0] - 5.0 - GAP, engine.velocities[row, 0]


KN = laws.TABLE_I_KN


def spring_force(law: str, overlap: float) -> float:
    """Eq 5 without damping: kn f(delta) delta, f = 1 (linear) or sqrt(delta) (Hertz, d = 1)."""
    return KN * overlap * (math.sqrt(overlap) if law == laws.HERTZ.name else 1.0)


def trapped_frequency(law: str) -> float:
    """Largest angular frequency of the trapped sphere: both contacts' stiffness d F/d delta
    at the largest overlap of the orbit (amplitude SPEED/w, m = 1)."""
    def stiffness(overlap: float) -> float:
        return KN * (1.5 * math.sqrt(overlap) if law == laws.HERTZ.name else 1.0)

    w = math.sqrt(2 * stiffness(1 - GAP))
    return math.sqrt(2 * stiffness(1 - GAP + SPEED / w))


def trapped_oracle(law: str) -> float:
    def force(overlap: float) -> float:
        return spring_force(law, overlap)

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        x, v = y
        return [v, force(1 - (GAP + x)) - force(1 - (GAP - x))]

    sol = solve_ivp(rhs, (0.0, T_END), [0.0, SPEED], method="DOP853", rtol=1e-13, atol=1e-16)
    return float(sol.y[0, -1])


# Formal orders: velocity Verlet 2; the four-value Gear predictor-corrector 3 (it reaches 4 on
# these conservative problems once started with the correct da/dt).
# Richardson: the error is C h^p (1 + D h^q + ...). The motion's only time scale is 1/w, so
# D h^q ~ (w h)^q, with q = 2 for the time-symmetric velocity Verlet and q = 1 for Gear; for
# Verlet the phase error (w h)^2/24 per radian also grows over the w T radians run, a
# correction (w T/24)(w h)^2. Verlet must show 2 within that; Gear at least its formal 3.
@pytest.mark.parametrize("law", [laws.LINEAR.name, laws.HERTZ.name])
@pytest.mark.parametrize(("integrator", "formal_order"), [("velocity-verlet", 2), ("gear3", 3)])
def test_integrator_shows_its_formal_order(law: str, integrator: str, formal_order: int) -> None:
    exact = trapped_oracle(law)
    dts = (2e-4, 1e-4, 5e-5)
    errors = np.array([abs(trapped_sphere(dt, integrator, law)[0] - exact) for dt in dts])
    orders = np.log2(errors[:-1] / errors[1:])
    wh = trapped_frequency(law) * dts[0]
    if integrator == "velocity-verlet":
        relative = wh**2 * (1 + trapped_frequency(law) * T_END / 24)
        assert np.all(np.abs(orders - formal_order) <= order_tolerance(relative)), orders
    else:
        assert np.all(orders >= formal_order - order_tolerance(wh)), orders


def gas_energy_drift(dt: float, steps_time: float = 0.2) -> float:
    """Largest relative change of total energy in a frictionless, undamped dense gas."""
    rng = np.random.default_rng(7)
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(4)), -1).reshape(-1, 3)
    pos = 1.15 * grid + 0.6
    vel = rng.normal(0.0, 1.0, size=pos.shape)
    particles = [{"x": p[0], "y": p[1], "z": p[2], "vx": v[0], "vy": v[1], "vz": v[2]}
                 for p, v in zip(pos, vel)]
    scene = particle_scene(particles, box=4.6,
                           contact={"law": laws.HERTZ.name, "tau_n": 0.0, "mu": 0.0},
                           run={"dt": dt, "skin": 0.2})
    engine = ReferenceEngine(scene)
    e0 = engine.total_energy()
    worst = 0.0
    for _ in range(int(round(steps_time / dt / 50))):
        engine.step(50)
        worst = max(worst, abs(engine.total_energy() - e0))
    return worst / e0


def test_energy_conserved_without_damping_and_friction_at_second_order() -> None:
    # The fastest contact: two spheres at the largest relative speed of the gas (at most
    # twice the largest speed), Hertz peak overlap (5 m_eff v^2/(4 kn))^(2/5), where the
    # contact is stiffest: w^2 = (3/2) kn sqrt(delta)/m_eff.
    rng = np.random.default_rng(7)
    speeds = np.linalg.norm(rng.normal(0.0, 1.0, size=(64, 3)), axis=1)  # gas_energy_drift's
    m_eff = contact_physics.effective_mass(1.0, 1.0)
    overlap = (5 * m_eff * (2 * speeds.max()) ** 2 / (4 * KN)) ** 0.4
    w = math.sqrt(1.5 * KN * math.sqrt(overlap) / m_eff)
    for dt in (1e-4, 5e-5):
        # velocity Verlet is symplectic: a contact's energy error stays within (w dt)^2/4 of
        # its energy (shadow Hamiltonian), and each opening or closing (the kink at delta = 0)
        # adds at most (w dt)^2/8; contact energy is a part of the total. A first-order
        # scheme would drift by O(w dt).
        assert gas_energy_drift(dt) <= 3 / 8 * (w * dt) ** 2, dt
