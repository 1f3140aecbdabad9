"""YADE adapter: ``ViscElMat`` (linear law) or Hertz-Mindlin (``FrictMat``: the paper's Hertz
law approximated, or YADE's own law ``hertz-mindlin-yade`` exactly), run in batch.

Takes a Scene, writes ``yade_spec.json`` (particles, mapped parameters, cadences) and runs
``yade -n -jT -x yade_driver.py yade_spec.json`` (``yade_driver.py`` runs in YADE's own Python
and imports nothing from bagnold); reads its frames (``engine_output/*.npz``) back.

* The periodic cell is periodic in z too: it is made far taller than the pile (particles
  start ``Z_MARGIN`` d above its floor, the top is ``TOP_MARGIN`` pile heights higher), and
  the driver stops with an error if a particle reaches either end.
* 2D scenes stay in the x-z plane with ``blockedDOFs = 'yXZ'`` and the Scene's disk mass and
  moment of inertia set on every body (YADE integrates whatever mass and inertia it is given).
* Masses and moments of inertia are always set from the Scene (d^3, m d^2/10 in 3D).
* MPI ranks are not supported (YADE's MPI mode is a different program); threads with ``-j``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.adapters import mapping
from bagnold.adapters.base import (
    ENGINE_LOG,
    ENGINE_OUTPUT,
    Adapter,
    AtomFrame,
    ContactFrame,
    Deviation,
    EngineJob,
    ProcessOutcome,
    engine_environment,
    run_setting_notes,
    unsupported,
)
from bagnold.adapters.input_text import write_input_file, yade_integer, yade_spec_text
from bagnold.rundir import RunFailure
from bagnold.scene import ParticleState, Scene, laws

DRIVER = Path(__file__).with_name("yade_driver.py")
SPEC_FILE = "yade_spec.json"
DRIVER_FAILURE_PREFIX = "bagnold-driver-failure "  # yade_driver.FAILURE_PREFIX
Z_MARGIN = 3.0  # lowest centre this many largest diameters above the cell floor
TOP_MARGIN = 10.0  # cell height above the pile, in pile heights (at least MIN_TOP d)
MIN_TOP = 100.0


def _progress_step(line: str) -> int | None:
    if line.startswith("bagnold-progress "):
        try:
            return int(line.split()[1])
        except (IndexError, ValueError):
            return None
    return None


def _is_error(line: str) -> bool:
    return line.startswith("bagnold-driver-error") or line.startswith("Traceback") or (
        "Segmentation fault" in line)


class YadeAdapter(Adapter):
    """YADE 2023.x with the driver script ``yade_driver.py``."""

    name = "yade"
    integrators = ()  # YADE's NewtonIntegrator is its own leapfrog scheme: none of the Scene's
    # YADE cannot express the paper's Hertz damping (Eq 5 with f = sqrt(delta)): in a Hertz
    # scene it runs its own Hertz-Mindlin law, and is compared under that law
    own_laws = {laws.HERTZ.name: laws.HERTZ_MINDLIN_YADE.name}
    executable = "yade"
    install_hint = "apt-get install yade"
    version_arguments = ("--version",)
    version_pattern = r"Yade version:\s*(\S+)"
    version_prefix = "YADE "

    def mapping(self, scene: Scene) -> dict[str, Any]:
        return mapping.yade_parameters(scene.contact, mapping.particle_scales(scene))

    def deviations(self, scene: Scene) -> list[dict[str, str]]:
        c = scene.contact
        scales = mapping.particle_scales(scene)
        out: list[Deviation] = []
        if not c.clamp_attractive:
            out.append(Deviation(
                "clamped-normal-force", "Eq 5",
                "the normal force is clipped at zero (no attraction at the end of a contact); "
                "YADE cannot turn this off",
                "linear law: restitution rises from exp(-g t_c) to the clamped closed form "
                "(0.9201 -> 0.9214 for Table I 2D); contacts end up to tau_n earlier"))
        out.append(Deviation(
            "leapfrog-half-step-velocities", "Eqs 4-5",
            "leapfrog integration: damping and the Eq 4 increment use v(t - dt/2); velocities "
            "written out are moved to step t with dt/2 (F/m + g)",
            "first order in dt: restitution 1.8e-3 above the clamped closed form at dt = 1e-4, "
            "8.5e-4 at dt = 5e-5"))
        # YADE's own law (hertz-mindlin-yade) has its damping, incremental shear, twist and
        # Coulomb test in it: only the time discretisation of the shear remains
        own_law = c.force_law is laws.HERTZ_MINDLIN_YADE
        if c.has_friction and own_law:
            out.append(Deviation(
                "history-incremental-rotation", "hertz-mindlin-yade (frame rotation)",
                "the stored shear force is rotated each step by first-order increments (normal "
                "change and twist), never re-projected onto the tangent plane or rescaled; "
                "the law turns it exactly",
                "second order in the rotation per step: negligible at dt = 1e-4"))
            out.append(Deviation(
                "incremental-shear-end-of-step", "hertz-mindlin-yade (dF_e = -ks f v_t dt)",
                "each step's shear increment takes the tangent stiffness kso sqrt(delta) at the "
                "end of the step, with leapfrog half-step velocities",
                "first order in dt: at most t_stick (dt/2) |v_t| kt f(delta_max) in the "
                "tangential impulse of a collision"))
        elif c.has_friction:
            out.append(Deviation(
                "history-incremental-rotation", "Eq 4",
                "the stored shear force is rotated each step by first-order increments (normal "
                "change and twist), never re-projected onto the tangent plane or rescaled",
                "second order in the rotation per step: negligible at dt = 1e-4"))
            out.append(Deviation(
                "coulomb-elastic-force", "Eq 6",
                "the Coulomb test compares the elastic shear force with mu |F_n| (F_n clipped "
                "at zero), and tangential damping is dropped while the contact slides",
                "none when tau_t = 0 (Table I) except through the clipped F_n"))
        if own_law and not scales.uniform_sizes:
            out.append(Deviation(
                "hertz-unequal-sizes", "hertz-mindlin-yade (f = sqrt(delta/d_eff))",
                "Mindlin's stiffness grows as sqrt(R_eff), the law's as 1/sqrt(d_eff): E is "
                "set for the mobile pair's size only (the damping follows the stiffness)",
                "contacts between other sizes scaled by d_eff/d_ref"))
        if c.force_law is laws.HERTZ:
            m = self.mapping(scene)
            out.append(Deviation(
                "hertz-damping-exponent", "Eq 5 (f = sqrt(delta/d))",
                "Hertz-Mindlin damping grows as delta^(1/4) v_n (critical-damping fraction "
                "beta_n), not delta^(1/2) v_n: the restitution no longer depends on the impact "
                f"speed; beta_n reproduces the paper's e = {m['matched_restitution']:.5f} at "
                f"v_n = {m['match_speed']:g} only",
                "restitution too low at slower impacts and too high at faster ones (paper: e "
                "rises as v_n falls)"))
            out.append(Deviation(
                "hertz-incremental-shear", "Eq 6",
                "Mindlin integrates dF_t = kt(delta) du_t; the paper's F_t = kt f(delta) u_t "
                "also changes when delta changes at fixed u_t",
                "tangential force differs when the overlap changes during sticking"))
            if not scales.uniform_sizes:
                out.append(Deviation(
                    "hertz-unequal-sizes", "Eqs 5-6 (f = sqrt(delta/d_eff))",
                    "Mindlin's stiffness grows as sqrt(R_eff), the paper's as 1/sqrt(d_eff): "
                    "E is set for the mobile pair's size only",
                    "contacts between other sizes scaled by d_eff/d_ref"))
        out += run_setting_notes(scene, "leapfrog")
        return [d.to_dict() for d in out]

    def check_scene(self, scene: Scene, mpi_ranks: int | None) -> None:
        mapping.require_mapping(self.name, scene.contact)
        if mpi_ranks not in (None, 1):
            raise unsupported("mpi_ranks", mpi_ranks, self.name,
                              "YADE runs on one process here; use threads")
        mindlin = scene.contact.force_law in (laws.HERTZ, laws.HERTZ_MINDLIN_YADE)
        if mindlin and scene.contact.kt_over_kn >= 2.0:
            raise unsupported("[contact] kt_over_kn", scene.contact.kt_over_kn, self.name,
                              "Mindlin's kt/kn = 3(1 - nu)/(2 - nu) stays below 2")

    def prepare(self, scene: Scene, state: ParticleState, out: Path, total_steps: int,
                threads: int, mpi_ranks: int | None) -> EngineJob:
        params = self.mapping(scene)
        d_max = float(state.diameters.max()) if state.count else 1.0
        z = state.positions[:, 2]
        z_offset = Z_MARGIN * d_max - float(z.min())
        height = float(z.max() - z.min()) + 2.0 * Z_MARGIN * d_max
        lz_cell = height + max(MIN_TOP, TOP_MARGIN * height)
        if scene.dimension == 3:
            ly_cell, y_offset, blocked = scene.box.ly, 0.0, ""
        else:
            # the collider wants every body (with its Verlet margin) under half the cell
            ly_cell = max(4.0 * d_max, 2.0 * (d_max + 2.0 * scene.run.skin)) + 1.0
            y_offset, blocked = 0.5 * ly_cell, "yXZ"
        positions = np.array(state.positions, dtype=float)
        positions[:, 1] += y_offset
        positions[:, 2] += z_offset
        series = yade_integer(max(1, scene.run.series_interval), "[run] series_every")
        sample = yade_integer(max(1, scene.run.sample_every), "[run] sample_every")
        total_steps = yade_integer(total_steps, "[run] steps")
        progress = max(1, total_steps // 100) if total_steps else 1
        runner = int(np.gcd.reduce([series, sample, progress]))
        contact = {k: v for k, v in params.items() if k not in ("derivation", "law")}
        spec = {
            "law": params["law"],
            "contact": contact,
            "dimension": scene.dimension,
            "lx": scene.box.lx,
            "ly_cell": ly_cell,
            "lz_cell": lz_cell,
            "y_offset": y_offset,
            "z_offset": z_offset,
            "z_limit": lz_cell - Z_MARGIN * d_max,
            "blocked_dofs": blocked,
            "gravity": list(scene.gravity.vector),
            "dt": scene.run.dt,
            "verlet_dist": scene.run.skin,
            "total_steps": int(total_steps),
            "series_every": series,
            "sample_every": sample,
            "progress_every": progress,
            "runner_period": runner,
            "output_dir": str((out / ENGINE_OUTPUT).resolve()),
            "particles": {
                "ids": [int(i) for i in state.ids],
                "positions": positions.tolist(),
                "velocities": np.asarray(state.velocities, dtype=float).tolist(),
                "angular_velocities": np.asarray(state.angular_velocities, dtype=float).tolist(),
                "radii": (0.5 * np.asarray(state.diameters, dtype=float)).tolist(),
                "masses": state.masses(scene.dimension, scene.inertia).tolist(),
                "inertia": state.moments_of_inertia(scene.dimension, scene.inertia).tolist(),
                "fixed": [bool(f) for f in state.fixed],
            },
        }
        # the scene reaches YADE's Python as data only: strict JSON the driver json.loads,
        # next to a copy of the package's own driver (never one a run directory brought)
        spec_file = out / SPEC_FILE
        write_input_file(spec_file, yade_spec_text(spec))
        driver = out / DRIVER.name
        write_input_file(driver, DRIVER.read_text())
        command = [self.executable_path() or self.executable, "-n", f"-j{max(1, threads)}",
                   "-x", driver.name, spec_file.name]
        variant = f"{scene.dimension}d/{scene.contact.law}/{params['law']}"
        return EngineJob(command, spec_file, engine_environment(threads), _progress_step,
                         _is_error, variant, "leapfrog")

    def read_output(self, job: EngineJob, scene: Scene, out: Path
                    ) -> tuple[Iterator[AtomFrame], Iterator[AtomFrame], dict[int, ContactFrame]]:
        raw = out / ENGINE_OUTPUT

        def frames(prefix: str) -> Iterator[AtomFrame]:
            for path in sorted(raw.glob(f"{prefix}_*.npz")):
                try:
                    with np.load(path) as data:
                        yield AtomFrame(int(data["step"]), data["ids"], data["positions"],
                                        data["velocities"], data["angular_velocities"])
                except (OSError, ValueError, KeyError):
                    return  # an incomplete last file: the engine stopped while writing

        contacts: dict[int, ContactFrame] = {}
        for path in sorted(raw.glob("sample_*.npz")):
            try:
                with np.load(path) as data:
                    step = int(data["step"])
                    contacts[step] = ContactFrame(step, data["contact_id1"], data["contact_id2"],
                                                  data["contact_force"])
            except (OSError, ValueError, KeyError):
                break
        return frames("series"), frames("sample"), contacts

    def failure_from_output(self, outcome: ProcessOutcome, step: int, message: str
                            ) -> RunFailure | None:
        """The driver's ``bagnold-driver-failure <JSON>`` line (yade_driver.py), when it
        wrote one: its fields as the RunFailure, with ``message``."""
        try:
            lines = outcome.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return None
        for line in lines:
            if line.startswith(DRIVER_FAILURE_PREFIX):
                try:
                    record = json.loads(line[len(DRIVER_FAILURE_PREFIX):])
                    return RunFailure.from_dict({**record, "message": message},
                                                f"{outcome.log_path}: driver failure line")
                except (json.JSONDecodeError, ValueError):
                    return None  # a damaged line: reported as a plain engine error
        return None

    def engine_timing(self, out: Path) -> float | None:
        log = out / ENGINE_LOG
        if not log.exists():
            return None
        match = re.search(r"bagnold-stepping-seconds ([0-9.eE+-]+)", log.read_text(
            errors="replace"))
        return float(match.group(1)) if match else None
