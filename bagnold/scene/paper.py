"""The paper's two systems, in one place (Ertas et al. 2000, Table I and "Simulation
details"): which Table I row, which bottom, the box and fill of the paper's runs, and its time
step. Every study and the check suite build their scenes from here, so "the paper's system"
means one thing.

* 3D: spheres, damped Hertzian normal force (Table I, Hertz row), a fixed bottom cut from a
  random close packing of identical spheres (``rough-rcp``, diameter 1), L_x = 18.6 d,
  L_y = 9.3 d, 8 000 particles (about 40 layers near theta_r).
* 2D: disks, damped linear springs (Table I, linear row), a regular array of disks of
  diameter 2 d as the bottom ("no slip at the bottom, unlike ... a regular array of particles
  of diameter d"), L_x = 100 d, 10 000 particles (about 100 layers).
* dt = 1e-4 sqrt(d/g) for both ("a time step 1e-4").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from bagnold.scene import laws

PAPER_DT = 1e-4
# The paper's two laws (Eqs 5-6 with f = 1 and f = sqrt(delta/d)), which take Table I's rows
PAPER_LAWS = (laws.LINEAR.name, laws.HERTZ.name)


@dataclass(frozen=True)
class Bottom:
    kind: str
    diameter: float

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "diameter": self.diameter}


@dataclass(frozen=True)
class PaperSystem:
    """One of the paper's systems: its law and Table I row, bottom and the paper's box."""

    dimension: int
    law: str
    table_i: laws.ContactDefaults
    bottom: Bottom
    lx: float
    ly: float          # 0 in 2D
    count: int         # the paper's particle count
    dt: float = PAPER_DT

    def contact(self, law: str | None = None) -> dict[str, Any]:
        """The ``[contact]`` table of ``law`` (default the system's) in this system.

        One of the paper's laws gets this system's Table I row: the paper's 3D linear runs
        keep "all other parameters fixed", so a 3D scene with the linear law keeps the 3D
        row. Another law (an engine's own, ``hertz-mindlin-yade``) keeps its registry
        defaults, Table I's with the tau_n that matches the paper's restitution, and is
        clamped where the law's engine always clamps (:attr:`laws.ForceLaw.runs_clamped`)."""
        force_law = laws.get(law or self.law)
        row = self.table_i if force_law.name in PAPER_LAWS else force_law.defaults
        contact: dict[str, Any] = {"law": force_law.name, **row.as_dict()}
        if force_law.runs_clamped:
            contact["clamp_attractive"] = True
        return contact

    def box(self, lx: float | None = None, ly: float | None = None) -> dict[str, float]:
        """The ``[box]`` table: the paper's, or another cross-section."""
        out = {"lx": self.lx if lx is None else lx}
        if self.dimension == 3:
            out["ly"] = self.ly if ly is None else ly
        return out


THREE_D = PaperSystem(3, laws.HERTZ.name, laws.TABLE_I_HERTZ, Bottom("rough-rcp", 1.0),
                      18.6, 9.3, 8000)
TWO_D = PaperSystem(2, laws.LINEAR.name, laws.TABLE_I_LINEAR, Bottom("regular-array", 2.0),
                    100.0, 0.0, 10000)
SYSTEMS: dict[int, PaperSystem] = {3: THREE_D, 2: TWO_D}


def system(dimension: int) -> PaperSystem:
    """The paper's system of ``dimension`` (2 or 3); ValueError otherwise."""
    if dimension not in SYSTEMS:
        raise ValueError(f"dimension = {dimension!r}; the paper's systems are 2 and 3")
    return SYSTEMS[dimension]
