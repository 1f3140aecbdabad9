"""The stability study's energy accounting: a snapshot's total energy from its particles (the
law's elastic energy, the scene's inertia and gravity), velocity Verlet's energy bound, the
drift of a long elastic run."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold.rundir import Snapshot, list_snapshots
from bagnold.scene import Scene, contact_physics
from bagnold.studies.runner import Job
from bagnold.studies.stability.theory import PAIR_MASS


def snapshot_energy(snap: Snapshot, scene: Scene) -> dict[str, float]:
    """Total energy of a snapshot of ``scene`` from its particles alone (any engine):
    kinetic + rotational (I = c m d², c of the scene's inertia kind,
    :func:`bagnold.scene.contact_physics.moment_of_inertia`) + gravitational (Eq 7, the
    scene's gravity vector) + elastic of every overlapping pair (the law's
    ``elastic_energy``, Eq 5 with τ_n = 0, at d_eff = 2 d₁d₂/(d₁ + d₂)), brute force over all
    pairs, periodic in x (and y in 3D)."""
    law = scene.contact.force_law
    kn = scene.contact.kn
    mobile = ~np.asarray(snap.fixed, dtype=bool)
    m = np.asarray(snap.masses)
    v = np.asarray(snap.velocities)
    kinetic = float(0.5 * np.sum(m[mobile] * np.sum(v[mobile] ** 2, axis=1)))
    d = np.asarray(snap.diameters)
    inertia = contact_physics.moment_of_inertia(m, d, scene.inertia)
    w = np.asarray(snap.angular_velocities)
    rotational = float(0.5 * np.sum(inertia[mobile] * np.sum(w[mobile] ** 2, axis=1)))
    g_vec = np.array(scene.gravity.vector)
    x = np.asarray(snap.positions)
    gravitational = float(-np.sum(m[mobile] * (x[mobile] @ g_vec)))
    elastic = 0.0
    lx, ly = snap.box
    for a in range(len(x)):
        delta = x[a + 1:] - x[a]
        delta[:, 0] -= lx * np.round(delta[:, 0] / lx)
        if snap.dimension == 3:
            delta[:, 1] -= ly * np.round(delta[:, 1] / ly)
        dist = np.linalg.norm(delta, axis=1)
        reach = 0.5 * (d[a] + d[a + 1:])
        overlap = np.where((dist < reach) & ~(snap.fixed[a] & snap.fixed[a + 1:]),
                           reach - dist, 0.0)
        d_eff = contact_physics.effective_diameter(d[a], d[a + 1:])
        elastic += float(np.sum(law.elastic_energy(overlap, kn, d_eff)))
    return {"step": int(snap.step), "time": float(snap.time), "kinetic": kinetic,
            "rotational": rotational, "gravitational": gravitational, "elastic": elastic,
            "total": kinetic + rotational + gravitational + elastic}


def energy_bound(kn: float, dt: float) -> float:
    """Velocity Verlet's energy error bound, relative to the mean kinetic energy: (ω dt)²,
    ω = sqrt(k_n/m_eff) of a mobile pair. The scheme conserves a shadow energy H̃ that differs
    from E by (ω dt)²/4 of the energy stored in each contact at that moment (harmonic
    oscillator: H̃ = ½v² + ½ω²x²(1 - (ω dt)²/4)); stored contact energy never exceeds the
    kinetic energy brought in, so |E - H̃| <= (ω dt)²/4 E_kin and, with no drift of H̃,
    |E(t) - E(0)| <= (ω dt)²/2 E_kin. The bound takes twice that: the kink of the force at
    contact onset adds a per-collision error of the same order whose sign is random."""
    return (math.sqrt(kn / PAIR_MASS) * dt) ** 2


def energy_drift(energies: pd.DataFrame) -> dict[str, float]:
    """Largest excursion of E(t) - E(0) and the drift (least-squares slope x duration), both
    relative to the mean kinetic energy."""
    scale = float(energies["kinetic"].mean())
    rel = (energies["total"] - energies["total"].iloc[0]) / scale
    t = energies["time"].to_numpy(dtype=float)
    slope = float(np.polyfit(t, rel.to_numpy(), 1)[0]) if len(t) > 2 else math.nan
    return {"max_excursion": float(np.max(np.abs(rel))),
            "drift": slope * float(t[-1] - t[0]) if len(t) > 2 else math.nan,
            "mean_kinetic": scale}


def long_run_table(jobs: Sequence[Job]) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Energy against time of each elastic-box run, from its snapshots, and its summary."""
    frames, summary = [], []
    for job in jobs:
        run_dir = Path(job.run_dir)
        rows = [snapshot_energy(Snapshot.load(path), job.scene)
                for path in list_snapshots(run_dir)]
        integrator = job.scene.run.integrator
        entry: dict[str, Any] = {"engine": job.engine, "integrator": integrator,
                                 "steps": job.scene.run.steps, "dt": job.scene.run.dt,
                                 "bound": energy_bound(job.scene.contact.kn,
                                                       job.scene.run.dt),
                                 "snapshots": len(rows)}
        if len(rows) >= 3:
            frame = pd.DataFrame(rows).sort_values("step")
            frame.insert(0, "integrator", integrator)
            frame.insert(0, "engine", job.engine)
            frames.append(frame)
            entry.update(energy_drift(frame))
        else:
            entry["failure"] = f"{len(rows)} snapshot(s) in {run_dir}"
        summary.append(entry)
    energies = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return energies, summary
