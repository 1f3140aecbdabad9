"""The Scene: the engine-neutral description of one chute-flow run (a TOML file).

Every engine (the reference engine and each adapter) accepts a Scene. Keys, their meaning,
defaults and allowed ranges are documented in ``docs/scene.md``; this module is the single
place that parses and validates them. Reduced units: d = m = g = 1.

Bad input raises :class:`SceneError` naming the key, the value and the allowed range.
Nothing is silently clamped. A scene that is valid but probably not what its author meant
(an angle that looks like radians, g != 1 in reduced units, ...) is accepted with a
:class:`SceneWarning` for each such setting (:meth:`Scene.suspicious`, issued by
:meth:`Scene.from_dict`); the table of these checks is in ``docs/scene.md``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import re
import stat
import tomllib
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from bagnold.scene import contact_physics, integrators, laws, stability

BOTTOM_KINDS = ("rough-rcp", "regular-array", "none")
INTEGRATORS = integrators.NAMES
# The pair loop's arithmetic ([run] precision): "double" throughout, or "mixed", the float
# batch kernel of the reference engine (positions, velocities, accumulation and u_t double;
# docs/reference_engine.md). The accuracy study prices "mixed" against "double".
PRECISIONS = ("double", "mixed")
DEFAULT_PRECISION = "double"
INERTIAS = ("sphere", "disk")
# Integer keys the engine stores as C int (2^31 - 1), and the most threads a scene may ask
# for (more than any one node has cores; OpenMP would try to start them all).
INT32_MAX = 2**31 - 1
# Heights beyond 2^50 d: a double resolves only 1/4 d there (the engine's escape bound too).
MAX_HEIGHT = float(2**50)
MAX_THREADS = 4096
# A scene's name reaches engine inputs (comments, data file titles), run summaries and
# reports, and may come from someone else's scene.toml: letters, digits and . _ + - only, so
# that no engine parser, shell or file system reads anything into it.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,127}")
NAME_ALLOWED = ("must be 1 to 128 characters from A-Z a-z 0-9 . _ + -, starting with a letter "
                "or digit")
# Characters no path needs that break the lines of what a path is written into: control
# characters (NUL, newline, CR, tab, VT, FF, NEL ...) and the Unicode line separators.
_PATH_FORBIDDEN = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


class SceneError(ValueError):
    """A scene key is missing, unknown or out of its allowed range."""


class SceneWarning(UserWarning):
    """A scene setting that is accepted but probably a mistake: ``key``, ``value`` and why
    (``reason``). :meth:`Scene.suspicious` lists them; run directories record them in
    summary.json (``scene_warnings``) and the command line prints them on stderr."""

    def __init__(self, check: str, key: str, value: Any, reason: str) -> None:
        super().__init__(f"scene key {key} = {value!r}: {reason}")
        if check not in SUSPICIOUS_CHECKS:
            raise ValueError(f"SceneWarning check {check!r}: not one of {SUSPICIOUS_CHECKS}")
        self.check, self.key, self.value, self.reason = check, key, value, reason

    def to_dict(self) -> dict[str, Any]:
        return {"check": self.check, "key": self.key, "value": self.value,
                "reason": self.reason, "message": str(self)}


# Every "accepted but suspicious" check of :meth:`Scene.suspicious`, by id: the table of
# docs/scene.md lists exactly these (tests/scene/test_guards.py holds one case for each).
SUSPICIOUS_CHECKS = ("tilt-looks-like-radians", "gravity-not-reduced", "unused-box-key",
                     "tangential-damping-without-effect", "diameter-not-reduced")


# A tilt in (0, RADIAN_LIKE_TILT] degrees reads as a nearly level chute in degrees, or as a
# chute angle of 57-90 degrees in radians: either way not what a chute run means.
RADIAN_LIKE_TILT = math.pi / 2
# The flowing particles' mean diameter is the unit of length (d = 1): the import's tolerance.
DIAMETER_UNIT_TOLERANCE = 0.1


def _fail(key: str, value: Any, allowed: str) -> None:
    raise SceneError(f"scene key {key} = {value!r}: {allowed}")


def check_name(key: str, value: Any) -> str:
    """A scene name (``key`` names where it came from, e.g. ``name`` or ``--name``) from
    :data:`NAME_PATTERN`, else :class:`SceneError`."""
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value):
        _fail(key, value, NAME_ALLOWED)
    return value


def check_path_text(key: str, value: Any) -> str:
    """A non-empty path string without control characters or line separators."""
    if not isinstance(value, str) or not value:
        _fail(key, value, "must be a path string")
    if _PATH_FORBIDDEN.search(value):
        _fail(key, value, "must not contain control characters (newline, NUL, tab ...) or "
                          "Unicode line separators")
    return value


def _number(table: dict[str, Any], section: str, name: str, default: Any = ...) -> float:
    key = f"[{section}] {name}" if section else name
    if name not in table:
        if default is ...:
            raise SceneError(f"scene key {key} is missing (required)")
        return default
    value = table[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(key, value, "must be a number")
    if not math.isfinite(value):
        _fail(key, value, "must be finite")
    return float(value)


def _integer(table: dict[str, Any], section: str, name: str, default: Any = ...) -> int:
    key = f"[{section}] {name}" if section else name
    if name not in table:
        if default is ...:
            raise SceneError(f"scene key {key} is missing (required)")
        return default
    value = table[name]
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(key, value, "must be an integer")
    return int(value)


def _choice(table: dict[str, Any], section: str, name: str, allowed: tuple[str, ...],
            default: Any = ...) -> str:
    key = f"[{section}] {name}" if section else name
    if name not in table:
        if default is ...:
            raise SceneError(f"scene key {key} is missing (required; one of {list(allowed)})")
        return default
    value = table[name]
    if value not in allowed:
        _fail(key, value, f"must be one of {list(allowed)}")
    return str(value)


def _boolean(table: dict[str, Any], section: str, name: str, default: bool) -> bool:
    key = f"[{section}] {name}"
    value = table.get(name, default)
    if not isinstance(value, bool):
        _fail(key, value, "must be true or false")
    return bool(value)


def _check_unknown(table: dict[str, Any], section: str, known: set[str]) -> None:
    unknown = set(table) - known
    if unknown:
        name = sorted(unknown)[0]
        where = f"[{section}] {name}" if section else name
        raise SceneError(f"scene key {where} is unknown; allowed keys: {sorted(known)}")


def _positive(key: str, value: float) -> float:
    if not value > 0:
        _fail(key, value, "must be > 0")
    return value


@dataclass(frozen=True)
class Box:
    lx: float
    ly: float  # unused in 2D


@dataclass(frozen=True)
class Gravity:
    g: float = 1.0
    tilt_deg: float = 0.0

    @property
    def vector(self) -> tuple[float, float, float]:
        """Eq 7: g (sin(theta) x - cos(theta) z)."""
        theta = math.radians(self.tilt_deg)
        return (self.g * math.sin(theta), 0.0, -self.g * math.cos(theta))


@dataclass(frozen=True)
class Contact:
    """The ``[contact]`` table; defaults are the linear law's Table I constants
    (:mod:`bagnold.scene.laws`; a scene naming another law gets that law's defaults)."""

    law: str = laws.LINEAR.name
    kn: float = laws.LINEAR.defaults.kn
    kt_over_kn: float = laws.LINEAR.defaults.kt_over_kn
    tau_n: float = laws.LINEAR.defaults.tau_n
    tau_t_over_tau_n: float = laws.LINEAR.defaults.tau_t_over_tau_n
    mu: float = laws.LINEAR.defaults.mu
    clamp_attractive: bool = False

    @property
    def force_law(self) -> laws.ForceLaw:
        """The registry entry of :attr:`law`."""
        return laws.get(self.law)

    @property
    def kt(self) -> float:
        return self.kn * self.kt_over_kn

    @property
    def tau_t(self) -> float:
        return self.tau_n * self.tau_t_over_tau_n

    @property
    def has_friction(self) -> bool:
        return self.mu > 0 and self.kt_over_kn > 0


@dataclass(frozen=True)
class Bottom:
    kind: str = "none"
    diameter: float = 1.0
    thickness: float = 2.0  # rough-rcp: height of the slab of centres cut from the packing
    spacing: float | None = None  # regular-array: centre spacing (default: diameter)


@dataclass(frozen=True)
class Fill:
    count: int = 0
    diameter: float = 1.0
    packing_fraction: float | None = None  # of the loose random fill (default 0.3 3D, 0.4 2D)


@dataclass(frozen=True)
class ExplicitParticle:
    x: float
    y: float
    z: float
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    wx: float = 0.0
    wy: float = 0.0
    wz: float = 0.0
    diameter: float = 1.0
    fixed: bool = False


@dataclass(frozen=True)
class Run:
    dt: float = 1e-4
    steps: int = 1000
    integrator: str = integrators.DEFAULT
    precision: str = DEFAULT_PRECISION
    sample_every: int = 1000
    series_every: int | None = None  # default: min(sample_every, 1000)
    checkpoint_every: int | None = None  # default: 10 samples
    skin: float = 0.3
    threads: int = 1
    max_overlap: float = 0.1  # blow-up bound on delta/d
    sort_every: int = 20
    allow_large_dt: bool = False  # only for stability studies that sweep dt to failure

    @property
    def series_interval(self) -> int:
        return self.series_every or min(self.sample_every, 1000)

    @property
    def checkpoint_interval(self) -> int:
        return self.checkpoint_every or 10 * self.sample_every


@dataclass(frozen=True)
class Scene:
    name: str
    dimension: int
    seed: int
    box: Box
    gravity: Gravity = field(default_factory=Gravity)
    contact: Contact = field(default_factory=Contact)
    bottom: Bottom = field(default_factory=Bottom)
    fill: Fill = field(default_factory=Fill)
    state_file: str | None = None
    particles: tuple[ExplicitParticle, ...] = ()
    run: Run = field(default_factory=Run)
    inertia: str = "sphere"
    source_dir: str | None = None  # where relative paths (state_file) are resolved

    # ---- construction -----------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any], source_dir: str | Path | None = None) -> Scene:
        if not isinstance(data, dict):
            raise SceneError(f"a scene must be a table of keys, got {type(data).__name__}")
        _check_unknown(
            data,
            "",
            {"name", "dimension", "seed", "inertia", "box", "gravity", "contact", "bottom",
             "fill", "init", "particles", "run"},
        )
        name = check_name("name", data.get("name", "scene"))
        dimension = _integer(data, "", "dimension")
        if dimension not in (2, 3):
            _fail("dimension", dimension, "must be 2 or 3")
        seed = _integer(data, "", "seed", 0)
        if seed < 0:
            _fail("seed", seed, "must be >= 0")
        inertia = _choice(data, "", "inertia", INERTIAS, "disk" if dimension == 2 else "sphere")
        if dimension == 3 and inertia != "sphere":
            _fail("inertia", inertia, "3D scenes use 'sphere'; 'disk' is for 2D only")

        box_t = _table(data, "box")
        _check_unknown(box_t, "box", {"lx", "ly"})
        lx = _positive("[box] lx", _number(box_t, "box", "lx"))
        ly = _number(box_t, "box", "ly", lx if dimension == 3 else 0.0)
        if dimension == 3:
            _positive("[box] ly", ly)
        elif ly < 0:
            _fail("[box] ly", ly, "must be >= 0 (unused in 2D: leave it out)")

        grav_t = _table(data, "gravity")
        _check_unknown(grav_t, "gravity", {"g", "tilt_deg"})
        g = _number(grav_t, "gravity", "g", 1.0)
        if g < 0:
            _fail("[gravity] g", g, "must be >= 0")
        tilt = _number(grav_t, "gravity", "tilt_deg", 0.0)
        if not -90.0 < tilt < 90.0:
            _fail("[gravity] tilt_deg", tilt, "must be in (-90, 90) degrees")

        con_t = _table(data, "contact")
        _check_unknown(con_t, "contact", {"law", "kn", "kt_over_kn", "tau_n",
                                          "tau_t_over_tau_n", "mu", "clamp_attractive"})
        law_name = _choice(con_t, "contact", "law", laws.names(), laws.LINEAR.name)
        defaults = laws.get(law_name).defaults
        contact = Contact(
            law=law_name,
            kn=_positive("[contact] kn", _number(con_t, "contact", "kn", defaults.kn)),
            kt_over_kn=_number(con_t, "contact", "kt_over_kn", defaults.kt_over_kn),
            tau_n=_number(con_t, "contact", "tau_n", defaults.tau_n),
            tau_t_over_tau_n=_number(con_t, "contact", "tau_t_over_tau_n",
                                     defaults.tau_t_over_tau_n),
            mu=_number(con_t, "contact", "mu", defaults.mu),
            clamp_attractive=_boolean(con_t, "contact", "clamp_attractive", False),
        )
        if contact.kt_over_kn < 0:
            _fail("[contact] kt_over_kn", contact.kt_over_kn, "must be >= 0")
        if contact.tau_n < 0:
            _fail("[contact] tau_n", contact.tau_n, "must be >= 0")
        if contact.tau_t_over_tau_n < 0:
            _fail("[contact] tau_t_over_tau_n", contact.tau_t_over_tau_n, "must be >= 0")
        if contact.mu < 0:
            _fail("[contact] mu", contact.mu, "must be >= 0")
        if contact.mu > 0 and contact.kt_over_kn == 0:
            _fail("[contact] mu", contact.mu,
                  "friction is asked for but kt_over_kn = 0 switches it off (no tangential "
                  "spring, so no tangential force to cap): set mu = 0 for frictionless grains, "
                  "or kt_over_kn > 0 (Table I: 2/7)")

        bot_t = _table(data, "bottom")
        _check_unknown(bot_t, "bottom", {"kind", "diameter", "thickness", "spacing"})
        bottom = Bottom(
            kind=_choice(bot_t, "bottom", "kind", BOTTOM_KINDS, "none"),
            diameter=_positive("[bottom] diameter", _number(bot_t, "bottom", "diameter",
                                                            2.0 if dimension == 2 else 1.0)),
            thickness=_positive("[bottom] thickness", _number(bot_t, "bottom", "thickness", 2.0)),
            spacing=(None if "spacing" not in bot_t else
                     _positive("[bottom] spacing", _number(bot_t, "bottom", "spacing"))),
        )
        if bottom.kind == "rough-rcp" and dimension == 2:
            _fail("[bottom] kind", bottom.kind, "2D scenes use 'regular-array' or 'none'")
        if bottom.kind == "regular-array" and dimension == 3:
            _fail("[bottom] kind", bottom.kind, "3D scenes use 'rough-rcp' or 'none'")

        fill_t = _table(data, "fill")
        _check_unknown(fill_t, "fill", {"count", "diameter", "packing_fraction"})
        fill = Fill(
            count=_integer(fill_t, "fill", "count", 0),
            diameter=_positive("[fill] diameter", _number(fill_t, "fill", "diameter", 1.0)),
            packing_fraction=(None if "packing_fraction" not in fill_t else
                              _number(fill_t, "fill", "packing_fraction")),
        )
        if fill.count < 0:
            _fail("[fill] count", fill.count, "must be >= 0")
        limit = 0.5 if dimension == 2 else 0.35  # random sequential addition jams above these
        if fill.packing_fraction is not None and not 0 < fill.packing_fraction <= limit:
            _fail("[fill] packing_fraction", fill.packing_fraction,
                  f"must be in (0, {limit}] for a random fill in {dimension}D")
        if fill.count and fill.packing_fraction is not None:
            unit = (math.pi / 6 * fill.diameter**3 if dimension == 3
                    else math.pi / 4 * fill.diameter**2)
            area = lx * (ly if dimension == 3 else 1.0)
            height = fill.count * unit / (fill.packing_fraction * area)
            if not height <= MAX_HEIGHT:
                _fail("[fill] packing_fraction", fill.packing_fraction,
                      f"the loose fill would be {height:.3g} d tall; beyond {MAX_HEIGHT:.3g} d "
                      "(2^50) a double no longer resolves a contact")

        init_t = _table(data, "init")
        _check_unknown(init_t, "init", {"state_file"})
        state_file = init_t.get("state_file")
        if state_file is not None:
            check_path_text("[init] state_file", state_file)
        if state_file is not None and source_dir is None and not Path(state_file).is_absolute():
            source_dir = Path.cwd()  # relative to where the scene was made, not used later

        particles = _explicit_particles(data.get("particles", []))
        sources = sum([fill.count > 0, state_file is not None, len(particles) > 0])
        if sources > 1:
            raise SceneError("scene keys [fill] count, [init] state_file and [[particles]] are "
                             "alternatives: give exactly one source of flowing particles")

        if state_file is not None and bottom.kind != "none":
            _fail("[bottom] kind", bottom.kind,
                  "must be 'none' with [init] state_file (a state file carries its own bottom)")

        run_t = _table(data, "run")
        _check_unknown(run_t, "run", {f for f in Run.__dataclass_fields__})
        run = Run(
            dt=_positive("[run] dt", _number(run_t, "run", "dt", 1e-4)),
            steps=_integer(run_t, "run", "steps", 1000),
            integrator=_choice(run_t, "run", "integrator", INTEGRATORS, integrators.DEFAULT),
            precision=_choice(run_t, "run", "precision", PRECISIONS, DEFAULT_PRECISION),
            sample_every=_integer(run_t, "run", "sample_every", 1000),
            series_every=(None if "series_every" not in run_t else
                          _integer(run_t, "run", "series_every")),
            checkpoint_every=(None if "checkpoint_every" not in run_t else
                              _integer(run_t, "run", "checkpoint_every")),
            skin=_positive("[run] skin", _number(run_t, "run", "skin", 0.3)),
            threads=_integer(run_t, "run", "threads", 1),
            max_overlap=_positive("[run] max_overlap", _number(run_t, "run", "max_overlap", 0.1)),
            sort_every=_integer(run_t, "run", "sort_every", 20),
            allow_large_dt=_boolean(run_t, "run", "allow_large_dt", False),
        )
        if run.steps < 0:
            _fail("[run] steps", run.steps, "must be >= 0")
        for key in ("sample_every", "series_every", "checkpoint_every"):
            value = getattr(run, key)
            if value is not None and value < 1:
                _fail(f"[run] {key}", value, "must be >= 1")
        if run.precision != DEFAULT_PRECISION and not contact.force_law.mixed_kernel:
            with_kernel = [n for n in laws.names() if laws.get(n).mixed_kernel]
            _fail("[run] precision", run.precision,
                  f"needs a law with a float kernel ({with_kernel}); [contact] law = "
                  f"{contact.law!r} runs with precision = 'double' only")
        if not 1 <= run.threads <= MAX_THREADS:
            _fail("[run] threads", run.threads,
                  f"must be in [1, {MAX_THREADS}] (OpenMP would start every one of them)")
        if not 0 <= run.sort_every <= INT32_MAX:
            _fail("[run] sort_every", run.sort_every,
                  f"must be in [0, {INT32_MAX}] (0: never re-sort)")

        scene = cls(
            name=name, dimension=dimension, seed=seed, box=Box(lx, ly),
            gravity=Gravity(g, tilt), contact=contact, bottom=bottom, fill=fill,
            state_file=state_file, particles=particles, run=run, inertia=inertia,
            source_dir=None if source_dir is None else str(Path(source_dir).absolute()),
        )
        scene._check_time_step()
        scene._check_box()
        scene._check_particle_count()
        mobile = [p for p in particles if not p.fixed]
        if mobile:
            fastest = max(range(len(mobile)), key=lambda k: _speed(mobile[k]))
            where = f"[[particles]] {particles.index(mobile[fastest])}"
            scene.check_step_displacement(_speed(mobile[fastest]),
                                          scene._smallest_mobile_diameter(), where)
        for warning in scene.suspicious():
            warnings.warn(warning, stacklevel=2)
        return scene

    def suspicious(self) -> list[SceneWarning]:
        """The settings of this scene that are accepted but probably a mistake, each with
        its key, value and reason (the table "accepted but suspicious" of docs/scene.md)."""
        found: list[SceneWarning] = []
        tilt = self.gravity.tilt_deg
        if 0 < abs(tilt) <= RADIAN_LIKE_TILT:
            found.append(SceneWarning(
                "tilt-looks-like-radians", "[gravity] tilt_deg", tilt,
                f"looks like radians: {tilt:g} rad would be {math.degrees(tilt):.4g} degrees, "
                f"while {tilt:g} degrees is a nearly level chute (below any angle of repose); "
                "tilt_deg is in degrees"))
        g = self.gravity.g
        if g not in (0.0, 1.0):
            found.append(SceneWarning(
                "gravity-not-reduced", "[gravity] g", g,
                "reduced units have g = 1 (d = m = g = 1; times in sqrt(d/g))"
                + (": 9.81 is g in m/s^2, SI units" if math.isclose(g, 9.81, rel_tol=0.01)
                   else "") + "; g != 1 rescales time and makes the Table I constants and "
                "the dt guard's time scales mean something else (0 switches gravity off)"))
        if self.dimension == 2 and self.box.ly != 0:
            found.append(SceneWarning(
                "unused-box-key", "[box] ly", self.box.ly,
                "unused in 2D (motion in the x-z plane, no y extent): it has no effect; "
                "leave it out"))
        c = self.contact
        if c.tau_t_over_tau_n > 0 and not c.has_friction:
            found.append(SceneWarning(
                "tangential-damping-without-effect", "[contact] tau_t_over_tau_n",
                c.tau_t_over_tau_n,
                "tangential damping is asked for, but there is no friction (mu = 0): no "
                "tangential force acts, so it has no effect"))
        elif c.tau_t_over_tau_n > 0 and c.tau_n == 0:
            found.append(SceneWarning(
                "tangential-damping-without-effect", "[contact] tau_t_over_tau_n",
                c.tau_t_over_tau_n,
                "tangential damping is asked for, but tau_n = 0 makes tau_t = tau_n "
                "tau_t_over_tau_n = 0: it has no effect"))
        diameters = [p.diameter for p in self.particles if not p.fixed]
        if self.fill.count:
            diameters += [self.fill.diameter] * self.fill.count
        if diameters:
            mean = math.fsum(diameters) / len(diameters)
            if abs(mean - 1.0) > DIAMETER_UNIT_TOLERANCE:
                key, value = (("[fill] diameter", self.fill.diameter) if self.fill.count
                              else ("[[particles]] diameter", mean))
                found.append(SceneWarning(
                    "diameter-not-reduced", key, value,
                    f"the flowing particles' mean diameter is {mean:.6g}, but reduced units "
                    "measure lengths in it (d = 1, within "
                    f"{DIAMETER_UNIT_TOLERANCE:g}); masses (m = d^3, d^2 for disks) and the "
                    "Table I constants assume d = 1"))
        return found

    def check_step_displacement(self, speed: float, d_min: float, where: str) -> None:
        """Refuse initial velocities that move a grain more than
        :func:`bagnold.scene.stability.max_step_displacement` in one step (the CFL-like
        bound of the dt guard; lifted only by ``[run] allow_large_dt``)."""
        if self.run.allow_large_dt:
            return
        limit = stability.max_step_displacement(self.run.max_overlap, d_min)
        moved = speed * self.run.dt
        if moved > limit:
            _fail("[run] dt", self.run.dt,
                  f"the particle of {where} moves |v| dt = {moved:.4g} d in one step (|v| = "
                  f"{speed:.4g}); a step may move a grain at most max_overlap d_min / 2 = "
                  f"{limit:.4g} d (two grains closing 2 |v| dt per step would first touch "
                  f"beyond [run] max_overlap = {self.run.max_overlap:g}), so dt must be <= "
                  f"{limit / speed:.4g} for this speed; lower the velocity or dt, or set "
                  "[run] allow_large_dt = true only to study instability")

    def _check_particle_count(self) -> None:
        """The engine indexes particles with 32-bit integers (its neighbour list): refuse a
        scene whose bottom and fill would hold more, before generating them."""
        b = self.bottom
        if b.kind == "regular-array":
            if b.spacing is not None and b.spacing < 0.5 * b.diameter:
                _fail("[bottom] spacing", b.spacing,
                      f"must be >= diameter/2 = {0.5 * b.diameter:g}: closer, each disk's "
                      "centre lies inside its neighbours and the row is a flat wall")
            bottom = self.box.lx / (b.spacing or b.diameter)
        elif b.kind == "rough-rcp":  # a packing at 0.62 over the slab and 2 d of margin
            volume = self.box.lx * self.box.ly * (b.thickness + 2.0 * b.diameter)
            bottom = 0.62 * volume / (math.pi * b.diameter**3 / 6.0)
        else:
            bottom = 0.0
        total = bottom + self.fill.count + len(self.particles)
        if total > INT32_MAX:
            key, value = (("[fill] count", self.fill.count) if self.fill.count > bottom
                          else ("[box] lx", self.box.lx))
            _fail(key, value, f"the scene would hold {total:.3g} particles; the engine "
                  f"indexes at most {INT32_MAX} (2^31 - 1)")

    def _check_time_step(self) -> None:
        self.check_time_step(self._smallest_mobile_diameter())

    def check_time_step(self, d_min: float, where: str = "") -> None:
        """Refuse ``[run] dt`` above the bound of :mod:`bagnold.scene.stability` for mobile
        particles of diameter ``d_min`` (``where``: what they came from, e.g. a state file)."""
        try:
            bound = self.time_step_bound(d_min)
        except (ZeroDivisionError, OverflowError) as exc:  # d^3 under- or overflows
            _fail("[run] dt", self.run.dt, f"no time step can be derived for mobile particles "
                  f"of diameter {d_min:g} (their mass or stiffness is out of floating-point "
                  f"range: {exc}); use reduced units, d of order 1")
        if self.run.dt > bound.dt_max and not self.run.allow_large_dt:
            source = f" for the particles of {where}" if where else ""
            _fail("[run] dt", self.run.dt,
                  f"must be in (0, {bound.dt_max:.4g}]{source}: the smallest pair (d = "
                  f"{d_min:g}) with {self.run.integrator} needs {bound.describe()} "
                  f"(stability limit / {stability.MARGIN:.3g}; set [run] allow_large_dt = "
                  "true only to study instability)")

    def time_step_bound(self, d_min: float | None = None) -> stability.TimeStepBound:
        """The dt bound (:mod:`bagnold.scene.stability`) of the smallest mobile pair."""
        c = self.contact
        return stability.time_step_bound(
            law=c.law, kn=c.kn, ks=c.kt, tau_n=c.tau_n, tau_s=c.tau_t,
            has_friction=c.has_friction,
            d_min=self._smallest_mobile_diameter() if d_min is None else d_min,
            dimension=self.dimension, inertia=self.inertia, integrator=self.run.integrator,
            max_overlap=self.run.max_overlap)

    def _smallest_mobile_diameter(self) -> float:
        ds = [p.diameter for p in self.particles if not p.fixed]
        if self.fill.count or not ds:
            ds.append(self.fill.diameter)
        return min(ds)

    def _check_box(self) -> None:
        d_max = max(self.max_diameter(), 1e-300)
        need = 2.0 * (d_max + self.run.skin)
        if self.box.lx < need:
            _fail("[box] lx", self.box.lx, f"must be >= 2 (d_max + skin) = {need:g}")
        if self.dimension == 3 and self.box.ly < need:
            _fail("[box] ly", self.box.ly, f"must be >= 2 (d_max + skin) = {need:g}")

    def max_diameter(self) -> float:
        ds = [self.fill.diameter if self.fill.count else 0.0]
        if self.bottom.kind != "none":
            ds.append(self.bottom.diameter)
        ds.extend(p.diameter for p in self.particles)
        return max(ds + [1.0 if self.state_file else 0.0])

    def min_contact_time(self) -> float:
        """Shortest binary-collision time among the scene's particle sizes (mobile pairs)."""
        d = min([self.fill.diameter] + [p.diameter for p in self.particles if not p.fixed])
        m = contact_physics.sphere_mass(d, self.dimension, self.inertia)
        return self.contact.force_law.contact_time(
            self.contact.kn, self.contact.tau_n, contact_physics.effective_mass(m, m), d,
        )

    # ---- I/O --------------------------------------------------------------------------
    def to_dict(self, state_file_as: str | None = None) -> dict[str, Any]:
        """The scene as TOML-ready keys (round-trips through :meth:`from_dict`).

        ``state_file_as`` writes ``[init] state_file`` as that relative name instead of the
        state file's absolute path: a run directory stores its initial state beside its
        scene, so that a copied run directory is self-contained."""
        out: dict[str, Any] = {
            "name": self.name, "dimension": self.dimension, "seed": self.seed,
            "inertia": self.inertia,
            "box": {"lx": self.box.lx, "ly": self.box.ly},
            "gravity": asdict(self.gravity),
            "contact": asdict(self.contact),
            "bottom": {k: v for k, v in asdict(self.bottom).items() if v is not None},
            "fill": {k: v for k, v in asdict(self.fill).items() if v is not None},
            "run": {k: v for k, v in asdict(self.run).items() if v is not None
                    # the default precision is not written, so every scene written before
                    # the option keeps its text and its hash (job keys, run directories)
                    and not (k == "precision" and v == DEFAULT_PRECISION)},
        }
        if self.state_file is not None and state_file_as is not None:
            out["init"] = {"state_file": state_file_as}
        elif self.state_file is not None:  # absolute: resolves the same from any directory
            out["init"] = {"state_file": str(self.resolve_path(self.state_file).absolute())}
        if self.particles:
            out["particles"] = [asdict(p) for p in self.particles]
        return out

    def to_toml(self, state_file_as: str | None = None) -> str:
        return dumps_toml(self.to_dict(state_file_as))

    def hash(self) -> str:
        """SHA-256 of the physics (everything but run length, output cadence and threads).

        A state file enters by its content (sha256), not its path: the same state read from a
        copy elsewhere is the same scene, and a state file whose content changed is not."""
        data = self.to_dict()
        if self.state_file is not None:
            data["init"] = {"state_file_sha256": _file_sha256(self.resolve_path(self.state_file))}
        for key in ("steps", "sample_every", "series_every", "checkpoint_every", "threads"):
            data["run"].pop(key, None)
        data.pop("name", None)
        text = json.dumps(data, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def resolve_path(self, path: str) -> Path:
        p = Path(path)
        if not p.is_absolute() and self.source_dir is not None:
            p = Path(self.source_dir) / p
        return p

    def with_run(self, **changes: Any) -> Scene:
        return replace(self, run=replace(self.run, **changes))

    def with_tilt(self, tilt_deg: float) -> Scene:
        return replace(self, gravity=replace(self.gravity, tilt_deg=tilt_deg))


def _speed(p: ExplicitParticle) -> float:
    return math.hypot(p.vx, p.vy, p.vz)


def _file_sha256(path: Path) -> str:
    """sha256 of a regular file's content ("missing" / "not-a-regular-file" otherwise: a
    FIFO or device is never opened, since reading it may never end)."""
    try:
        info = path.stat()
    except OSError:
        return "missing"
    if not stat.S_ISREG(info.st_mode):
        return "not-a-regular-file"
    return _cached_sha256(str(path.absolute()), info.st_mtime_ns, info.st_size)


@functools.lru_cache(maxsize=64)
def _cached_sha256(path: str, mtime_ns: int, size: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise SceneError(f"scene key [{name}] must be a table, got {type(value).__name__}")
    return value


def _explicit_particles(items: Any) -> tuple[ExplicitParticle, ...]:
    if not isinstance(items, list):
        raise SceneError("scene key [[particles]] must be an array of tables")
    known = set(ExplicitParticle.__dataclass_fields__)
    out = []
    for n, item in enumerate(items):
        section = f"particles[{n}]"
        if not isinstance(item, dict):
            raise SceneError(f"scene key [{section}] must be a table")
        _check_unknown(item, section, known)
        values: dict[str, Any] = {}
        for key in known - {"fixed"}:
            required = key in ("x", "y", "z")
            default = ... if required else (1.0 if key == "diameter" else 0.0)
            values[key] = _number(item, section, key, default)
        values["fixed"] = _boolean(item, section, "fixed", False)
        _positive(f"[{section}] diameter", values["diameter"])
        out.append(ExplicitParticle(**values))
    return tuple(out)


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene TOML file."""
    path = Path(path)
    if path.is_dir():
        raise SceneError(f"scene file {path} is a directory, not a TOML file")
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SceneError(f"scene file {path} does not exist") from None
    except UnicodeDecodeError:
        raise SceneError(f"scene file {path} is not a text (TOML) file") from None
    except OSError as exc:
        raise SceneError(f"scene file {path} cannot be read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene file {path} is not valid TOML: {exc}") from None
    return Scene.from_dict(data, source_dir=path.parent.absolute())


def dumps_toml(data: dict[str, Any]) -> str:
    """Minimal TOML writer for scene dictionaries (tables, arrays of tables, scalars)."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines = []
    for key, value in data.items():
        if not isinstance(value, dict | list):
            lines.append(f"{key} = {scalar(value)}")
    for key, value in data.items():
        if isinstance(value, dict):
            lines.append(f"\n[{key}]")
            lines.extend(f"{k} = {scalar(v)}" for k, v in value.items())
    for key, value in data.items():
        if isinstance(value, list):
            for item in value:
                lines.append(f"\n[[{key}]]")
                lines.extend(f"{k} = {scalar(v)}" for k, v in item.items())
    return "\n".join(lines) + "\n"
