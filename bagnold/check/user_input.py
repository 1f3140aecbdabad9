"""``bagnold check --input FILE``: the check suite at the contact model and time step of a
user's own LAMMPS or LIGGGHTS input script.

Contract: :func:`read_check_input` reads the script with the reader of ``bagnold import``
(:func:`bagnold.interop.lammps_input.read_source_model`, :func:`~bagnold.interop.
lammps_input.scene_values`: the text is data, nothing in it is executed, no file it names is
opened) and returns an :class:`InputSetup`: the law and its constants (kn, kt, gamma_n,
gamma_t, mu, dampflag / limit_damping, through the adapters' mapping inverted and checked
forward), dt, gravity, each with the line it came from (:class:`Origin`). Whatever it cannot
map it refuses with :class:`CheckInputError`, naming the file, line number and text: an
unknown or missing ``pair_style``, a missing ``timestep``, a ``fix wall/gran`` that is not the
pair law at a wall, a fix that changes the forces or the integration, the model or dt
changing between two ``run`` commands, units other than ``lj``, masses other than m = 1 for
d = 1, and commands that make the script's flow unknown without running it (``include``,
``jump``, ``if`` ...).

Two questions, two kinds of case (:func:`input_groups`):

* *Is the engine right?* The invariant suite (impacts against the oracle of Eqs 1-7 with the
  deviations the adapter lists for that law and those constants, the clouds' conservation
  laws, missed contacts, determinism; the dense piles in ``full``) runs on the engine with
  *the user's* constants and dt, plus a case that reads back the engine input the check
  wrote and compares its law, constants and dt with the user's. These pass when the engine
  does what the user's script says.
* *Is the script the paper's law?* The ``paper conformance`` group (no engine run) compares
  the user's constants with the paper's Table I (kn, kt/kn, the restitution their damping
  gives, tangential damping, mu, an unclamped Eq 5), their dt with the accuracy study's
  recommendation, and g with 1. A script whose damping was changed fails here, and only
  here: the engine still obeys its script.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bagnold.check import cases
from bagnold.check.cases import CaseResult, Setting
from bagnold.scene import laws
from bagnold.scene.model import Contact

INPUT_ENGINES = ("lammps", "liggghts")
MAX_INPUT_BYTES = 4 * 1024 * 1024  # an input script, not a data file
# Commands whose effect cannot be known without running the script: the reader reads a
# script straight through, once, as data.
FLOW_COMMANDS = {
    "include": "the included file is not read (bagnold reads the one script it is given)",
    "jump": "a jump makes the script's order of commands depend on running it",
    "label": "a label is the target of a jump: the commands may run more than once",
    "next": "next advances a loop variable: the commands may run more than once",
    "if": "a conditional command: which branch runs is only known when the script runs",
    "python": "python code in the script is never run by bagnold",
    "shell": "shell commands in the script are never run by bagnold",
    "clear": "clear resets the model part way through the script",
}
# Fixes that add or remove grains, or only store or print: outside the contact model the
# check runs (noted, not refused).
OUTSIDE_CONTACT_MODEL = frozenset({
    "pour", "deposit", "evaporate", "insert/pack", "insert/stream", "insert/rate/region",
    "particletemplate/sphere", "particledistribution/discrete", "property/atom",
    "wall/reflect", "store/force", "ave/euler", "momentum"})
WALL_STYLES = ("wall/gran", "wall/gran/region")
# Relative agreement with Table I that counts as "the paper's constant": a script that writes
# the constants to 5 significant digits (kt = 57143 for 2/7 x 2e5) passes.
TABLE_I_RELATIVE = 1e-4
# The accuracy study's recommended dt (README "Accuracy", bagnold.studies.accuracy
# ``recommended_by_trend``: restitution within 1 %, bulk phi within 0.002, velocity Verlet,
# Table I kn), measured for the paper's two systems: 2D linear and 3D Hertz; per engine where
# the study ran it (LAMMPS), else the reference engine's (the tighter).
RECOMMENDED_DT: dict[tuple[str, str], float] = {
    ("reference", laws.LINEAR.name): 1e-4, ("reference", laws.HERTZ.name): 4e-4,
    ("lammps", laws.LINEAR.name): 2e-4, ("lammps", laws.HERTZ.name): 8e-4,
}
SPHERE_VOLUME_D1 = math.pi / 6.0  # volume of a sphere of d = 1: set density -> mass
DISC_AREA_D1 = math.pi / 4.0  # set density/disc (2D): area of a disk of d = 1
PAPER_REFERENCE = "the paper's Table I"


class CheckInputError(ValueError):
    """An input script that ``bagnold check --input`` cannot map (names file, line, text)."""


@dataclass(frozen=True)
class Origin:
    """Where one value of the check came from: ``key`` (a scene quantity: kn, tau_n, dt ...),
    ``value`` (in bagnold's terms), ``engine_value`` (the user's words for it, e.g.
    ``gamma_n = 33.5``), ``source`` (``FILE:LINE``) and ``line`` (its text as written)."""

    key: str
    value: Any
    engine_value: str
    source: str
    line: str

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "value": self.value, "engine_value": self.engine_value,
                "source": self.source, "line": self.line}

    def describe(self) -> str:
        value = f"{self.value:.10g}" if isinstance(self.value, float) else str(self.value)
        return f"{self.key} = {value} <- {self.engine_value}, {self.source}: {self.line!r}"


@dataclass
class InputSetup:
    """What a user's input script gives the check: the engine family it is written for, its
    dimension, the contact law and constants, dt, gravity (None: no ``fix gravity``), where
    each came from (``origins``), and notes (what is assumed or left out)."""

    path: str
    engine: str
    dimension: int
    contact: Contact
    dt: float
    gravity: dict[str, float] | None
    origins: list[Origin] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    allow_large_dt: bool = False
    pair_style: str = ""
    paper_conformance: bool = True  # False: the engine's cases only (a script off Table I)

    def setting(self) -> Setting:
        c = self.contact
        changes = {"kn": c.kn, "kt_over_kn": c.kt_over_kn, "tau_n": c.tau_n,
                   "tau_t_over_tau_n": c.tau_t_over_tau_n, "mu": c.mu,
                   "clamp_attractive": c.clamp_attractive}
        run_changes = {"allow_large_dt": True} if self.allow_large_dt else {}
        return Setting(tuple(sorted(changes.items())), self.dt,
                       tuple(sorted(run_changes.items())))

    def origin(self, key: str) -> Origin | None:
        return next((o for o in self.origins if o.key == key), None)

    def where(self, key: str) -> str:
        o = self.origin(key)
        return f"{o.engine_value} ({o.source})" if o else "not in your input"

    def to_dict(self) -> dict[str, Any]:
        c = self.contact
        return {"file": self.path, "engine": self.engine, "dimension": self.dimension,
                "law": c.law, "contact": {"kn": c.kn, "kt_over_kn": c.kt_over_kn,
                                          "tau_n": c.tau_n,
                                          "tau_t_over_tau_n": c.tau_t_over_tau_n,
                                          "mu": c.mu, "clamp_attractive": c.clamp_attractive},
                "dt": self.dt, "gravity": self.gravity, "pair_style": self.pair_style,
                "origins": [o.to_dict() for o in self.origins], "notes": list(self.notes),
                "allow_large_dt": self.allow_large_dt,
                "paper_conformance": self.paper_conformance}


# ---- reading ---------------------------------------------------------------------------------
class _Lines:
    """The script's lines as written, to quote a command by its line number."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = str(path)
        self.raw = text.splitlines()

    def text(self, number: int) -> str:
        return self.raw[number - 1].strip() if 0 < number <= len(self.raw) else ""

    def quote(self, command: Any) -> tuple[str, str]:
        """(``FILE:LINE``, the line as written) of a reader :class:`Command`."""
        file, _, number = command.source.rpartition(":")
        line = self.text(int(number)) if number.isdigit() else ""
        if not line or " ".join(line.split()) == command.text:
            line = line or command.text
        elif "$" in line:  # a substituted line: what the reader made of it too
            line = f"{line} (read as {command.text})"
        return command.source, line

    def refuse(self, command: Any, why: str) -> CheckInputError:
        source, line = self.quote(command)
        return CheckInputError(f"{source}: {line!r}: {why}")


def read_check_input(path: str | Path, engine: str,
                     variables: dict[str, str] | None = None) -> InputSetup:
    """The contact model and dt of the input script ``path`` for ``engine`` (``lammps`` or
    ``liggghts``), with ``variables`` as lmp's ``-var NAME VALUE``; raises
    :class:`CheckInputError` naming the line of what it cannot map."""
    from bagnold.interop.lammps_input import InputError, read_source_model

    if engine not in INPUT_ENGINES:
        raise CheckInputError(f"--input reads a LAMMPS or LIGGGHTS input script: use --engine "
                              f"{' or '.join(INPUT_ENGINES)} (not {engine!r})")
    path = Path(path)
    try:
        size = path.stat().st_size
        if not path.is_file():
            raise CheckInputError(f"{path}: not a file")
        if size > MAX_INPUT_BYTES:
            raise CheckInputError(f"{path}: {size} bytes; an input script is at most "
                                  f"{MAX_INPUT_BYTES} bytes here (is it a data file?)")
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise CheckInputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    lines = _Lines(path, text)
    _refuse_flow_commands(path, text)
    try:
        model = read_source_model(input_file=path, variables=variables)
    except InputError as exc:
        raise CheckInputError(str(exc)) from None
    notes: list[str] = []
    running = _check_one_model(model, lines, notes)
    final = replace(model, **running.model) if running is not None else model
    family = _engine_family(final, path, lines)
    if family != engine:
        raise lines.refuse(final.pair_style, (
            f"this is {_FAMILY_NAMES[family]}'s pair_style syntax; check it with "
            f"--engine {family}"))
    return _setup(final, model, engine, path, lines, notes)


_FAMILY_NAMES = {"lammps": "LAMMPS", "liggghts": "LIGGGHTS"}


def _refuse_flow_commands(path: Path, text: str) -> None:
    from bagnold.interop.lammps_input import _logical_lines

    for number, line in _logical_lines(text):
        words = line.split()
        if words and words[0] in FLOW_COMMANDS:
            raw = text.splitlines()[number - 1].strip()
            raise CheckInputError(
                f"{path}:{number}: {raw!r}: {FLOW_COMMANDS[words[0]]}; give bagnold check "
                "the commands of one run in one file (variables with --var NAME VALUE)")


def _engine_family(model: Any, path: Path, lines: _Lines) -> str:
    style = model.pair_style
    if style is None:
        raise CheckInputError(f"{path}: no pair_style command: the contact model is read from "
                              "it (LAMMPS gran/hooke/history or gran/hertz/history, LIGGGHTS "
                              "gran model hooke/stiffness or hertz/stiffness)")
    return "liggghts" if style.words[1:2] == ["gran"] else "lammps"


def _running_segments(model: Any) -> list[Any]:
    return [seg for seg in model.segments if seg.first_step is None or seg.last_step is None
            or seg.last_step > seg.first_step]


def _contact_commands(snapshot: dict[str, Any]) -> list[Any]:
    """The commands of a run's model that decide its contact law and dt."""
    found = [snapshot[k] for k in ("units", "dimension", "pair_style", "timestep")
             if snapshot[k] is not None]
    found += list(snapshot["pair_coeffs"]) + list(snapshot["sets"])
    found += [c for _, c in sorted(snapshot["fixes"].items())
              if len(c.words) > 3 and c.words[3] in (*WALL_STYLES, "property/global")]
    return found


def _check_one_model(model: Any, lines: _Lines, notes: list[str]) -> Any:
    """The last ``run`` with steps (None: no run); refuses a contact model or dt that changes
    between two runs, naming the command that changed it."""
    running = _running_segments(model)
    if not running:
        return model.segments[-1] if model.segments else None
    base = running[0]
    base_texts = [c.text for c in _contact_commands(base.model)]
    for seg in running[1:]:
        commands = _contact_commands(seg.model)
        texts = [c.text for c in commands]
        if texts == base_texts:
            continue
        added = [c for c in commands if c.text not in base_texts]
        removed = [c for c in _contact_commands(base.model) if c.text not in texts]
        run_source, run_line = lines.quote(seg.command)
        first_source, first_line = lines.quote(base.command)
        change = "holds for" if added else "no longer holds for"
        raise lines.refuse((added or removed)[0], (
            f"the contact model or dt changes between runs: this command {change} "
            f"{run_line!r} ({run_source}), not for {first_line!r} ({first_source}); bagnold "
            "checks one contact model and dt: give it the script of one run"))
    gravities = {tuple(c.text for c in seg.model["fixes"].values()
                       if len(c.words) > 3 and c.words[3] == "gravity") for seg in running}
    if len(gravities) > 1:
        notes.append("gravity changes between the runs (a pour, then a tilt): the "
                     "conformance group reads the last run's")
    return running[-1]


def _setup(model: Any, whole: Any, engine: str, path: Path, lines: _Lines,
           notes: list[str]) -> InputSetup:
    from bagnold.interop.lammps_input import InputError, scene_values

    style = model.pair_style
    if model.units is not None and model.units.words[1:2] != ["lj"]:
        raise lines.refuse(model.units, "bagnold reads the constants in reduced units "
                                        "(units lj: d = m = g = 1), as the paper states them")
    dimension = 3
    if model.dimension is not None:
        word = model.dimension.words[1] if len(model.dimension.words) > 1 else ""
        if word not in ("2", "3"):
            raise lines.refuse(model.dimension, "dimension must be 2 or 3")
        dimension = int(word)
    if model.timestep is None:
        raise CheckInputError(f"{path}: no timestep command: the check runs your dt (without "
                              "one LAMMPS runs its default, 0.005 in units lj)")
    _check_masses(model, lines, dimension)
    try:
        values = scene_values(model, dimension, 1.0)
    except InputError as exc:
        raise CheckInputError(str(exc)) from None
    if "law" in values.unknown:
        reason = values.unknown["law"]
        prefix = f"{style.text!r} ({style.source}): "
        raise lines.refuse(style, reason[len(prefix):] if reason.startswith(prefix)
                           else reason)
    if not model.pair_coeffs:
        raise lines.refuse(style, "no pair_coeff command follows it (LAMMPS stops with 'All "
                                  "pair coeffs are not set')")
    for coeff in model.pair_coeffs:
        if len(coeff.words) != 3:
            raise lines.refuse(coeff, "the granular pair styles take no coefficients in "
                                      "pair_coeff (pair_coeff I J only)")
    if "dt" in values.unknown:
        raise lines.refuse(model.timestep, values.unknown["dt"])
    dt = float(values.known["dt"])
    if not dt > 0:
        raise lines.refuse(model.timestep, "the time step must be > 0")
    contact = Contact(**{k: values.known[k] for k in (
        "law", "kn", "kt_over_kn", "tau_n", "tau_t_over_tau_n", "mu", "clamp_attractive")})
    gravity = _gravity(model, values, lines, notes)
    origins = _origins(model, engine, contact, dt, gravity, lines)
    _check_fixes(model, whole, engine, contact, dimension, lines, notes)
    notes.extend(values.assumptions)
    notes.append("the grains' diameter and mass are taken as d = m = 1 (reduced units; "
                 "a data file or create_atoms is not read)")
    notes.append("the check runs bagnold's own scenes (3D impacts, clouds and, in the full "
                 "suite, dense piles) with your contact model and dt, not your geometry, "
                 "particles or walls")
    if dimension == 2:
        notes.append("your input is 2D: the contact law is the same for the check's 3D "
                     "spheres (m = 1 for d = 1 in both, so your gamma_n means the same)")
    paper = {laws.LINEAR.name: 2, laws.HERTZ.name: 3}.get(contact.law)
    if paper is not None and paper != dimension:
        notes.append(f"the paper ran the {contact.law} law in {paper}D; Table I's constants "
                     f"of the {contact.law} law are the conformance group's reference")
    setup = InputSetup(str(path), engine, dimension, contact, dt, gravity, origins, notes,
                       pair_style=style.text)
    setup.allow_large_dt = _above_dt_guard(setup, style, lines)
    if setup.allow_large_dt:
        notes.append(f"dt = {dt:g} is above bagnold's dt guard for these constants "
                     "(bagnold.scene.stability): the check runs it anyway, as your engine "
                     "does")
    return setup


def _check_masses(model: Any, lines: _Lines, dimension: int) -> None:
    for command in model.sets:
        words = command.words
        for key, size in (("density", SPHERE_VOLUME_D1), ("density/disc", DISC_AREA_D1)):
            if key in words and words.index(key) + 1 < len(words):
                try:
                    density = float(words[words.index(key) + 1])
                except ValueError:
                    raise lines.refuse(command, f"{key} is not a number") from None
                mass = density * size
                if not math.isclose(mass, 1.0, rel_tol=1e-6):
                    raise lines.refuse(command, (
                        f"grains of d = 1 get mass {mass:.6g}; bagnold reads the constants "
                        "in reduced units, m = 1 for d = 1 (density 6/pi, or 4/pi with "
                        "density/disc): LAMMPS damps per effective mass, so gamma_n means "
                        "another tau_n at another mass"))
        if "mass" in words and words.index("mass") + 1 < len(words):
            try:
                mass = float(words[words.index("mass") + 1])
            except ValueError:
                raise lines.refuse(command, "mass is not a number") from None
            if not math.isclose(mass, 1.0, rel_tol=1e-6):
                raise lines.refuse(command, f"mass {mass:g}: bagnold reads the constants in "
                                            "reduced units, m = 1 for d = 1")


def _gravity(model: Any, values: Any, lines: _Lines, notes: list[str]
             ) -> dict[str, float] | None:
    fixes = model.fixes_of("gravity")
    if not fixes:
        notes.append("no fix gravity: the paper's flows are driven by gravity g = 1 "
                     "(the conformance group fails its gravity case)")
        return None
    if "g" not in values.known:
        fix = fixes[-1]
        reason = values.unknown.get("gravity", "")
        prefix = f"{fix.text!r} ({fix.source}): "
        raise lines.refuse(fix, (reason[len(prefix):] if reason.startswith(prefix)
                                 else reason) or "cannot be read")
    return {"g": float(values.known["g"]), "tilt_deg": float(values.known["tilt_deg"])}


def _pair_words(style: Any) -> dict[str, str]:
    names = ("kn", "kt", "gamma_n", "gamma_t", "xmu", "dampflag")
    return dict(zip(names, style.words[2:8]))


def _origins(model: Any, engine: str, contact: Contact, dt: float,
             gravity: dict[str, float] | None, lines: _Lines) -> list[Origin]:
    style = model.pair_style
    out: list[Origin] = []

    def add(key: str, value: Any, engine_value: str, command: Any) -> None:
        source, line = lines.quote(command)
        out.append(Origin(key, value, engine_value, source, line))

    add("law", contact.law, f"pair_style {' '.join(style.words[1:2] + style.words[2:4])}"
        if engine == "liggghts" else f"pair_style {style.words[1]}", style)
    if engine == "lammps":
        words = _pair_words(style)
        kt = words.get("kt", "")
        gamma_t = words.get("gamma_t", "")
        add("kn", contact.kn, f"kn = {words.get('kn')}", style)
        add("kt_over_kn", contact.kt_over_kn,
            f"kt = {kt}" + (" (LAMMPS: 2/7 kn)" if kt == "NULL" else ""), style)
        add("tau_n", contact.tau_n, f"gamma_n = {words.get('gamma_n')}", style)
        add("tau_t_over_tau_n", contact.tau_t_over_tau_n,
            f"gamma_t = {gamma_t}" + (" (LAMMPS: gamma_n/2)" if gamma_t == "NULL" else "")
            + f", dampflag = {words.get('dampflag')}", style)
        add("mu", contact.mu, f"xmu = {words.get('xmu')}", style)
        add("clamp_attractive", contact.clamp_attractive,
            "limit_damping" if contact.clamp_attractive else "no limit_damping", style)
    else:
        tables = {f.words[4]: f for f in model.fixes_of("property/global") if len(f.words) > 4}

        def table(key: str, names: tuple[str, ...], value: Any) -> None:
            name = next((n for n in names if n in tables), None)
            if name is None:
                add(key, value, f"{names[0]} (not given: 0)", style)
                return
            fix = tables[name]
            first = fix.words[7] if len(fix.words) > 7 and fix.words[5] == "peratomtypepair" \
                else (fix.words[6] if len(fix.words) > 6 else "?")
            add(key, value, f"{name} = {first} (type pair 1 1)", fix)

        table("kn", ("kn",), contact.kn)
        table("kt_over_kn", ("kt",), contact.kt_over_kn)
        table("tau_n", ("gamman_abs", "gamman"), contact.tau_n)
        table("tau_t_over_tau_n", ("gammat_abs", "gammat"), contact.tau_t_over_tau_n)
        table("mu", ("coefficientFriction",), contact.mu)
        add("clamp_attractive", contact.clamp_attractive,
            "limitForce on" if contact.clamp_attractive else "limitForce off", style)
    add("dt", dt, f"timestep {model.timestep.words[1]}", model.timestep)
    if gravity is not None:
        fix = model.fixes_of("gravity")[-1]
        add("g", gravity["g"], f"fix gravity magnitude {fix.words[4]}", fix)
        add("tilt_deg", gravity["tilt_deg"], "fix gravity direction", fix)
    return out


def _above_dt_guard(setup: InputSetup, style: Any, lines: _Lines) -> bool:
    """Whether dt is above bagnold's dt guard at these constants (the check then runs it
    anyway, as the user's engine does); constants a scene refuses are refused here."""
    from bagnold.scene.model import SceneError

    try:
        scene = cases.impact_scene(setup.contact.law, cases.IMPACTS[:1], setup.dt,
                                   dict(setup.setting().contact_changes),
                                   {"allow_large_dt": True})
    except SceneError as exc:
        raise lines.refuse(style, f"bagnold's scenes refuse these constants: {exc}") from None
    return setup.dt > scene.time_step_bound(1.0).dt_max


# ---- fixes -----------------------------------------------------------------------------------
def _check_fixes(model: Any, whole: Any, engine: str, contact: Contact, dimension: int,
                 lines: _Lines, notes: list[str]) -> None:
    """Every fix of every run (and of the script's end): passive, gravity, tables, a wall of
    the pair law, or outside the contact model (noted); anything else is refused."""
    from bagnold.interop.lammps_input import PASSIVE_FIXES

    seen: dict[str, Any] = {}
    for seg in whole.segments:
        for fix in seg.model["fixes"].values():
            seen.setdefault(fix.source, fix)
    for fix in model.fixes.values():
        seen.setdefault(fix.source, fix)
    for fix in seen.values():
        style = fix.words[3]
        if style in PASSIVE_FIXES or style in ("gravity", "property/global"):
            continue
        if style in WALL_STYLES:
            note = (_lammps_wall(fix, model, contact, lines) if engine == "lammps"
                    else _liggghts_wall(fix, model, contact, lines))
            notes.append(note)
        elif style in OUTSIDE_CONTACT_MODEL:
            source, line = lines.quote(fix)
            notes.append(f"{source}: {line!r}: adds, removes or stores grains or forces "
                         "without changing the contact law; not checked")
        elif style == "freeze":
            raise lines.refuse(fix, (
                "frozen grains make LAMMPS damp their contacts with m_eff = m, twice the "
                "paper's kn tau_n at the same gamma_n; leave the base out of the integrator "
                "instead (fix nve/sphere on the flowing group only), as bagnold's adapter "
                "does"))
        else:
            raise lines.refuse(fix, (
                f"fix {style} is not one bagnold maps: it may add forces or change the "
                "integration (bagnold maps nve/sphere, gravity, enforce2d, a wall/gran of "
                "the pair law, and fixes that only observe), so a check of your pair_style "
                "would not be a check of your run"))


def _wall_scales(dimension: int) -> Any:
    from bagnold.adapters import mapping

    return mapping.ParticleScales(dimension=dimension,
                                  inertia="disk" if dimension == 2 else "sphere",
                                  mobile_diameters=(1.0,), fixed_diameters=(1.0,),
                                  mobile_diameter=1.0)


def wall_coefficients(contact: Contact) -> dict[str, float]:
    """The LAMMPS ``wall/gran`` coefficients that make a flat wall the law of ``contact``
    (Eqs 5-6, its constants) against an immovable flat body, for grains of d = m = 1.

    LAMMPS damps a wall contact with m_eff = m (the grain's own mass), so gamma = kn tau / m
    where a pair of grains (m_eff = m/2) has kn tau / (m/2); its Hertz factor at a flat wall
    is sqrt(delta R) (R = d/2), and the paper's f = sqrt(delta/d_eff) with d_eff = 2 d1 d2 /
    (d1 + d2) -> 2d as the wall's d2 -> infinity, so the factor is hertz_scale(2d) = 1 where a
    pair of grains needs 2 (:func:`bagnold.adapters.mapping.hertz_scale`)."""
    from bagnold.adapters import mapping

    law = laws.get(contact.law)
    hertz = law is laws.HERTZ
    factor = mapping.hertz_scale(2.0) if hertz else 1.0
    mass = 1.0
    return {"kn": contact.kn * factor, "kt": contact.kt * factor,
            "gamma_n": contact.kn * contact.tau_n / mass * factor,
            "gamma_t": contact.kt * contact.tau_t / mass * factor,
            "xmu": contact.mu if contact.has_friction else 0.0,
            "dampflag": 1.0 if contact.tau_t > 0 else 0.0}


_LAMMPS_WALL_MODELS = ("hooke", "hooke/history", "hertz/history", "granular")


def _lammps_wall(fix: Any, model: Any, contact: Contact, lines: _Lines) -> str:
    words = fix.words
    if words[3] != "wall/gran":
        raise lines.refuse(fix, f"fix {words[3]}: a wall of a region (curved or moving); "
                                "bagnold maps flat wall/gran planes of the pair law only")
    args = words[4:]
    pair_style = model.pair_style.words[1]
    if args and args[0] in _LAMMPS_WALL_MODELS:
        wall_style, args = f"gran/{args[0]}", args[1:]
    else:  # the syntax of LAMMPS before 2019: the wall takes the pair style's model
        wall_style = pair_style
    if wall_style != pair_style:
        raise lines.refuse(fix, (
            f"the wall's contact model {wall_style.removeprefix('gran/')} is not your "
            f"pair_style's {pair_style}: bagnold checks one contact law"))
    if len(args) > 6 and args[6] not in ("xplane", "yplane", "zplane"):
        raise lines.refuse(fix, f"wall {args[6]}: bagnold maps flat walls (xplane, yplane, "
                                "zplane) only")
    if len(args) < 9:
        raise lines.refuse(fix, "needs kn kt gamma_n gamma_t xmu dampflag and a wall "
                                "(xplane, yplane or zplane lo hi)")
    names = ("kn", "kt", "gamma_n", "gamma_t", "xmu", "dampflag")
    raw = dict(zip(names, args[:6]))
    theirs: dict[str, float] = {}
    for name in names:
        word = raw[name]
        if word == "NULL" and name in ("kt", "gamma_t"):
            continue
        try:
            theirs[name] = float(word)
        except ValueError:
            raise lines.refuse(fix, f"{name} = {word!r} is not a number") from None
    theirs.setdefault("kt", 2.0 / 7.0 * theirs["kn"])
    theirs.setdefault("gamma_t", 0.5 * theirs["gamma_n"])
    if not theirs["dampflag"]:
        theirs["gamma_t"] = 0.0
    extra = [w for w in args[9:] if w != "contacts"]
    if extra:
        raise lines.refuse(fix, f"{extra[0]}: a moving or heated wall; bagnold maps a fixed "
                                "flat wall only")
    wanted = wall_coefficients(contact)
    wrong = [name for name in names
             if not math.isclose(theirs[name], wanted[name], rel_tol=1e-9, abs_tol=1e-300)]
    if wrong:
        detail = ", ".join(f"{n} = {theirs[n]:.10g} where the law needs {wanted[n]:.10g}"
                           for n in wrong)
        raise lines.refuse(fix, (
            f"this wall is not your pair law at a wall ({detail}): LAMMPS damps a wall "
            "contact with the grain's own mass (m_eff = m, twice a pair's) and its Hertz "
            "factor at a flat wall is sqrt(delta d/2); a wall of other constants is a second "
            "contact model, which bagnold does not check"))
    source, line = lines.quote(fix)
    return (f"{source}: {line!r}: a flat wall of your pair law (the same Eqs 5-6 and "
            "constants against an immovable body); the check's engine runs have no walls")


def _option(words: list[str], key: str) -> str | None:
    return words[words.index(key) + 1] if key in words[:-1] else None


_LIGGGHTS_OPTIONS = ("model", "tangential", "absolute_damping", "tangential_damping",
                     "limitForce")


def _liggghts_wall(fix: Any, model: Any, contact: Contact, lines: _Lines) -> str:
    words = fix.words
    pair = model.pair_style.words
    if words[3] != "wall/gran":
        raise lines.refuse(fix, f"fix {words[3]}: bagnold maps flat wall/gran primitives of "
                                "the pair law only")
    for key in _LIGGGHTS_OPTIONS:
        if _option(words, key) != _option(pair, key):
            raise lines.refuse(fix, (
                f"{key} {_option(words, key) or '(not given)'} at the wall, "
                f"{_option(pair, key) or '(not given)'} in your pair_style: bagnold checks "
                "one contact law"))
    if "primitive" not in words or not any(p in words for p in ("xplane", "yplane",
                                                                 "zplane")):
        raise lines.refuse(fix, "bagnold maps flat primitive walls (xplane, yplane, zplane) "
                                "only, not meshes or cylinders")
    if any(k in words for k in ("shear", "wiggle", "temperature")):
        raise lines.refuse(fix, "a moving or heated wall; bagnold maps a fixed flat wall only")
    wall_type = _option(words, "type")
    if wall_type is None or not wall_type.isdigit():
        raise lines.refuse(fix, "no wall material type (primitive type N)")
    if _option(pair, "model") != "hooke/stiffness" or _option(pair, "absolute_damping") != "on":
        raise lines.refuse(fix, (
            "a hertz/stiffness wall damps per effective mass (m_eff = m at a wall) with the "
            "wall type's table entries; bagnold maps LIGGGHTS walls of the linear law with "
            "absolute_damping on (mass free) only"))
    n = int(wall_type)
    for table in model.fixes_of("property/global"):
        args = table.words[4:]
        if len(args) >= 3 and args[1] == "peratomtypepair":
            try:
                size = int(float(args[2]))
                values = [float(v) for v in args[3:3 + size * size]]
            except ValueError:
                raise lines.refuse(table, "values are not numbers") from None
            if n > size or len(values) < size * size:
                raise lines.refuse(table, f"no entry for the wall's type {n}")
            if not math.isclose(values[n - 1], values[0], rel_tol=1e-9, abs_tol=1e-300):
                raise lines.refuse(table, (
                    f"{args[0]} = {values[n - 1]:g} between the grains (type 1) and the "
                    f"wall (type {n}), {values[0]:g} between grains: a wall of other "
                    "constants is a second contact model, which bagnold does not check"))
    source, line = lines.quote(fix)
    return (f"{source}: {line!r}: a flat wall of your pair law (absolute damping: the same "
            "Eqs 5-6 and constants at the wall); the check's engine runs have no walls")


# ---- the cases ----------------------------------------------------------------------------
AS_RUN_CASE = "your contact model and dt as the check ran them"
CONFORMANCE = {
    "kn": "paper kn = Table I",
    "kt": "paper kt over kn = Table I",
    "restitution": "paper restitution of your damping = Table I",
    "tau_t": "paper tangential damping = Table I (none)",
    "mu": "paper friction mu = Table I",
    "clamp": "paper normal force unclamped (Eq 5)",
    "dt": "paper dt within the accuracy study's recommendation",
    "g": "paper gravity g = 1 (reduced units)",
}
CONFORMANCE_CASE_NAMES = tuple(CONFORMANCE.values())


# the paper's system each Table I law belongs to (a table, not a branch on a law name)
_SYSTEM_OF_LAW = {laws.LINEAR.name: "2D linear", laws.HERTZ.name: "3D Hertz"}


def recommended_dt(engine: str, law: str) -> tuple[float, str]:
    key = (engine, law) if (engine, law) in RECOMMENDED_DT else ("reference", law)
    if key not in RECOMMENDED_DT:
        raise ValueError(f"no recommended dt for the {law} law")
    system = _SYSTEM_OF_LAW.get(law, law)
    which = "LAMMPS" if key[0] == "lammps" else "the reference engine"
    return RECOMMENDED_DT[key], (f"the accuracy study's recommended dt for {system} on "
                                 f"{which} (restitution within 1 %, bulk phi within 0.002)")


def conformance_cases(setup: InputSetup) -> list[CaseResult]:
    """The user's constants against the paper's Table I, dt against the accuracy study's
    recommendation, g against 1 (no engine run: the script's claim, not the engine)."""
    c = setup.contact
    law = laws.get(c.law)
    paper = law.defaults
    rel = TABLE_I_RELATIVE
    basis = f"Table I to {rel:g} relative (constants written to 5 significant digits pass)"
    out = []

    def case(key: str, quantity: str, expected: float, measured: float, tolerance: float,
             tolerance_basis: str, note: str, error: str | None = None) -> None:
        out.append(CaseResult(CONFORMANCE[key], quantity, expected, measured, tolerance,
                              tolerance_basis, paper=expected, reference=PAPER_REFERENCE,
                              note=note, error=error,
                              details={"from": setup.where(_ORIGIN_KEY.get(key, key))}))

    case("kn", "kn (units mg/d)", paper.kn, c.kn, rel * paper.kn, basis,
         f"your kn = {c.kn:.6g} ({setup.where('kn')}); Table I kn = {paper.kn:g}")
    case("kt", "kt/kn", paper.kt_over_kn, c.kt_over_kn, rel * paper.kt_over_kn, basis,
         f"your kt/kn = {c.kt_over_kn:.6g} ({setup.where('kt_over_kn')}); Table I 2/7")
    m_eff, speed = 0.5, 1.0  # two grains of m = 1, a head-on impact at v_n = sqrt(g d)
    try:
        e_paper = law.restitution(paper.kn, paper.tau_n, m_eff, speed)
        e_theirs = law.restitution(c.kn, c.tau_n, m_eff, speed)
        e_rounded = law.restitution(paper.kn, paper.tau_n * (1 + rel), m_eff, speed)
        error = None
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        e_paper = e_theirs = e_rounded = math.nan
        error = f"the restitution of your constants cannot be computed: {exc}"
    case("restitution", "head-on restitution e of two grains at v_n = 1 (Eq 5)", e_paper,
         e_theirs, abs(e_rounded - e_paper),
         f"the change of e from Table I's tau_n off by {rel:g} relative",
         f"your damping gives restitution e = {e_theirs:.5g} where the paper's law gives "
         f"{e_paper:.5g} (your tau_n = {c.tau_n:.6g} from {setup.where('tau_n')}; Table I "
         f"tau_n = {paper.tau_n:g})", error)
    case("tau_t", "tau_s/tau_n", paper.tau_t_over_tau_n, c.tau_t_over_tau_n, rel,
         f"{rel:g} (Table I: no tangential damping, tau_s = 0)",
         f"your tau_s/tau_n = {c.tau_t_over_tau_n:.6g} ({setup.where('tau_t_over_tau_n')})")
    case("mu", "mu", paper.mu, c.mu, rel * paper.mu, basis,
         f"your mu = {c.mu:.6g} ({setup.where('mu')}); Table I mu = {paper.mu:g}")
    case("clamp", "attractive normal force dropped (1) or kept (0)", 0.0,
         1.0 if c.clamp_attractive else 0.0, 0.0,
         "exact: Eq 5 lets the normal force turn attractive at the end of a contact",
         f"{setup.where('clamp_attractive')}")
    rec, why = recommended_dt(setup.engine, c.law)
    case("dt", "(dt - recommended dt) / recommended dt where positive, else 0", 0.0,
         max(0.0, setup.dt / rec - 1.0), 1e-9, f"exact up to rounding: {why}",
         f"your dt = {setup.dt:g} ({setup.where('dt')}); recommended dt <= {rec:g}")
    if setup.gravity is None:
        case("g", "gravity g (units of g)", 1.0, math.nan, 1e-9, "exact up to rounding",
             "the paper's flows are driven by gravity g = 1",
             error="no fix gravity in your input: the paper's flows are driven by g = 1")
    else:
        case("g", "gravity g (units of g)", 1.0, setup.gravity["g"], 1e-9,
             "exact up to rounding (reduced units d = m = g = 1)",
             f"your g = {setup.gravity['g']:.6g}, tilt {setup.gravity['tilt_deg']:.4g} deg "
             f"({setup.where('g')})")
    return out


_ORIGIN_KEY = {"kt": "kt_over_kn", "restitution": "tau_n", "tau_t": "tau_t_over_tau_n",
               "clamp": "clamp_attractive"}


def as_run_case(setup: InputSetup, run_dir: Path) -> CaseResult:
    """The engine input the check wrote for its impacts, read back with the same reader:
    law, constants and dt must be the user's (the adapters' mapping, forward, reproduces the
    user's engine parameters)."""
    from bagnold.interop.lammps_input import InputError, read_source_model, scene_values

    script = next((run_dir / name for name in ("in.lammps", "in.liggghts")
                   if (run_dir / name).is_file()), None)
    if script is None:
        return CaseResult(AS_RUN_CASE, "-", 0.0, math.nan, 0.0, "-",
                          error=f"no engine input in {run_dir}")
    try:
        model = read_source_model(input_file=script)
        values = scene_values(model, 3, 1.0)
    except InputError as exc:
        return CaseResult(AS_RUN_CASE, "-", 0.0, math.nan, 0.0, "-",
                          error=f"the check's engine input cannot be read back: {exc}")
    c = setup.contact
    yours = {"kn": c.kn, "kt_over_kn": c.kt_over_kn, "tau_n": c.tau_n,
             "tau_t_over_tau_n": c.tau_t_over_tau_n, "mu": c.mu, "dt": setup.dt}
    ran = {k: values.known.get(k, math.nan) for k in yours}
    worst = 0.0
    for key, value in yours.items():
        other = float(ran[key])
        scale = max(abs(value), abs(other))
        worst = max(worst, 0.0 if scale == 0 else abs(value - other) / scale)
        if not math.isfinite(other):
            worst = math.inf
    if (values.known.get("law"), values.known.get("clamp_attractive")) != (
            c.law, c.clamp_attractive):
        worst = math.inf
    ran_style = model.pair_style.text if model.pair_style is not None else "-"
    return CaseResult(
        AS_RUN_CASE, "max relative difference of kn, kt/kn, tau_n, tau_s/tau_n, mu, dt "
        "(inf: another law or clamp)", 0.0, worst, 1e-9,
        "the mapping's forward check: bagnold's engine input reproduces your parameters to "
        "1e-9 relative", reference="your input",
        note=f"yours: {setup.pair_style!r}; the check ran: {ran_style!r} "
             f"(timestep {ran['dt']:g})",
        details={"yours": yours, "ran": ran, "your_pair_style": setup.pair_style,
                 "check_pair_style": ran_style, "unknown": values.unknown})


def input_groups(suite: str, setup: InputSetup) -> list[Any]:
    """The groups of ``suite`` at the user's constants: paper conformance (no engine run;
    left out when ``setup.paper_conformance`` is False), impacts of their law (with
    :func:`as_run_case`), clouds, and in ``full`` the piles."""
    from bagnold.check.suite import PlannedGroup

    law = setup.contact.law
    setting = setup.setting()

    def impacts(engine: Any, workdir: Path) -> list[CaseResult]:
        results = cases.impact_cases(engine, workdir, law, cases.IMPACTS, setting)
        return results + [as_run_case(setup, workdir / f"impacts-{law}")]

    groups = [
        PlannedGroup("paper conformance", lambda e, w: conformance_cases(setup),
                     CONFORMANCE_CASE_NAMES),
    ] if setup.paper_conformance else []
    groups += [
        PlannedGroup(f"{law} impacts at your constants", impacts,
                     (*cases.impact_case_names(law), AS_RUN_CASE)),
        PlannedGroup("free clouds at your constants",
                     lambda e, w: cases.cloud_cases(e, w, law, setting),
                     cases.CLOUD_CASE_NAMES),
    ]
    if suite == "full":
        groups.append(PlannedGroup("dense piles at your constants",
                                   lambda e, w: cases.pile_cases(e, w, law, setting),
                                   cases.PILE_CASE_NAMES))
    return groups
