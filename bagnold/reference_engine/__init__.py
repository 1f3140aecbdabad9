"""Reference engine: the paper's contact law (Eqs 1-7) in a compiled C++ core.

Takes a :class:`bagnold.scene.Scene` (and optionally its initial :class:`ParticleState`);
gives a stepping engine with zero-copy numpy views, snapshots in the run-directory format
(:mod:`bagnold.rundir`), checkpoints, and :func:`run_scene`, which writes a run directory.
The C++ core lives in ``core/`` (no Python includes); ``binding.cpp`` exposes it.
"""

from bagnold.reference_engine.engine import (
    BlowUpError,
    ReferenceEngine,
    RunInterrupted,
    RunTimeout,
    RunWriteError,
    checkpoint_step,
    run_scene,
)

__all__ = ["BlowUpError", "ReferenceEngine", "RunInterrupted", "RunTimeout", "RunWriteError",
           "checkpoint_step", "run_scene"]
