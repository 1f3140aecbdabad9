"""The stability study's presets and the integrators each engine can run."""

from __future__ import annotations

from dataclasses import dataclass

from bagnold.adapters import capabilities
from bagnold.scene import integrators, laws
from bagnold.studies.stability.theory import TABLE_I_KN

STUDY = "stability"
INTEGRATORS = integrators.NAMES
# Engines that can express each integrator (LAMMPS integrates with velocity Verlet only):
# from the engine registry
ENGINE_INTEGRATORS = {name: c["integrators"] for name, c in capabilities().items()}


@dataclass(frozen=True)
class StabilityPreset:
    kns: tuple[float, ...]
    impact_speeds: tuple[float, ...]
    pile_layers: tuple[float, ...]
    bisections: int               # rounds of bisection after the bracket
    pile_steps: int               # steps of each pile probe
    settle_time: float            # time units of the pile's settling run
    long_steps: int               # steps of the elastic-box run
    long_count: int               # spheres in the elastic box
    engines: tuple[str, ...]
    laws_: tuple[str, ...] = (laws.LINEAR.name, laws.HERTZ.name)
    integrators: tuple[str, ...] = INTEGRATORS


PRESETS: dict[str, StabilityPreset] = {
    "smoke": StabilityPreset((TABLE_I_KN,), (0.5, 2.0), (2.0,), 2, 600, 10.0, 2_000, 40,
                             ("reference",)),
    "quick": StabilityPreset((2e4, 6.3e4, 2e5, 6.3e5, 2e6), (0.3, 3.0), (2.0, 8.0), 5, 4_000,
                             20.0,
                             1_000_000, 60, ("reference", "lammps")),
    "paper": StabilityPreset((2e4, 6.3e4, 2e5, 6.3e5, 2e6), (0.1, 1.0, 10.0), (2.0, 8.0, 30.0),
                             8, 20_000, 60.0, 10_000_000, 200, ("reference", "lammps")),
}
