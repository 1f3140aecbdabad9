"""What a LAMMPS or LIGGGHTS run was: read from its input script and its ``log.lammps``.

Contract: :func:`read_source_model` takes the user's input script (``--input``) and/or log
(``--log``) and returns a :class:`SourceModel`: the commands that define the model
(``units``, ``dimension``, ``pair_style``, ``pair_coeff``, ``timestep``, ``fix ... gravity``,
``fix ... wall/gran``, LIGGGHTS ``fix ... property/global``, ``set ... density``, ``run``)
as they ran, and the engine and its version (the log's first line). Nothing is executed: the
text is read as data. Variables are substituted as LAMMPS does (``${name}``, ``$x``,
``$(expression)``, ``v_name`` in the arguments read here) from ``variable`` commands, the
``-var`` values given as ``variables`` (``--var NAME VALUE``), and, in a log, the substituted
echo LAMMPS writes after each line that had a variable. Equal-style expressions are evaluated
by a small arithmetic evaluator (numbers, + - * / ^, parentheses, the math functions of
LAMMPS's ``variable`` command, PI), never by Python's ``eval``. Each ``run`` is recorded with
the steps it covered (``run N``, ``run N upto``, ``reset_timestep``) and the model then in
effect (:class:`RunSegment`); :meth:`SourceModel.during` gives the model of a run's dumped
steps, and says why there is none when the model, or the particles' state (``velocity``,
``displace_atoms``), changes inside them.

:func:`scene_values` turns a :class:`SourceModel` into the scene keys it determines (dimension,
dt, gravity g and tilt, the contact law and its constants through the adapters' mapping
inverted and checked forward, :mod:`bagnold.adapters.mapping`) and the keys it leaves
unknown, each with the reason.
"""

from __future__ import annotations

import ast
import math
import operator
import re
import shlex
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Commands whose arguments describe the model (the others are not read).
MODEL_COMMANDS = ("units", "dimension", "atom_style", "pair_style", "pair_coeff", "timestep",
                  "fix", "unfix", "set", "run", "variable", "boundary", "reset_timestep",
                  "read_restart", "minimize", "velocity", "displace_atoms")
# Commands that change the particles' state rather than the model: issued between two runs,
# they act inside the run's steps, which a rerun from the first frame does not do.
STATE_COMMANDS = ("velocity", "displace_atoms")
_FUNCTIONS: dict[str, Callable[..., float]] = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos,
    "atan": math.atan, "atan2": math.atan2, "sqrt": math.sqrt, "exp": math.exp,
    "ln": math.log, "log": math.log10, "abs": abs, "floor": math.floor, "ceil": math.ceil,
    "round": round,
}
_CONSTANTS = {"PI": math.pi, "version": 0.0}
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow, ast.Mod: operator.mod}
# Fixes that integrate as bagnold does (velocity Verlet on spheres or disks), keep a 2D run
# planar, or only observe: they leave the model as the scene describes it.
PASSIVE_FIXES = frozenset({"nve/sphere", "enforce2d", "ave/time", "ave/chunk",
                           "ave/atom", "ave/histo", "print", "check/timestep/gran",
                           "ave/correlate", "store/state", "balance"})
_VERSION = re.compile(r"^(LAMMPS|LIGGGHTS)\s*\((.*)\)\s*$")


class InputError(ValueError):
    """An input script or log that cannot be read as asked (names the file and line)."""


@dataclass
class Command:
    """One model command as it ran: its words after variable substitution, and where."""

    words: list[str]
    source: str  # "FILE:LINE"
    uncertain: list[str] = field(default_factory=list)  # index variables it depends on

    @property
    def text(self) -> str:
        return " ".join(self.words)


@dataclass
class RunSegment:
    """One ``run`` command: the steps it covered (None when they cannot be told: after a
    ``read_restart`` or ``minimize``), the model commands in effect while it ran, and the
    state-changing commands (``velocity``, ``displace_atoms``) issued just before it."""

    command: Command
    first_step: int | None
    last_step: int | None
    model: dict[str, Any]  # SourceModel fields: units, dimension, pair_style, ...
    interventions: list[Command] = field(default_factory=list)

    @property
    def signature(self) -> tuple[str, ...]:
        """The model commands in effect, as text (passive fixes left out)."""
        found = [c for c in (self.model["units"], self.model["dimension"],
                             self.model["pair_style"], self.model["timestep"]) if c is not None]
        found += self.model["pair_coeffs"] + self.model["sets"]
        found += [c for _, c in sorted(self.model["fixes"].items())
                  if len(c.words) < 4 or c.words[3] not in PASSIVE_FIXES]
        return tuple(c.text for c in found)

    def describe(self) -> str:
        steps = ("steps unknown" if self.first_step is None or self.last_step is None
                 else f"steps {self.first_step} to {self.last_step}")
        return f"{self.command.text!r} ({self.command.source}, {steps})"


_SEGMENT_FIELDS = ("units", "dimension", "pair_style", "pair_coeffs", "timestep", "fixes",
                   "sets")


@dataclass
class SourceModel:
    """The model commands of a LAMMPS / LIGGGHTS run (the last of each that counts), and
    the model in effect during each of its ``run`` commands (``segments``)."""

    engine: str | None = None  # "lammps" or "liggghts", from the log's first line
    version: str | None = None  # e.g. "LAMMPS 2 Aug 2023 - Update 3"
    units: Command | None = None
    dimension: Command | None = None
    pair_style: Command | None = None
    pair_coeffs: list[Command] = field(default_factory=list)
    timestep: Command | None = None
    fixes: dict[str, Command] = field(default_factory=dict)  # by fix ID, unfix removes
    sets: list[Command] = field(default_factory=list)
    runs: list[Command] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    segments: list[RunSegment] = field(default_factory=list)
    step: int | None = 0  # the timestep counter after the commands read so far
    pending: list[Command] = field(default_factory=list)  # state commands since the last run

    def fixes_of(self, style: str) -> list[Command]:
        return [c for c in self.fixes.values() if len(c.words) > 3 and c.words[3] == style]

    def snapshot(self) -> dict[str, Any]:
        return {"units": self.units, "dimension": self.dimension,
                "pair_style": self.pair_style, "pair_coeffs": list(self.pair_coeffs),
                "timestep": self.timestep, "fixes": dict(self.fixes), "sets": list(self.sets)}

    def during(self, first: int, last: int | None) -> tuple[SourceModel, str | None]:
        """The model that ran the dumped steps ``first`` to ``last`` (None: from ``first``
        on, unchecked), and why it is not one model when the model commands or the state
        change inside those steps (a pour at one tilt, then a flow at another; a
        ``velocity`` reset between two runs). Without ``run`` commands: this model."""
        if not self.segments:
            return self, None
        runs = [seg for seg in self.segments
                if seg.first_step is None or seg.last_step is None
                or seg.last_step > seg.first_step]
        if not runs:
            return self._with(self.segments[-1]), None
        unknown = [seg for seg in runs if seg.first_step is None or seg.last_step is None]
        if unknown:
            if len({seg.signature for seg in runs}) == 1 and not any(
                    seg.interventions for seg in runs[1:]):
                return self._with(runs[0]), None
            return self._with(runs[-1]), (
                f"the model changes between the runs, and the steps of {unknown[0].describe()} "
                "cannot be told (after read_restart or minimize): which model ran the dumped "
                "frames is unknown")
        end = max(seg.last_step for seg in runs if seg.last_step is not None)
        if last is not None and last > end:
            return self._with(runs[-1]), (
                f"the dumps reach step {last}, but the runs of {', '.join(self.files)} end at "
                f"step {end} ({runs[-1].describe()}): these are not all the commands that "
                "made the dumps (an include file, a -var the input was run with: give it with "
                "--var, or the log with --log)")
        covering = [seg for seg in runs
                    if seg.last_step > first and (last is None or seg.first_step < last)]
        if not covering:  # frames after the last run, or a single frame: the run before them
            before = [seg for seg in runs if seg.first_step <= first] or runs
            return self._with(before[-1]), None
        base = covering[0]
        if last is None:
            return self._with(base), None
        for seg in covering[1:]:
            where = (f"at step {seg.first_step}, inside the dumped steps {first} to {last}: "
                     "the frames ran more than one model, which a rerun from the first "
                     "frame does not do")
            if seg.signature != base.signature:
                added = [t for t in seg.signature if t not in base.signature]
                removed = [t for t in base.signature if t not in seg.signature]
                change = "; ".join([f"{t!r} replaces it" for t in added[:2]]
                                   + [f"{t!r} no longer holds" for t in removed[:2]])
                return self._with(base), (f"the model changes before {seg.describe()} "
                                          f"({change}) {where}")
            if seg.interventions:
                command = seg.interventions[0]
                return self._with(base), (f"{command.text!r} ({command.source}) changes the "
                                          f"particles before {seg.describe()} {where}")
        return self._with(base), None

    def _with(self, segment: RunSegment) -> SourceModel:
        out = SourceModel(engine=self.engine, version=self.version, files=list(self.files),
                          notes=list(self.notes), runs=[segment.command],
                          segments=list(self.segments))
        for name in _SEGMENT_FIELDS:
            setattr(out, name, segment.model[name])
        return out

    def commands(self) -> list[dict[str, str]]:
        """Every model command recorded, as text with its source (for summary.json)."""
        found = [c for c in (self.units, self.dimension, self.pair_style) if c is not None]
        found += self.pair_coeffs
        found += [c for c in (self.timestep,) if c is not None]
        found += list(self.fixes.values()) + self.sets + self.runs
        return [{"command": c.text, "source": c.source} for c in found]


# ---- expressions --------------------------------------------------------------------------
def evaluate(expression: str, value_of: Callable[[str], float]) -> float:
    """An equal-style expression: numbers, + - * / ^ %, parentheses, unary minus, PI, the
    functions of :data:`_FUNCTIONS`, ``v_name`` (``value_of(name)``). ValueError otherwise."""
    text = expression.strip().replace("^", "**")
    text = re.sub(r"\bv_(\w+)", r"__v__\1", text)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError:
        raise ValueError(f"cannot read the expression {expression!r}") from None

    def walk(node: ast.AST) -> float:
        if isinstance(node, ast.Expression):
            return walk(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int | float) \
                and not isinstance(node.value, bool):
            return float(node.value)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return float(_BINARY[type(node.op)](walk(node.left), walk(node.right)))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            value = walk(node.operand)
            return -value if isinstance(node.op, ast.USub) else value
        if isinstance(node, ast.Name):
            if node.id.startswith("__v__"):
                return float(value_of(node.id[5:]))
            if node.id in _CONSTANTS:
                return _CONSTANTS[node.id]
            raise ValueError(f"unknown name {node.id!r} in {expression!r}")
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in _FUNCTIONS and not node.keywords):
            return float(_FUNCTIONS[node.func.id](*[walk(a) for a in node.args]))
        raise ValueError(f"cannot evaluate {ast.unparse(node)!r} in {expression!r} (only "
                         "arithmetic, math functions, PI and v_name)")

    value = walk(tree)
    if not math.isfinite(value):
        raise ValueError(f"{expression!r} is not finite")
    return value


# ---- reading commands ---------------------------------------------------------------------
@dataclass
class _Variables:
    given: dict[str, str]  # -var NAME VALUE (--var)
    values: dict[str, str] = field(default_factory=dict)
    equal: dict[str, str] = field(default_factory=dict)
    from_index: set[str] = field(default_factory=set)

    def define(self, words: list[str]) -> None:
        if len(words) < 3:
            return
        name, style, args = words[1], words[2], words[3:]
        if style in ("index", "loop", "world", "universe", "uloop"):
            if name in self.given or name in self.values:
                return  # LAMMPS: an index variable already set (-var) is not redefined
            if args:
                self.values[name] = args[0]
                self.from_index.add(name)
        elif style in ("equal", "string", "format", "internal"):
            self.values.pop(name, None)
            self.equal.pop(name, None)
            text = " ".join(args)
            if style == "equal":
                self.equal[name] = text
            else:
                self.values[name] = text
            self.from_index.discard(name)

    def value(self, name: str, seen: set[str] | None = None) -> str:
        if name in self.given:
            return self.given[name]
        if name in self.values:
            return self.values[name]
        if name in self.equal:
            seen = set() if seen is None else seen
            if name in seen:
                raise ValueError(f"variable {name} refers to itself")
            return repr(evaluate(self.equal[name],
                                 lambda other: float(self.value(other, seen | {name}))))
        raise ValueError(f"variable {name!r} is not defined (give it with --var {name} VALUE "
                         "if lmp ran with -var)")

    def depends(self, text: str, seen: set[str] | None = None) -> set[str]:
        """Index variables (not given with --var) that ``text`` depends on."""
        seen = set() if seen is None else seen
        names = set(re.findall(r"\$\{(\w+)\}|\$(\w)|\bv_(\w+)", text))
        found: set[str] = set()
        for group in names:
            for name in group:
                if not name or name in seen:
                    continue
                if name in self.from_index and name not in self.given:
                    found.add(name)
                if name in self.equal:
                    found |= self.depends(self.equal[name], seen | {name})
        for inner in re.findall(r"\$\((.*?)\)", text):
            found |= self.depends(inner, seen)
        return found


def _substitute(line: str, variables: _Variables) -> str:
    def immediate(match: re.Match[str]) -> str:
        return repr(evaluate(match.group(1), lambda name: float(variables.value(name))))

    line = re.sub(r"\$\(([^()]*(?:\([^()]*\)[^()]*)*)\)", immediate, line)
    line = re.sub(r"\$\{(\w+)\}", lambda m: variables.value(m.group(1)), line)
    return re.sub(r"\$(\w)", lambda m: variables.value(m.group(1)), line)


def _logical_lines(text: str) -> list[tuple[int, str]]:
    """(line number, text) with ``&`` continuations joined and comments removed."""
    out: list[tuple[int, str]] = []
    pending, start = "", 0
    for number, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw)
        if not pending:
            start = number
        if line.rstrip().endswith("&"):
            pending += line.rstrip()[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = ""
    if pending:
        out.append((start, pending))
    return out


def _strip_comment(line: str) -> str:
    quote = None
    for k, char in enumerate(line):
        if char in "\"'":
            quote = None if quote == char else (char if quote is None else quote)
        elif char == "#" and quote is None:
            return line[:k]
    return line


def _words(line: str) -> list[str]:
    try:
        return shlex.split(line, posix=True)
    except ValueError:
        return line.split()


def _read(path: Path, model: SourceModel, variables: _Variables, is_log: bool) -> None:
    try:
        text = Path(path).read_text(errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    model.files.append(str(path))
    lines = _logical_lines(text)
    if is_log:
        head = next((t.strip() for _, t in lines if t.strip()), "")
        match = _VERSION.match(head)
        if match:
            model.engine = match.group(1).lower()
            version = match.group(2).replace("Version ", "").split(",")[0].strip()
            # as the adapters report it: "LAMMPS 2 Aug 2023", "LIGGGHTS-PUBLIC 3.8.0"
            model.version = (version if version.upper().startswith(match.group(1))
                             else f"{match.group(1)} {version}")
        else:
            model.notes.append(f"{path}: line 1 is not LAMMPS's or LIGGGHTS's version line; "
                               "the engine version is unknown")
    for number, line in lines:
        words = line.split()
        if not words or words[0] not in MODEL_COMMANDS:
            continue
        if is_log and line[:1].isspace():
            continue  # output of a command, indented
        where = f"{path}:{number}"
        if words[0] == "variable":
            variables.define(_words(line))
            continue
        if is_log and ("${" in line or "$(" in line):
            continue  # the echo of the raw line: the substituted one follows
        uncertain = sorted(variables.depends(line))
        try:
            resolved = _substitute(line, variables)
        except ValueError as exc:
            if words[0] not in (*STATE_COMMANDS, "read_restart", "minimize", "reset_timestep"):
                raise InputError(f"{where}: {exc}") from None
            # what matters of these is that they ran (a step unknown for reset_timestep)
            resolved = line if words[0] != "reset_timestep" else "reset_timestep unknown"
        command = Command(_words(resolved), where, uncertain)
        _record(model, command)


def _record(model: SourceModel, command: Command) -> None:
    name = command.words[0]
    if name in ("units", "dimension", "pair_style", "timestep"):
        setattr(model, name, command)
        if name == "pair_style":
            model.pair_coeffs = []
    elif name == "pair_coeff":
        model.pair_coeffs.append(command)
    elif name == "fix" and len(command.words) >= 4:
        model.fixes[command.words[1]] = command
    elif name == "unfix" and len(command.words) >= 2:
        model.fixes.pop(command.words[1], None)
    elif name == "set" and any(w.startswith("density") or w == "mass" for w in command.words):
        model.sets.append(command)
    elif name == "run":
        model.runs.append(command)
        _run_segment(model, command)
    elif name == "reset_timestep" and len(command.words) >= 2:
        try:
            model.step = int(float(command.words[1]))
        except ValueError:
            model.step = None
    elif name in ("read_restart", "minimize"):
        model.step = None  # a restart's step, or the minimizer's iterations
    elif name in STATE_COMMANDS and model.segments:
        model.pending.append(command)


def _run_segment(model: SourceModel, command: Command) -> None:
    """Record the steps ``run N [upto]`` covers and the model in effect for them."""
    try:
        count = int(float(command.words[1]))
    except (IndexError, ValueError):
        count = None
    start = model.step
    if count is None:
        end = None
    elif "upto" in command.words[2:]:
        end = count
    else:
        end = None if start is None else start + count
    segment = RunSegment(command, start, end, model.snapshot())
    if end is None or start is None or end > start:  # a run 0 changes nothing
        segment.interventions, model.pending = model.pending, []
    model.segments.append(segment)
    model.step = end


def read_source_model(input_file: Path | None = None, log_file: Path | None = None,
                      variables: dict[str, str] | None = None) -> SourceModel:
    """The model commands of the input script and of the log; the log shows what ran, with
    its variables substituted, so each of its commands replaces the input's (see the module
    docstring)."""
    given = dict(variables or {})
    script, log = SourceModel(), SourceModel()
    if input_file is not None:
        _read(Path(input_file), script, _Variables(given), is_log=False)
    if log_file is None:
        return script
    _read(Path(log_file), log, _Variables(given), is_log=True)
    if input_file is None:
        return log
    merged = SourceModel(engine=log.engine, version=log.version,
                         files=script.files + log.files, notes=script.notes + log.notes)
    for name in ("units", "dimension", "pair_style", "timestep"):
        setattr(merged, name, getattr(log, name) or getattr(script, name))
    merged.pair_coeffs = log.pair_coeffs if log.pair_style else script.pair_coeffs
    for name in ("fixes", "sets", "runs", "segments"):
        setattr(merged, name, getattr(log, name) or getattr(script, name))
    return merged


# ---- the scene keys a model determines ----------------------------------------------------
@dataclass
class ModelValues:
    """Scene keys determined by a source model (``known``: key -> value, ``sources``: key ->
    the command it came from) and those it leaves unknown (key -> why)."""

    known: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    unknown: dict[str, str] = field(default_factory=dict)
    assumptions: list[str] = field(default_factory=list)
    masses: dict[str, Any] = field(default_factory=dict)  # density per type, from set

    def put(self, key: str, value: Any, command: Command) -> None:
        self.known[key] = value
        self.sources[key] = f"{command.text!r} ({command.source})"
        for name in command.uncertain:
            self.assumptions.append(
                f"{key} assumes variable {name}'s index default (a -var {name} on lmp's "
                f"command line would override it: give --var {name} VALUE, or --log)")


CONTACT_KEYS = ("law", "kn", "kt_over_kn", "tau_n", "tau_t_over_tau_n", "mu",
                "clamp_attractive")


def _number(word: str, what: str, command: Command) -> float:
    try:
        value = float(word)
    except ValueError:
        raise InputError(f"{command.source}: {what} = {word!r} in {command.text!r} is not a "
                         "number") from None
    if not math.isfinite(value):
        raise InputError(f"{command.source}: {what} = {word!r} is not finite")
    return value


def scene_values(model: SourceModel, dimension: int, mobile_mass: float) -> ModelValues:
    """The scene keys ``model`` determines for a run of ``dimension`` whose flowing
    particles have mass ``mobile_mass`` (m_eff = mobile_mass/2 in the damping)."""
    out = ModelValues()
    if model.units is not None and model.units.words[1:2] != ["lj"]:
        out.assumptions.append(f"units {' '.join(model.units.words[1:])} "
                               f"({model.units.source}): not LJ (reduced) units")
    if model.dimension is not None:
        declared = int(_number(model.dimension.words[1], "dimension", model.dimension))
        if declared != dimension:
            raise InputError(f"{model.dimension.source}: dimension {declared}, but the dump "
                             f"is {dimension}D")
    if model.timestep is not None and len(model.timestep.words) >= 2:
        out.put("dt", _number(model.timestep.words[1], "timestep", model.timestep),
                model.timestep)
    else:
        out.unknown["dt"] = "no timestep command"
    _gravity(model, dimension, out)
    _contact(model, dimension, mobile_mass, out)
    for fix in model.fixes.values():
        style = fix.words[3]
        if style in ("wall/gran", "wall/gran/region"):
            out.unknown[f"fix {fix.words[1]} {style}"] = (
                f"{fix.text!r} ({fix.source}): a granular wall, which a bagnold scene cannot "
                "express (its bottom is fixed particles); a rerun would have no wall")
        elif style == "freeze":
            out.unknown[f"fix {fix.words[1]} freeze"] = (
                f"{fix.text!r} ({fix.source}): frozen particles damp their contacts with "
                "m_eff = m (a frozen partner); bagnold's mapping leaves the base out of the "
                "integrator with m_eff = m/2")
        elif style not in PASSIVE_FIXES and style not in ("gravity", "property/global"):
            out.unknown[f"fix {fix.words[1]} {style}"] = (
                f"{fix.text!r} ({fix.source}): a fix bagnold does not read; it may add "
                "forces or change the integration")
    for command in model.sets:
        words = command.words
        for key in ("density", "density/disc"):
            if key in words and words.index(key) + 1 < len(words):
                value = _number(words[words.index(key) + 1], key, command)
                out.masses[" ".join(words[1:3])] = {"density": value, "style": key,
                                                    "source": command.source}
    return out


def _gravity(model: SourceModel, dimension: int, out: ModelValues) -> None:
    fixes = model.fixes_of("gravity")
    if not fixes:
        out.unknown["gravity"] = "no fix gravity"
        return
    if len(fixes) > 1:
        out.unknown["gravity"] = (f"{len(fixes)} fix gravity commands: "
                                  + "; ".join(f.text for f in fixes))
        return
    fix = fixes[0]
    args = fix.words[4:]
    if len(args) < 2:
        out.unknown["gravity"] = f"{fix.text!r}: too few arguments"
        return
    if any(a.startswith("v_") for a in args):
        out.unknown["gravity"] = (f"{fix.text!r} ({fix.source}): a time-dependent variable; "
                                  "give --log, or the values with --tilt and --g")
        return
    magnitude = _number(args[0], "gravity magnitude", fix)
    style = args[1]
    if style == "chute" and len(args) >= 3:
        tilt = _number(args[2], "chute angle", fix)
    elif style in ("vector", "spherical"):
        if style == "vector" and len(args) >= 5:
            vx, vy, vz = (_number(a, "gravity vector", fix) for a in args[2:5])
        elif style == "spherical" and len(args) >= 4:
            phi, theta = (math.radians(_number(a, "gravity angle", fix)) for a in args[2:4])
            vx, vy, vz = (math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi),
                          math.cos(theta))
            if dimension == 2:  # LAMMPS 2d: phi from +x in the x-y plane
                vx, vy, vz = math.cos(phi), math.sin(phi), 0.0
        else:
            out.unknown["gravity"] = f"{fix.text!r}: too few arguments"
            return
        # the paper's x down the chute and z up; LAMMPS 2D flows in its x-y plane
        across, up = (vz, vy) if dimension == 2 else (vy, vz)
        norm = math.hypot(vx, across, up)
        if norm == 0:
            out.unknown["gravity"] = f"{fix.text!r}: a zero gravity vector"
            return
        if abs(across) > 1e-12 * norm:
            out.unknown["gravity"] = (f"{fix.text!r} ({fix.source}): gravity has a component "
                                      "across the chute, which a bagnold scene cannot express")
            return
        tilt = math.degrees(math.atan2(vx, -up))
    else:
        out.unknown["gravity"] = f"{fix.text!r}: gravity style {style!r} is not read"
        return
    out.put("g", magnitude, fix)
    out.put("tilt_deg", tilt, fix)


def _contact(model: SourceModel, dimension: int, mobile_mass: float, out: ModelValues
             ) -> None:
    style = model.pair_style
    if style is None:
        for key in CONTACT_KEYS:
            out.unknown[key] = "no pair_style command"
        return
    words = style.words[1:]
    scales = _unit_scales(dimension, mobile_mass)
    try:
        if words[:1] == ["gran"]:
            contact = _liggghts_gran(words, model, scales)
        else:
            contact = _lammps_gran(words, style, scales)
    except _Unmapped as why:
        for key in CONTACT_KEYS:
            out.unknown[key] = f"{style.text!r} ({style.source}): {why}"
        return
    for key, value in contact.items():
        out.put(key, value, style)


class _Unmapped(Exception):
    """A contact model that no bagnold law expresses exactly."""


def _unit_scales(dimension: int, mobile_mass: float) -> Any:
    """The adapters' particle scales of a reduced-units run: flowing particles of d = 1."""
    from bagnold.adapters import mapping

    scales = mapping.ParticleScales(dimension=dimension,
                                    inertia="disk" if dimension == 2 else "sphere",
                                    mobile_diameters=(1.0,), fixed_diameters=(1.0,),
                                    mobile_diameter=1.0)
    if not math.isclose(scales.mobile_mass, mobile_mass, rel_tol=1e-9):
        raise InputError(f"flowing particles of mass {mobile_mass:g}: the inverse mapping is "
                         "for reduced units, m = 1 for d = 1")
    return scales


def _law_of(engine: str, key: str, value: str) -> str:
    """The law whose mapping table (:mod:`bagnold.adapters.mapping`) writes ``value`` for
    the engine's ``key`` (``pair_style``, LIGGGHTS ``model``)."""
    from bagnold.adapters import mapping

    table = mapping.ENGINE_MAPPINGS[engine]
    for law in table.laws:
        row = next(r for r in table.tables[law] if r.theirs == key)
        if row.value(None, None) == value:  # type: ignore[arg-type]
            return law
    styles = [next(r for r in table.tables[law] if r.theirs == key).value(None, None)
              for law in table.laws]  # type: ignore[arg-type]
    raise _Unmapped(f"{key} {value}: not one bagnold maps ({engine}: {styles})")


def _unit_contact(law: str) -> Any:
    """Every constant 1: the mapping's coefficient per unit of each constant."""
    from bagnold.scene.model import Contact

    return Contact(law=law, kn=1.0, kt_over_kn=1.0, tau_n=1.0, tau_t_over_tau_n=1.0, mu=1.0)


def _lammps_gran(words: list[str], style: Command, scales: Any) -> dict[str, Any]:
    """gran/hooke/history | gran/hertz/history kn kt gamma_n gamma_t xmu dampflag
    [limit_damping], inverted through :func:`bagnold.adapters.mapping.lammps_parameters`
    (each coefficient is the mapping's per unit constant times the constant) and checked
    forward."""
    from bagnold.adapters import mapping

    law = _law_of("lammps", "pair_style", words[0] if words else "")
    if len(words) < 7:
        raise _Unmapped("needs kn kt gamma_n gamma_t xmu dampflag")
    kn_l = _number(words[1], "kn", style)
    kt_l = 2.0 / 7.0 * kn_l if words[2] == "NULL" else _number(words[2], "kt", style)
    gamma_n = _number(words[3], "gamma_n", style)
    gamma_t = 0.5 * gamma_n if words[4] == "NULL" else _number(words[4], "gamma_t", style)
    xmu = _number(words[5], "xmu", style)
    dampflag = int(_number(words[6], "dampflag", style))
    if kn_l <= 0:
        raise _Unmapped(f"kn = {kn_l:g}")
    if xmu > 0 and kt_l == 0:
        raise _Unmapped("xmu > 0 with kt = 0: LAMMPS then damps the tangential motion with no "
                        "spring, which no bagnold law expresses")
    unit = mapping.lammps_parameters(_unit_contact(law), scales)
    kn = kn_l / unit["kn"]
    kt_over_kn = kt_l / kn_l
    tau_n = gamma_n / (kn * unit["gamma_n"])
    tau_t = gamma_t / (kn * kt_over_kn * unit["gamma_t"]) if (dampflag and kt_l > 0) else 0.0
    if tau_t > 0 and tau_n == 0:
        raise _Unmapped("tangential damping without normal damping: tau_t/tau_n is undefined")
    contact = {"law": law, "kn": kn, "kt_over_kn": kt_over_kn, "tau_n": tau_n,
               "tau_t_over_tau_n": tau_t / tau_n if tau_n > 0 else 0.0,
               "mu": xmu if kt_l > 0 else 0.0, "clamp_attractive": "limit_damping" in words[7:]}
    theirs = {"kn": kn_l, "kt": kt_l, "gamma_n": gamma_n, "xmu": contact["mu"],
              "dampflag": dampflag, **({"gamma_t": gamma_t} if dampflag else {})}
    _check_forward(mapping.lammps_parameters, contact, theirs, scales)
    return contact


def _liggghts_gran(words: list[str], model: SourceModel, scales: Any) -> dict[str, Any]:
    """LIGGGHTS ``gran model hooke/stiffness | hertz/stiffness tangential history`` with its
    ``fix property/global`` tables, the flowing particles' entry (type pair 1 1), inverted
    through :func:`bagnold.adapters.mapping.liggghts_parameters` and checked forward."""
    from bagnold.adapters import mapping

    options = dict(zip(words[1::2], words[2::2]))
    law = _law_of("liggghts", "model", options.get("model", ""))
    if options.get("tangential") != "history":
        raise _Unmapped("tangential must be history (the paper's shear spring)")
    tables: dict[str, float] = {}
    for fix in model.fixes_of("property/global"):
        args = fix.words[4:]
        if len(args) >= 3 and args[1] == "peratomtypepair":
            tables[args[0]] = _number(args[3], args[0], fix)
        elif len(args) >= 3 and args[1] in ("peratomtype", "scalar"):
            tables[args[0]] = _number(args[2], args[0], fix)
    flags = {key: words[words.index(key) + 1] == "on"
             for key in ("absolute_damping", "tangential_damping", "limitForce")
             if key in words[:-1]}
    unit = mapping.liggghts_parameters(_unit_contact(law), scales)
    if flags.get("absolute_damping", False) != bool(unit["absolute_damping"]):
        raise _Unmapped(f"absolute_damping {'on' if flags.get('absolute_damping') else 'off'}: "
                        f"bagnold's {law} law maps with it "
                        f"{'on' if unit['absolute_damping'] else 'off'}")
    damping_n = "gamman_abs" if "gamman_abs" in unit else "gamman"
    damping_t = "gammat_abs" if "gammat_abs" in unit else "gammat"
    missing = [k for k in ("kn", "kt", "coefficientFriction", damping_n) if k not in tables]
    if missing:
        raise _Unmapped(f"no fix property/global for {missing}")
    kn_l, kt_l, mu = tables["kn"], tables["kt"], tables["coefficientFriction"]
    if kn_l <= 0:
        raise _Unmapped(f"kn = {kn_l:g}")
    kn = kn_l / unit["kn"][0]
    kt_over_kn = kt_l / kn_l
    tau_n = tables[damping_n] / (kn * unit[damping_n][0])
    tangential = flags.get("tangential_damping", True)
    tau_t = (tables.get(damping_t, 0.0) / (kn * kt_over_kn * unit[damping_t][0])
             if tangential and kt_l > 0 else 0.0)
    contact = {"law": law, "kn": kn, "kt_over_kn": kt_over_kn, "tau_n": tau_n,
               "tau_t_over_tau_n": tau_t / tau_n if tau_n > 0 else 0.0,
               "mu": mu if kt_l > 0 else 0.0,
               "clamp_attractive": flags.get("limitForce", False)}
    theirs = {"kn": kn_l, "kt": kt_l, damping_n: tables[damping_n],
              "coefficientFriction": contact["mu"]}

    def first_pair(contact_: Any, scales_: Any) -> dict[str, Any]:
        return {k: (v[0] if isinstance(v, list) else v)
                for k, v in mapping.liggghts_parameters(contact_, scales_).items()}

    _check_forward(first_pair, contact, theirs, scales)
    return contact


def _check_forward(forward_map: Callable[[Any, Any], dict[str, Any]], contact: dict[str, Any],
                   theirs: dict[str, float], scales: Any) -> None:
    """The adapters' own mapping of ``contact`` must give back the user's numbers."""
    from bagnold.scene.model import Contact

    forward = forward_map(Contact(**contact), scales)
    for key, value in theirs.items():
        if not math.isclose(float(forward[key]), float(value), rel_tol=1e-9, abs_tol=1e-300):
            raise _Unmapped(f"{key} = {value:g} is not what bagnold's mapping of the inferred "
                            f"constants gives ({forward[key]:g})")
