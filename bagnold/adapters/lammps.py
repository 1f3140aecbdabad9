"""LAMMPS adapter: ``gran/hooke/history`` and ``gran/hertz/history`` (GRANULAR package).

Takes a Scene, writes ``in.lammps`` and a data file with the Scene's initial configuration
(flowing particles type 1, fixed particles type 2), runs ``lmp`` (or ``mpirun -np N lmp``)
and reads its dumps back into the run-directory format. The shared machinery of the LAMMPS
family (data file, dumps, log parsing) lives here; ``liggghts.py`` reuses it.

Modelling choices (derivations in :mod:`bagnold.adapters.mapping` and docs/adapters.md):

* fixed particles are left out of the integrator (``fix nve/sphere`` acts on group mobile)
  rather than frozen with ``fix freeze``, which would make LAMMPS use the mobile particle's mass
  as m_eff at base contacts and double their damping; they carry the mobile mass, so
  m_eff = m/2 and the per-effective-mass damping equals the paper's kn tau_n at every contact;
* ``neigh_modify exclude type 2 2``: fixed particles never interact with each other;
* gravity (Eq 7) is ``fix gravity g vector sin(theta) 0 -cos(theta)`` on the mobile group;
* 2D scenes (motion in the paper's x-z plane) run with ``dimension 2`` in LAMMPS's x-y plane:
  paper (x, y, z) -> LAMMPS (x, z, -y), a proper rotation, so spins and forces map the same
  way; disks use ``fix nve/sphere disc`` (I = m d^2/8);
* x (and y) periodic, z shrink-wrapped with a minimum (``boundary p p m``), and
  ``thermo_modify lost error``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.adapters import mapping
from bagnold.adapters.base import (
    ENGINE_OUTPUT,
    Adapter,
    AtomFrame,
    ContactFrame,
    Deviation,
    EngineJob,
    EngineRunError,
    ProcessOutcome,
    engine_environment,
    mpi_prefix,
    run_setting_notes,
)
from bagnold.adapters.input_text import (
    LAMMPS_COMMANDS,
    lammps_comment,
    lammps_data_text,
    lammps_integer,
    lammps_number,
    lammps_numbers,
    lammps_script,
    lammps_word,
    write_input_file,
)
from bagnold.rundir import FailureKind, RunFailure
from bagnold.scene import ParticleState, Scene, integrators, laws

ATOM_COLUMNS = "id x y z vx vy vz omegax omegay omegaz"
DATA_FILE = f"{ENGINE_OUTPUT}/data.lammps"
SERIES_DUMP = f"{ENGINE_OUTPUT}/series.dump"
SAMPLE_DUMP = f"{ENGINE_OUTPUT}/sample.dump"
CONTACT_DUMP = f"{ENGINE_OUTPUT}/contacts.dump"
FINAL_DUMP = f"{ENGINE_OUTPUT}/final.dump"
MASS_DUMP = f"{ENGINE_OUTPUT}/masses.dump"
MOBILE_TYPE, FIXED_TYPE = 1, 2


# ---- coordinates ---------------------------------------------------------------------------
def to_engine_axes(vectors: np.ndarray, dimension: int) -> np.ndarray:
    """Paper (x, y, z) -> engine; 2D: (x, z, -y), LAMMPS's x-y plane holding the paper's x-z."""
    v = np.asarray(vectors, dtype=float)
    if dimension == 3:
        return v.copy()
    return np.column_stack([v[:, 0], v[:, 2], -v[:, 1]])


def from_engine_axes(vectors: np.ndarray, dimension: int) -> np.ndarray:
    """Inverse of :func:`to_engine_axes`: engine (X, Y, Z) -> paper (X, -Z, Y) in 2D."""
    v = np.asarray(vectors, dtype=float)
    if dimension == 3:
        return v.copy()
    return np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])


# ---- data file --------------------------------------------------------------------------
def write_data_file(path: Path, scene: Scene, state: ParticleState, engine_masses: np.ndarray,
                    atoms_header: str, box_margin: float = 2.0) -> dict[str, float]:
    """A LAMMPS-family data file: ``id type diameter density x y z`` and ``Velocities``
    (``id vx vy vz wx wy wz``), engine ids = row + 1. Densities give the wanted masses with
    the engines' sphere volume pi d^3/6 (also for 2D in these versions; checked at read-back).
    Returns the box bounds written."""
    dim = scene.dimension
    pos = to_engine_axes(state.positions, dim)
    vel = to_engine_axes(state.velocities, dim)
    spin = to_engine_axes(state.angular_velocities, dim)
    lx = scene.box.lx
    pos[:, 0] = np.mod(pos[:, 0], lx)
    d_max = float(state.diameters.max()) if state.count else 1.0
    bounds: dict[str, float] = {"xlo": 0.0, "xhi": lx}
    if dim == 3:
        ly = scene.box.ly
        pos[:, 1] = np.mod(pos[:, 1], ly)
        z = pos[:, 2]
        bounds.update(ylo=0.0, yhi=ly, zlo=float(z.min()) - box_margin * d_max,
                      zhi=float(z.max()) + box_margin * d_max)
    else:
        y = pos[:, 1]
        bounds.update(ylo=float(y.min()) - box_margin * d_max,
                      yhi=float(y.max()) + box_margin * d_max, zlo=-0.5, zhi=0.5)
    density = engine_masses / (math.pi / 6.0 * state.diameters**3)
    types = np.where(state.fixed, FIXED_TYPE, MOBILE_TYPE)
    box = {key: lammps_number(value, f"data file box bound {key}")
           for key, value in bounds.items()}
    lines = [
        f"bagnold scene {lammps_comment(scene.name, 'name')}: {state.count} particles (type 1 "
        "mobile, 2 fixed)",  # the title line: read_data skips it, but not past a newline
        "",
        f"{lammps_integer(state.count, 'particle count')} atoms",
        "2 atom types",
        "",
        f"{box['xlo']} {box['xhi']} xlo xhi",
        f"{box['ylo']} {box['yhi']} ylo yhi",
        f"{box['zlo']} {box['zhi']} zlo zhi",
        "",
        atoms_header,
        "",
    ]
    # numbers of every particle, checked finite at once (a state file's values)
    atoms = np.column_stack([state.diameters, density, pos])  # after id and type
    atom_words = lammps_numbers(atoms, "particle diameter, density or position")
    motion = np.column_stack([vel, spin])  # after id
    motion_words = lammps_numbers(motion, "particle velocity or spin")
    width, motion_width = atoms.shape[1], motion.shape[1]
    for k in range(state.count):
        lines.append(f"{k + 1} {types[k]} "
                     + " ".join(atom_words[width * k:width * (k + 1)]))
    lines += ["", "Velocities", ""]
    for k in range(state.count):
        lines.append(f"{k + 1} "
                     + " ".join(motion_words[motion_width * k:motion_width * (k + 1)]))
    write_input_file(path, lammps_data_text(lines))
    return bounds


# ---- dump files ----------------------------------------------------------------------------
def read_dump_blocks(path: Path) -> Iterator[tuple[int, list[str], np.ndarray]]:
    """(step, column names, rows) of each complete block of a LAMMPS-style text dump."""
    if not path.exists():
        return
    with path.open() as handle:
        lines = iter(handle)
        for line in lines:
            if not line.startswith("ITEM: TIMESTEP"):
                continue
            try:
                step = int(next(lines).split()[0])
                if not next(lines).startswith("ITEM: NUMBER OF"):
                    return
                count = int(next(lines).split()[0])
                header = next(lines)
                while not header.startswith("ITEM: ATOMS") and not header.startswith(
                        "ITEM: ENTRIES"):
                    header = next(lines)
                columns = header.split()[2:]
                rows = [next(lines) for _ in range(count)]
            except (StopIteration, ValueError, IndexError):
                return  # an incomplete last block (the engine stopped while writing)
            try:
                data = np.array([r.split() for r in rows], dtype=float).reshape(count,
                                                                                len(columns))
            except ValueError:
                return
            yield step, columns, data


def atom_frames(path: Path, dimension: int, scene_ids: np.ndarray) -> Iterator[AtomFrame]:
    """Per-atom dumps (``ATOM_COLUMNS``) as frames in scene coordinates and ids."""
    for step, columns, data in read_dump_blocks(path):
        col = {name: k for k, name in enumerate(columns)}
        engine_ids = data[:, col["id"]].astype(np.int64)
        ids = scene_ids[engine_ids - 1]

        def block(names: tuple[str, str, str], data: np.ndarray = data,
                  col: dict[str, int] = col) -> np.ndarray:
            return from_engine_axes(data[:, [col[n] for n in names]], dimension)

        yield AtomFrame(step, ids, block(("x", "y", "z")), block(("vx", "vy", "vz")),
                        block(("omegax", "omegay", "omegaz")))


def log_loop_seconds(log: Path) -> float | None:
    """Seconds of the longest ``Loop time of T on P procs for N steps`` line in a log."""
    if not log.exists():
        return None
    best: tuple[int, float] | None = None
    for match in re.finditer(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps",
                             log.read_text(errors="replace")):
        seconds, steps = float(match.group(1)), int(match.group(2))
        if best is None or steps > best[0]:
            best = (steps, seconds)
    return best[1] if best else None


class ThermoProgress:
    """Step numbers from thermo lines: active between a ``Step`` header and ``Loop time``."""

    def __init__(self) -> None:
        self.active = False

    def __call__(self, line: str) -> int | None:
        words = line.split()
        if not words:
            return None
        if words[0] == "Step":
            self.active = True
            return None
        if words[0] == "Loop":
            self.active = False
            return None
        if self.active and re.fullmatch(r"\d+", words[0]):
            return int(words[0])
        return None


def is_lammps_error(line: str) -> bool:
    return line.startswith("ERROR") or "ERROR on proc" in line or line.startswith(
        "MPI_ABORT") or "MPI_ABORT was invoked" in line


# The error `thermo_modify lost error` makes LAMMPS and LIGGGHTS stop with (src/thermo.cpp,
# Thermo::lost_check): "ERROR: Lost atoms: original N current M". The engine's own format,
# read here, in the adapter of the engine that writes it, and nowhere else.
_LOST_ATOMS = re.compile(r"Lost atoms: original (\d+) current (\d+)", re.IGNORECASE)


def lost_atoms_failure(error_lines: list[str], step: int, message: str) -> RunFailure | None:
    """A PARTICLES_LOST RunFailure (value: the atoms lost, limit 0) when the engine's error
    lines report lost atoms; None otherwise."""
    for line in error_lines:
        found = _LOST_ATOMS.search(line)
        if found:
            lost = int(found.group(1)) - int(found.group(2))
            return RunFailure(kind=FailureKind.PARTICLES_LOST, quantity="particles",
                              value=float(lost), limit=0.0, step=step, message=message)
    return None


class LammpsFamilyAdapter(Adapter):
    """What LAMMPS and LIGGGHTS share: data file, dumps, log parsing, MPI launching."""

    atoms_header = "Atoms # sphere"

    def failure_from_output(self, outcome: ProcessOutcome, step: int, message: str
                            ) -> RunFailure | None:
        return lost_atoms_failure(outcome.error_lines, step, message)

    @staticmethod
    def _dump_and_run_lines(series: str, sample: str, total: str, contact_columns: str,
                            atom_format: str, contact_format: str) -> list[str]:
        """Per-atom dumps every ``series`` and ``sample`` steps, the contact dump every
        ``sample`` steps, the run, and a final per-atom frame (both engines' syntax; only the
        ``dump_modify`` format options differ). The numbers come from :meth:`_cadence`."""
        return [
            f"dump series all custom {series} {SERIES_DUMP} {ATOM_COLUMNS}",
            f"dump_modify series sort id {atom_format}",
            f"dump sample all custom {sample} {SAMPLE_DUMP} {ATOM_COLUMNS}",
            f"dump_modify sample sort id {atom_format}",
            f"dump contacts all local {sample} {CONTACT_DUMP} {contact_columns}",
            f"dump_modify contacts {contact_format}",
            f"run {total}",
            "undump series",
            "undump sample",
            "undump contacts",
            f"dump final all custom 1 {FINAL_DUMP} {ATOM_COLUMNS}",
            f"dump_modify final sort id {atom_format}",
            "run 0",
        ]

    def _engine_masses(self, scene: Scene, state: ParticleState) -> np.ndarray:
        """Scene masses for mobile particles; the mobile mass for fixed ones (m_eff = m/2)."""
        scales = mapping.particle_scales(scene)
        masses = state.masses(scene.dimension, scene.inertia).astype(float)
        masses[np.asarray(state.fixed, dtype=bool)] = scales.mobile_mass
        return masses

    def _check_masses(self, out: Path, wanted: np.ndarray) -> None:
        for _step, columns, data in read_dump_blocks(out / MASS_DUMP):
            got = data[np.argsort(data[:, columns.index("id")]), columns.index("mass")]
            if got.shape != wanted.shape or not np.allclose(got, wanted, rtol=1e-12):
                raise EngineRunError(f"engine {self.name} assigned masses {got[:3]} ... from "
                                     f"the data file densities, wanted {wanted[:3]} ...")
            return

    def read_output(self, job: EngineJob, scene: Scene, out: Path
                    ) -> tuple[Iterator[AtomFrame], Iterator[AtomFrame], dict[int, ContactFrame]]:
        scene_ids = job.extra["scene_ids"]
        # the engine's axes: LAMMPS 2D holds the paper's x-z plane in its x-y plane
        axes = job.extra.get("axes_dimension", scene.dimension)
        if (out / MASS_DUMP).exists():
            self._check_masses(out, job.extra["engine_masses"])
        contacts = {frame.step: frame for frame in self._contact_frames(out, axes, scene_ids)}

        def series() -> Iterator[AtomFrame]:
            yield from atom_frames(out / SERIES_DUMP, axes, scene_ids)
            yield from atom_frames(out / FINAL_DUMP, axes, scene_ids)

        return series(), atom_frames(out / SAMPLE_DUMP, axes, scene_ids), contacts

    def _contact_frames(self, out: Path, axes: int, scene_ids: np.ndarray
                        ) -> Iterator[ContactFrame]:
        for step, _columns, data in read_dump_blocks(out / CONTACT_DUMP):
            id_i = scene_ids[data[:, 0].astype(np.int64) - 1]
            id_j = scene_ids[data[:, 1].astype(np.int64) - 1]
            force = from_engine_axes(self._contact_force_columns(data), axes)
            yield ContactFrame(step, id_i, id_j, force)

    def _contact_force_columns(self, data: np.ndarray) -> np.ndarray:
        """Force on i by j from the contact dump's columns after the two ids."""
        raise NotImplementedError

    def engine_timing(self, out: Path) -> float | None:
        from bagnold.adapters.base import ENGINE_LOG

        return log_loop_seconds(out / ENGINE_LOG)

    @staticmethod
    def _cadence(scene: Scene, total: int) -> tuple[str, str, str, str]:
        """The series, sample and thermo intervals and the step count, written as LAMMPS
        reads them (C ints)."""
        thermo = max(1, total // 100) if total else 1
        return (lammps_integer(max(1, scene.run.series_interval), "[run] series_every"),
                lammps_integer(max(1, scene.run.sample_every), "[run] sample_every"),
                lammps_integer(thermo, "thermo interval ([run] steps / 100)"),
                lammps_integer(total, "[run] steps"))

    @staticmethod
    def _gravity_words(scene: Scene) -> str:
        """``G vector X Y Z`` of ``fix gravity``: Eq 7's magnitude and engine-axes direction."""
        g = scene.gravity.g
        vec = np.array([scene.gravity.vector]) if g > 0 else np.array([[0.0, 0.0, -1.0]])
        engine_vec = to_engine_axes(vec, scene.dimension)[0]
        direction = lammps_numbers(engine_vec / np.linalg.norm(engine_vec),
                                   "[gravity] tilt_deg (the gravity direction)")
        return f"{lammps_number(g, '[gravity] g')} vector {' '.join(direction)}"

    @staticmethod
    def _mass_dump_lines(dump_format: str) -> list[str]:
        """The masses the engine assigned from the data file, dumped once to be checked."""
        return [
            f"dump masses all custom 1 {MASS_DUMP} id mass",
            f"dump_modify masses sort id {dump_format}",
            "run 0",
            "undump masses",
        ]


class LammpsAdapter(LammpsFamilyAdapter):
    """LAMMPS ``gran/hooke/history`` / ``gran/hertz/history`` with ``fix nve/sphere``."""

    name = "lammps"
    mpi = True
    executable = "lmp"
    install_hint = "apt-get install lammps"
    version_arguments = ("-h",)
    version_pattern = r"Simulator - (.*?)\s*\n"
    version_prefix = "LAMMPS "

    def mapping(self, scene: Scene) -> dict[str, Any]:
        return mapping.lammps_parameters(scene.contact, mapping.particle_scales(scene))

    def deviations(self, scene: Scene) -> list[dict[str, str]]:
        return [d.to_dict() for d in self._deviations(scene)]

    def _deviations(self, scene: Scene) -> list[Deviation]:
        c = scene.contact
        scales = mapping.particle_scales(scene)
        out = [
            Deviation(
                "half-step-velocities", "Eqs 4-5",
                "velocity Verlet evaluates the damping (Eq 5) and the Eq 4 increment with the "
                "half-step velocity v(t + dt/2); the reference engine uses v(t + dt/2) for the "
                "increment but extrapolates to v(t + dt) for the damping",
                "second order in dt: restitution within 1e-5 of the reference engine's at "
                "dt = 1e-4 (both 2.4e-3 above the closed form, 6e-4 at dt = 5e-5)",
            ),
            Deviation(
                "contact-output-end-of-step", "Eqs 5-6 (output)",
                "per-contact forces in snapshots are re-evaluated by compute pair/local after "
                "the step (end-of-step velocities, stored shear history), not the forces that "
                "moved the particles",
                "differs by the change of the damping term over half a step: O(a dt) relative",
            ),
        ]
        if c.has_friction:
            out += [
                Deviation(
                    "history-projection", "Eq 4",
                    "the shear displacement is incremented, then projected onto the current "
                    "tangent plane without restoring its length (the paper's rigid rotation "
                    "keeps |u_t|)",
                    "|u_t| shrinks by (rotation angle per step)^2/2 per step: negligible at "
                    "dt = 1e-4",
                ),
                Deviation(
                    "lever-arm-radius", "Eq 3 (and the torque)",
                    "relative surface velocity and torque use the radius d/2 as lever arm, "
                    "the paper |r12|/2 = (d - delta)/2",
                    "relative error delta/d in v_t and torque: 1e-4 to 1e-3 at kn = 2e5",
                ),
            ]
        if c.has_friction and c.tau_t > 0:
            out.append(Deviation(
                "coulomb-total-force", "Eq 6",
                "the Coulomb cap acts on the total tangential force including its damping "
                "(as the reference engine), and the stored shear is reset to the capped "
                "elastic part", "none beyond the reference engine's convention"))
        if c.force_law is laws.HERTZ and len(set(scales.base_effective_diameters())
                                    | {scales.effective_diameter}) > 1:
            d_ref = scales.effective_diameter
            ratios = ", ".join(f"{d / d_ref:.3g}" for d in scales.base_effective_diameters())
            out.append(Deviation(
                "hertz-single-size-factor", "Eqs 5-6 (f = sqrt(delta/d_eff))",
                f"one global kn, kt, gamma: LAMMPS's sqrt(delta R_eff) matches the paper's "
                f"sqrt(delta/d_eff) only for d_eff = {d_ref:g}",
                f"contact forces at mobile-fixed contacts are scaled by d_eff/{d_ref:g} = "
                f"{ratios}"))
        if not scales.uniform_mobile:
            out.append(Deviation(
                "single-effective-mass-damping", "Eq 5",
                "one gamma_n = kn tau_n/m_eff: the paper's mass-independent damping is exact "
                f"only for pairs with m_eff = {scales.effective_mass:g}",
                "damping of other pairs scaled by their m_eff / reference m_eff"))
        out += run_setting_notes(scene, integrators.VELOCITY_VERLET.name)
        return out

    def check_scene(self, scene: Scene, mpi_ranks: int | None) -> None:
        mapping.require_mapping(self.name, scene.contact)

    def prepare(self, scene: Scene, state: ParticleState, out: Path, total_steps: int,
                threads: int, mpi_ranks: int | None) -> EngineJob:
        params = self.mapping(scene)
        engine_masses = self._engine_masses(scene, state)
        script = self._input_script(scene, params, total_steps)  # refused before any write
        write_data_file(out / DATA_FILE, scene, state, engine_masses, self.atoms_header)
        input_file = out / "in.lammps"
        write_input_file(input_file, script)
        command = mpi_prefix(mpi_ranks) + [self.executable_path() or self.executable,
                                           "-in", input_file.name, "-log", "none", "-nocite"]
        variant = f"{scene.dimension}d/{scene.contact.law}/{params['pair_style']}"
        return EngineJob(command, input_file, engine_environment(1), ThermoProgress(),
                         is_lammps_error, variant, integrators.VELOCITY_VERLET.name,
                         extra={"scene_ids": np.asarray(state.ids, dtype=np.int64),
                                "engine_masses": engine_masses})

    def _input_script(self, scene: Scene, p: dict[str, Any], total: int) -> str:
        """``in.lammps``: every scene-derived value through :mod:`bagnold.adapters.input_text`,
        the whole script checked line by line by :func:`lammps_script`."""
        dim = scene.dimension
        series, sample, thermo, steps = self._cadence(scene, total)
        style = lammps_word(p["pair_style"], "[contact] law (LAMMPS pair_style)")
        coefficients = " ".join(lammps_number(p[key], f"LAMMPS pair_style {key} (mapped from "
                                                      "[contact])")
                                for key in ("kn", "kt", "gamma_n", "gamma_t", "xmu"))
        dampflag = lammps_integer(p["dampflag"], "LAMMPS dampflag ([contact] "
                                                 "tau_t_over_tau_n)", 0, 1)
        pair = (f"pair_style {style} {coefficients} {dampflag}"
                + (" limit_damping" if p["limit_damping"] else ""))
        disc = " disc" if (dim == 2 and scene.inertia == "disk") else ""
        fmt = "format float %.17g"
        contact_columns = " ".join(f"c_contact_force[{k}]" for k in range(1, 7))
        name = lammps_comment(scene.name, "name")
        lines = [
            f"# bagnold scene {name} on LAMMPS; the paper's constants mapped as in",
            "# summary.json engine_parameters (bagnold.adapters.mapping.lammps_parameters)",
            "units lj",
            "atom_style sphere",
            f"dimension {lammps_integer(dim, 'dimension', 2, 3)}",
            "boundary p p m" if dim == 3 else "boundary p m p",
            "atom_modify map array",
            "comm_modify vel yes",
            f"read_data {DATA_FILE}",
            f"group mobile type {MOBILE_TYPE}",
            f"group fixed type {FIXED_TYPE}",
            f"neighbor {lammps_number(scene.run.skin, '[run] skin')} bin",
            f"neigh_modify delay 0 every 1 check yes exclude type {FIXED_TYPE} {FIXED_TYPE}",
            pair,
            "pair_coeff * *",
            f"timestep {lammps_number(scene.run.dt, '[run] dt')}",
            f"fix integrate mobile nve/sphere{disc}",
            f"fix gravity mobile gravity {self._gravity_words(scene)}",
        ]
        if dim == 2:
            lines.append("fix planar mobile enforce2d")
        lines += [
            "compute contact_force all pair/local fx fy fz p1 p2 p3 cutoff radius",
            "compute contact_ids all property/local patom1 patom2 cutoff radius",
            "thermo_style custom step atoms ke",
            f"thermo {thermo}",
            "thermo_modify lost error norm no flush yes",
        ]
        lines += self._mass_dump_lines(fmt)
        lines += self._dump_and_run_lines(
            series, sample, steps,
            f"c_contact_ids[1] c_contact_ids[2] {contact_columns}", fmt, fmt)
        return lammps_script(lines, LAMMPS_COMMANDS, self.name)

    def _contact_force_columns(self, data: np.ndarray) -> np.ndarray:
        # compute pair/local: fx fy fz = normal force on i (fpair * (r_i - r_j)); p1-p3 the
        # tangential force on i (pair single() extras of gran/*/history)
        return data[:, 2:5] + data[:, 5:8]
