"""LIGGGHTS adapter: ``pair_style gran model hooke/stiffness | hertz/stiffness tangential
history`` (LIGGGHTS-PUBLIC 3.x).

Takes a Scene, writes ``in.liggghts`` and a data file (``atom_style granular``; type 1 mobile,
type 2 fixed), runs ``liggghts`` (or ``mpirun -np N liggghts``) and reads its dumps back with
the LAMMPS family's readers (:mod:`bagnold.adapters.lammps`).

* Coefficients are ``fix property/global ... peratomtypepair 2`` tables, so mobile-fixed
  contacts get their own Hertz size factor (exact for two sizes).
* Linear law with ``absolute_damping on``: gamman_abs = kn tau_n is a force per velocity, as
  the paper's (mass independent); Hertz multiplies gamma by m_eff, so fixed particles carry
  the mobile mass and stay out of the integrator (m_eff = m/2 everywhere).
* LIGGGHTS needs ``newton off`` with shear history and ``communicate single vel yes``.
* 2D scenes run as a one-particle-thick periodic slab in y (motion stays in the x-z plane
  exactly, see docs/adapters.md); LIGGGHTS has no disk inertia, so only ``inertia = "sphere"``
  2D scenes can run.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.adapters import mapping
from bagnold.adapters.base import (
    Deviation,
    EngineJob,
    engine_environment,
    mpi_prefix,
    run_setting_notes,
    unsupported,
)
from bagnold.adapters.input_text import (
    LIGGGHTS_COMMANDS,
    lammps_comment,
    lammps_number,
    lammps_numbers,
    lammps_script,
    lammps_word,
    write_input_file,
)
from bagnold.adapters.lammps import (
    DATA_FILE,
    FIXED_TYPE,
    MOBILE_TYPE,
    LammpsFamilyAdapter,
    ThermoProgress,
    is_lammps_error,
    write_data_file,
)
from bagnold.scene import ParticleState, Scene, integrators, laws

# LIGGGHTS formats a whole dump line at once; %.17g keeps doubles exact.
ATOM_LINE_FORMAT = '"%d' + " %.17g" * 9 + '"'
CONTACT_LINE_FORMAT = '"' + " ".join(["%.17g"] * 5) + '"'


class LiggghtsAdapter(LammpsFamilyAdapter):
    """LIGGGHTS-PUBLIC with the granular model of the paper's two laws."""

    name = "liggghts"
    mpi = True
    executable = "liggghts"
    install_hint = "apt-get install liggghts"
    atoms_header = "Atoms"
    version_arguments = ("-log", "none", "-h")
    version_pattern = r"LIGGGHTS \(Version (.*?)[,)]"
    version_prefix = ""

    def mapping(self, scene: Scene) -> dict[str, Any]:
        return mapping.liggghts_parameters(scene.contact, mapping.particle_scales(scene))

    def deviations(self, scene: Scene) -> list[dict[str, str]]:
        c = scene.contact
        scales = mapping.particle_scales(scene)
        out = [
            Deviation(
                "half-step-velocities", "Eqs 4-5",
                "velocity Verlet evaluates the damping (Eq 5) and the Eq 4 increment with the "
                "half-step velocity v(t + dt/2); the reference engine extrapolates to "
                "v(t + dt) for the damping",
                "second order in dt: restitution within 1e-5 of the reference engine's at "
                "dt = 1e-4 (both 2.4e-3 above the closed form, 6e-4 at dt = 5e-5)",
            ),
            Deviation(
                "contact-output-recomputed", "Eqs 5-6 (output)",
                "per-contact forces in snapshots come from compute pair/gran/local, which "
                "re-evaluates the pair forces at output time",
                "differs by the change of the damping term over half a step: O(a dt) relative",
            ),
        ]
        if c.has_friction:
            out.append(Deviation(
                "history-projection", "Eq 4",
                "the shear displacement is incremented, then projected onto the current "
                "tangent plane without restoring its length (the paper's rigid rotation "
                "keeps |u_t|)",
                "|u_t| shrinks by (rotation angle per step)^2/2 per step: negligible at "
                "dt = 1e-4"))
        if c.has_friction and c.tau_t > 0:
            out.append(Deviation(
                "coulomb-elastic-force", "Eq 6",
                "the Coulomb test compares the elastic part kt u_t (not the total F_t) with "
                "mu |F_n|, and the tangential damping is dropped while the contact slides",
                "sliding contacts lose the kt tau_t v_t term; sticking ones are exact"))
        if scene.dimension == 2:
            out.append(Deviation(
                "planar-slab", "Eq 7 (2D geometry)",
                "2D runs as a periodic slab one particle thick in y with spheres "
                "(I = m d^2/10); motion stays in the x-z plane exactly",
                "none for inertia = 'sphere' scenes (the only 2D scenes LIGGGHTS accepts)"))
        if c.force_law is laws.HERTZ and len(scales.base_effective_diameters()) > 1:
            out.append(Deviation(
                "hertz-size-factor-two-sizes", "Eqs 5-6 (f = sqrt(delta/d_eff))",
                "per type pair coefficients are exact for one fixed-particle size; other "
                "fixed sizes use the first one's factor",
                "forces at those contacts scaled by the ratio of effective diameters"))
        if not scales.uniform_mobile and c.force_law is laws.HERTZ:
            out.append(Deviation(
                "single-effective-mass-damping", "Eq 5",
                "hertz/stiffness damps per effective mass: exact only for pairs with m_eff = "
                f"{scales.effective_mass:g}",
                "damping of other pairs scaled by their m_eff / reference m_eff"))
        if not scales.uniform_mobile:
            out.append(Deviation(
                "mobile-sizes-one-type", "Eqs 5-6",
                "all mobile particles share type 1: per-pair Hertz factors are those of the "
                f"most common mobile diameter {scales.mobile_diameter:g}",
                "forces between other sizes scaled by the ratio of effective diameters"))
        out += run_setting_notes(scene, integrators.VELOCITY_VERLET.name)
        return [d.to_dict() for d in out]

    def check_scene(self, scene: Scene, mpi_ranks: int | None) -> None:
        mapping.require_mapping(self.name, scene.contact)
        if scene.dimension == 2 and scene.inertia != "sphere":
            raise unsupported("inertia", scene.inertia, self.name,
                              "LIGGGHTS integrates spheres only (I = m d^2/10); set inertia = "
                              "'sphere' or run 2D disks on lammps or yade")

    def _slab_scene(self, scene: Scene) -> Scene:
        """A 2D scene's geometry as a 3D periodic slab: y period long enough that a particle
        never touches its own image."""
        if scene.dimension == 3:
            return scene
        d_max = scene.max_diameter()
        ly = max(3.0 * d_max, 2.0 * (d_max + scene.run.skin) + 0.5)
        return replace(scene, dimension=3, box=replace(scene.box, ly=ly))

    def prepare(self, scene: Scene, state: ParticleState, out: Path, total_steps: int,
                threads: int, mpi_ranks: int | None) -> EngineJob:
        params = self.mapping(scene)
        engine_scene = self._slab_scene(scene)
        engine_masses = self._engine_masses(scene, state)
        slab_state = state
        if scene.dimension == 2:
            slab_state = ParticleState(state.ids, state.positions.copy(),
                                       state.velocities, state.angular_velocities,
                                       state.diameters, state.fixed)
            slab_state.positions[:, 1] = 0.5 * engine_scene.box.ly
        script = self._input_script(engine_scene, scene, params, total_steps)
        write_data_file(out / DATA_FILE, engine_scene, slab_state, engine_masses,
                        self.atoms_header)
        input_file = out / "in.liggghts"
        write_input_file(input_file, script)
        command = mpi_prefix(mpi_ranks) + [self.executable_path() or self.executable,
                                           "-in", input_file.name, "-log", "none", "-nocite"]
        variant = f"{scene.dimension}d/{scene.contact.law}/gran model {params['model']}"
        return EngineJob(command, input_file, engine_environment(1), ThermoProgress(),
                         is_lammps_error, variant, integrators.VELOCITY_VERLET.name,
                         extra={"scene_ids": np.asarray(state.ids, dtype=np.int64),
                                "engine_masses": engine_masses, "axes_dimension": 3,
                                "slab_y": (0.5 * engine_scene.box.ly
                                           if scene.dimension == 2 else None)})

    def read_output(self, job: EngineJob, scene: Scene, out: Path):  # type: ignore[override]
        series, sample, contacts = super().read_output(job, scene, out)
        slab_y = job.extra.get("slab_y")
        if slab_y is None:
            return series, sample, contacts

        def flatten(frames):  # the slab's y back to the paper's y = 0
            for frame in frames:
                frame.positions[:, 1] -= slab_y
                yield frame

        return flatten(series), flatten(sample), contacts

    def _input_script(self, engine_scene: Scene, scene: Scene, p: dict[str, Any],
                      total: int) -> str:
        """``in.liggghts``: every scene-derived value through
        :mod:`bagnold.adapters.input_text`, the whole script checked by :func:`lammps_script`
        (LIGGGHTS parses its input as LAMMPS does)."""
        series, sample, thermo, steps = self._cadence(scene, total)

        def table(name: str, values: list[float]) -> str:
            # the property name is a fixed LIGGGHTS word, checked as one all the same
            name = lammps_word(name, "LIGGGHTS property/global name")
            numbers = " ".join(lammps_numbers(values, f"LIGGGHTS {name} (mapped from "
                                                      "[contact])"))
            return f"fix coeff_{name} all property/global {name} peratomtypepair 2 {numbers}"

        damping_names = (("gamman_abs", "gammat_abs") if p["absolute_damping"]
                         else ("gamman", "gammat"))
        on_off = {True: "on", False: "off"}
        model_options = [f"tangential_damping {on_off[p['tangential_damping']]}",
                         f"limitForce {on_off[p['limitForce']]}"]
        if p["model"] == "hooke/stiffness":
            model_options.insert(0, "absolute_damping on")
        model = lammps_word(p["model"], "[contact] law (LIGGGHTS gran model)")
        name = lammps_comment(scene.name, "name")
        lines = [
            f"# bagnold scene {name} on LIGGGHTS; the paper's constants mapped as in",
            "# summary.json engine_parameters (bagnold.adapters.mapping.liggghts_parameters)",
            "units lj",
            "atom_style granular",
            "atom_modify map array",
            "boundary p p m",
            "newton off",
            "communicate single vel yes",
            f"read_data {DATA_FILE}",
            f"group mobile type {MOBILE_TYPE}",
            f"group fixed type {FIXED_TYPE}",
            f"neighbor {lammps_number(scene.run.skin, '[run] skin')} bin",
            f"neigh_modify delay 0 every 1 check yes exclude type {FIXED_TYPE} {FIXED_TYPE}",
            table("kn", p["kn"]),
            table("kt", p["kt"]),
            table(damping_names[0], p[damping_names[0]]),
            table(damping_names[1], p[damping_names[1]]),
            table("coefficientFriction", p["coefficientFriction"]),
            f"pair_style gran model {model} tangential history " + " ".join(model_options),
            "pair_coeff * *",
            f"timestep {lammps_number(scene.run.dt, '[run] dt')}",
            "fix integrate mobile nve/sphere",
            f"fix gravity mobile gravity {self._gravity_words(engine_scene)}",
            "compute contacts all pair/gran/local id force",
            "thermo_style custom step atoms ke",
            f"thermo {thermo}",
            "thermo_modify lost error norm no",
        ]
        lines += self._mass_dump_lines('format "%d %.17g"')
        lines += self._dump_and_run_lines(
            series, sample, steps,
            "c_contacts[1] c_contacts[2] c_contacts[4] c_contacts[5] c_contacts[6]",
            f"format {ATOM_LINE_FORMAT}", f"format {CONTACT_LINE_FORMAT}")
        return lammps_script(lines, LIGGGHTS_COMMANDS, self.name)

    def _contact_force_columns(self, data: np.ndarray) -> np.ndarray:
        # compute pair/gran/local: id1 id2 [periodic flag skipped] then the force on id1
        return data[:, 2:5]
