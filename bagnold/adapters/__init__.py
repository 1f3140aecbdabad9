"""Adapters: the same Scene on LAMMPS, LIGGGHTS and YADE, written out like the reference engine.

Contract: an :class:`~bagnold.adapters.base.Adapter` takes a :class:`bagnold.scene.Scene`,
maps the paper's contact constants onto the engine's parameters
(:mod:`bagnold.adapters.mapping`, derivations in docs/adapters.md), puts the Scene's initial
configuration (:func:`bagnold.scene.build_initial_state`) into the engine, runs it as a
subprocess (progress, timeout, log kept) and reads its output back into a run directory
(:mod:`bagnold.rundir`) with the reference engine's files and summary keys. Where an engine
cannot express the paper's law exactly, :meth:`Adapter.deviations` lists how (machine
readable: ``id``, ``equation``, ``description``, ``effect``); the list goes into every
summary.json.

>>> from bagnold.adapters import list_engines
>>> [e["name"] for e in list_engines()]
['reference', 'lammps', 'liggghts', 'yade']

Imports nothing from later stages, and the reference engine only when it is asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bagnold.adapters.base import (
    Adapter,
    Deviation,
    EngineRunError,
    EngineUnavailableError,
)
from bagnold.adapters.lammps import LammpsAdapter
from bagnold.adapters.liggghts import LiggghtsAdapter
from bagnold.adapters.yade import YadeAdapter
from bagnold.progress import Progress
from bagnold.rundir import RunSummary
from bagnold.scene import ParticleState, Scene, integrators, laws, paper
from bagnold.scene.model import SceneError

__all__ = [
    "Adapter",
    "Deviation",
    "EngineRunError",
    "EngineUnavailableError",
    "ReferenceAdapter",
    "UnknownEngineError",
    "capabilities",
    "engine_names",
    "get_adapter",
    "list_engines",
]


class UnknownEngineError(ValueError):
    """An engine name that bagnold does not know."""


class ReferenceAdapter:
    """The built-in reference engine behind the adapter interface (exact law, no deviations)."""

    name = "reference"
    integrators = integrators.NAMES  # both of the paper's schemes, exactly
    mpi = False  # OpenMP threads instead
    own_laws: dict[str, str] = {}  # it runs every registered law as written

    @classmethod
    def expressible_laws(cls) -> tuple[str, ...]:
        """Every registered law with a C++ policy."""
        return tuple(name for name in laws.names() if laws.get(name).cpp_policy)

    def available(self) -> bool:
        return self.unavailable_reason() is None

    def unavailable_reason(self) -> str | None:
        try:
            from bagnold.reference_engine import _core  # noqa: F401
        except ImportError as exc:  # the compiled core was not built
            return f"compiled core not importable: {exc}"
        return None

    def version(self) -> str:
        from bagnold import __version__

        return f"bagnold-reference {__version__}"

    def deviations(self, scene: Scene | None = None) -> list[dict[str, str]]:
        return []

    def mapping(self, scene: Scene) -> dict[str, Any]:
        c = scene.contact
        return {"kn": c.kn, "kt": c.kt, "tau_n": c.tau_n, "tau_t": c.tau_t, "mu": c.mu,
                "law": c.law, "clamp_attractive": c.clamp_attractive,
                "derivation": "the paper's constants are used as given (Eqs 1-7)"}

    def resume_point(self, out_dir: str | Path) -> int | None:
        """The step of the checkpoint in ``out_dir`` that a resume continues from (written
        every ``checkpoint_every`` steps, so a killed run loses at most that much), or None."""
        from bagnold.reference_engine import checkpoint_step

        return checkpoint_step(Path(out_dir))

    def run_scene(self, scene: Scene, out_dir: str | Path, steps: int | None = None,
                  threads: int | None = None, progress: Progress = False,
                  mpi_ranks: int | None = None, timeout: float | None = None, *,
                  state: ParticleState | None = None, resume: bool = False,
                  overwrite: bool = False) -> RunSummary:
        """As :meth:`Adapter.run_scene`; a resume continues bit for bit from the run's
        checkpoint (contact history included). ``timeout`` (seconds; None: no limit) stops
        the run between steps with its last checkpoint kept (:class:`RunTimeout`); a fresh
        run into a directory holding a run is refused unless ``overwrite``."""
        if mpi_ranks not in (None, 1):
            raise ValueError(f"mpi_ranks = {mpi_ranks}: the reference engine runs on one "
                             "process (use threads)")
        from bagnold.reference_engine import run_scene

        return run_scene(scene, out_dir, steps=steps, threads=threads, progress=progress,
                         state=state, resume=resume, timeout=timeout, overwrite=overwrite)


_ADAPTERS: dict[str, type] = {
    "reference": ReferenceAdapter,
    "lammps": LammpsAdapter,
    "liggghts": LiggghtsAdapter,
    "yade": YadeAdapter,
}
ENGINE_NAMES = tuple(_ADAPTERS)


def engine_names() -> tuple[str, ...]:
    """The registered engines, in registry order (read at call time: an adapter added to
    ``_ADAPTERS`` is known everywhere that asks)."""
    return tuple(_ADAPTERS)


def capabilities(*, deviations: bool = False) -> dict[str, dict[str, Any]]:
    """The engine registry, read from each adapter class (adding an adapter is its module
    plus one entry in ``_ADAPTERS``). Per engine:

    * ``integrators``: the Scene integrators it can express; ``mpi``: whether it runs MPI
      ranks;
    * ``laws``: the registered laws it can express; ``own_laws``: system law -> the law it
      runs (and is compared under) in its place, where it cannot express the system's;
    * with ``deviations``, ``systems``: for each of the paper's systems (``"3d"``, ``"2d"``:
      :mod:`bagnold.scene.paper`), the law it runs there and the ids of its listed
      deviations, or ``unsupported`` with the engine's reason (the engine need not be
      installed: this reads the adapter, runs nothing).
    """
    out: dict[str, dict[str, Any]] = {}
    for name, cls in _ADAPTERS.items():
        caps: dict[str, Any] = {"integrators": tuple(cls.integrators), "mpi": bool(cls.mpi),
                                "laws": tuple(cls.expressible_laws()),
                                "own_laws": dict(getattr(cls, "own_laws", {}))}
        if deviations:
            caps["systems"] = {f"{d}d": _system_support(cls, system)
                               for d, system in sorted(paper.SYSTEMS.items(), reverse=True)}
        out[name] = caps
    return out


def own_law(engine: str, law: str) -> str:
    """The law ``engine`` runs where a scene asks for ``law``: its own (``own_laws``) where it
    cannot express ``law``, else ``law``. A study compares the engine under that law."""
    cls = _ADAPTERS.get(engine)
    return dict(getattr(cls, "own_laws", {})).get(law, law) if cls is not None else law


def _system_support(cls: type, system: paper.PaperSystem) -> dict[str, Any]:
    law = dict(getattr(cls, "own_laws", {})).get(system.law, system.law)
    scene = Scene.from_dict({
        "name": f"paper-{system.dimension}d", "dimension": system.dimension,
        "box": system.box(), "contact": system.contact(law),
        "bottom": system.bottom.as_dict(), "fill": {"count": 10},
    })
    adapter = cls()
    if law not in cls.expressible_laws():
        return {"law": law, "unsupported": f"no mapping of law {law!r}"}
    try:
        if hasattr(adapter, "check_scene"):
            adapter.check_scene(scene, None)
    except SceneError as exc:
        return {"law": law, "unsupported": str(exc)}
    return {"law": law, "deviations": [d["id"] for d in adapter.deviations(scene)]}


def get_adapter(name: str) -> Any:
    """The adapter of engine ``name`` (one of :data:`ENGINE_NAMES`).

    Raises :class:`UnknownEngineError` (a ValueError) for an unknown name, listing the known
    ones, and :class:`EngineUnavailableError` when the engine is not installed, saying why.
    """
    key = name.strip().lower() if isinstance(name, str) else name
    if key not in _ADAPTERS:
        raise UnknownEngineError(f"engine {name!r} is unknown; allowed: {list(engine_names())}")
    adapter = _ADAPTERS[key]()
    reason = adapter.unavailable_reason()
    if reason is not None:
        raise EngineUnavailableError(f"engine {key!r} is not available: {reason}")
    return adapter


def _generic_scene() -> Scene:
    """The paper's 3D Hertz parameters (Table I) on a rough base: the scene against which
    ``list_engines`` reports deviations."""
    return Scene.from_dict({
        "name": "table-1-3d", "dimension": 3, "box": {"lx": 18.6, "ly": 9.3},
        "contact": {"law": laws.HERTZ.name},  # Table I defaults of the Hertz law
        "bottom": {"kind": "rough-rcp"}, "fill": {"count": 10},
    })


def list_engines(scene: Scene | None = None) -> list[dict[str, Any]]:
    """Every engine bagnold knows: name, available, version, reason (why unavailable) and
    its deviations from the paper's law (for ``scene``, default the paper's 3D Table I
    Hertz chute)."""
    scene = scene or _generic_scene()
    rows = []
    for name, cls in _ADAPTERS.items():
        adapter = cls()
        reason = adapter.unavailable_reason()
        rows.append({
            "name": name,
            "available": reason is None,
            "version": adapter.version() if reason is None else None,
            "reason": reason,
            "deviations": adapter.deviations(scene),
        })
    return rows
