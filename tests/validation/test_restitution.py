"""Table I's restitution on the reference engine: a binary collision with the paper's
constants (2D, damped linear springs) gives e = 0.92, and with the 3D Hertz constants e
depends on the impact speed, as the caption says. Sources: tests/validation/README.md."""

from __future__ import annotations

import pytest

from bagnold.reference_engine import ReferenceEngine
from bagnold.scene import contact_physics, laws
from tests.reference_engine.helpers import particle_scene, row_of

pytestmark = pytest.mark.validate

DT = 1e-4  # the paper's time step
CAPTION_PRECISION = 0.005  # Table I gives e = 0.92: half a unit of the last digit


def engine_restitution(law: laws.ForceLaw, dimension: int, speed: float) -> float:
    """Two unit particles with the law's Table I constants meeting head on at ``speed``;
    the contact starts on the step grid, the run ends long after separation."""
    y = 5.0 if dimension == 3 else 0.0
    scene = particle_scene(
        [{"x": 5.0, "y": y, "z": 5.0, "vx": speed / 2},
         {"x": 6.0, "y": y, "z": 5.0, "vx": -speed / 2}],
        dimension=dimension, contact={"law": law.name}, run={"dt": DT},
    )
    m_eff = contact_physics.effective_mass(1.0, 1.0)  # unit disks (2D) or spheres (3D)
    t_c = law.collision(scene.contact.kn, scene.contact.tau_n, m_eff, speed).contact_time
    engine = ReferenceEngine(scene)
    engine.step(int(3 * t_c / DT))
    a, b = row_of(engine, 0), row_of(engine, 1)
    return float(engine.velocities[b, 0] - engine.velocities[a, 0]) / speed


@pytest.mark.parametrize("speed", [0.1, 1.0, 3.0])
def test_table_one_2d_linear_restitution_is_092(speed: float) -> None:
    c = laws.LINEAR.defaults
    exact = contact_physics.linear_collision(c.kn, c.tau_n, 0.5)
    e = engine_restitution(laws.LINEAR, 2, speed)
    # The engine's step error (docs/reference_engine.md): Eq 5's force jumps from
    # -kn tau_n v_n to 0 at separation, one step of it at most 2 g dt e, plus the smooth
    # integration error (w0 dt)^2/4 over half a period.
    step_error = 2 * exact.decay_rate * DT * exact.restitution + (exact.omega0 * DT) ** 2 / 4
    assert abs(e - laws.TABLE_I_LINEAR_RESTITUTION) <= CAPTION_PRECISION + step_error, e
    assert abs(e - exact.restitution) <= step_error, (e, exact.restitution)


def test_table_one_3d_hertz_restitution_depends_on_speed() -> None:
    c = laws.HERTZ.defaults
    speeds = (0.1, 0.5, 2.0)
    measured = [engine_restitution(laws.HERTZ, 3, v) for v in speeds]
    for v, e in zip(speeds, measured):
        oracle = laws.HERTZ.collision(c.kn, c.tau_n, 0.5, v)
        # tests/reference_engine/test_collisions.py: the separation step's damping impulse
        # (kn tau_n/m_eff) sqrt(v dt) dt, plus the smooth error (dt/t_c)^2
        bound = c.kn * c.tau_n / 0.5 * (v * DT) ** 0.5 * DT + (DT / oracle.contact_time) ** 2
        assert abs(e - oracle.restitution) <= bound, (v, e, oracle.restitution)
    # Hertz damping grows as sqrt(delta): faster impacts, deeper overlaps, lower e
    assert measured[0] > measured[1] > measured[2], measured
