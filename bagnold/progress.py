"""Progress of a run: a typed record for callbacks, and the display on stderr.

Every ``run_scene`` (the reference engine's :func:`bagnold.reference_engine.run_scene` and
each adapter's :meth:`bagnold.adapters.base.Adapter.run_scene`) takes ``progress``:

* ``False`` or ``None``: silent;
* ``True``: the display (:class:`ProgressDisplay`): a ``tqdm.auto`` bar where one can be
  drawn -- a terminal, a Jupyter kernel (a widget there, with ``ipywidgets`` installed) --
  and otherwise (stderr redirected to a file, a CI log) a plain line every
  :data:`LINE_INTERVAL` seconds and one at the end, never carriage returns;
* a callable: called with a :class:`RunProgress` after each chunk of steps (the reference
  engine: at every output event and at least every 1000 steps; an adapter: at each progress
  line of the engine's log) and once at the end of the run, whether it completed or not.
  Steps only grow from one call to the next, and a completed run's last call has
  ``step == total_steps``.

```python
>>> seen = []
>>> meter = ProgressMeter(seen.append, engine="reference", total=100, particles=10, dt=1e-3)
>>> meter.update(50, kinetic_energy=2.0)
>>> meter.finish(100, kinetic_energy=1.0)
>>> [(p.step, p.total_steps, round(p.time, 6)) for p in seen]
[(50, 100, 0.05), (100, 100, 0.1)]

```

Only the callback is called at every chunk; a display redraws at most every
:data:`BAR_INTERVAL` (bar) or :data:`LINE_INTERVAL` (lines) seconds, so neither slows a run.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = ["BAR_INTERVAL", "LINE_INTERVAL", "Progress", "ProgressCallback", "ProgressDisplay",
           "ProgressMeter", "RunProgress"]

# A bar redraws in place, so it may redraw often; plain lines stay in a log for good, so they
# come rarely: a 30-minute run writes about 180 of them, not a line per chunk.
BAR_INTERVAL = 0.5  # seconds (tqdm's mininterval)
LINE_INTERVAL = 10.0  # seconds between plain lines


@dataclass(frozen=True)
class RunProgress:
    """Where a run stands, as passed to a progress callback.

    ``step`` and ``total_steps`` count from the start of the run (a resumed run continues
    the count of the run it resumes); ``time`` is the simulated time ``step * dt`` in
    sqrt(d/g); ``kinetic_energy`` the translational kinetic energy in mgd (None where the
    engine does not report it while it runs: the adapters);
    ``particle_steps_per_second`` the throughput of this invocation so far, wall clock
    (None before the first step is done); ``eta_seconds`` the wall-clock time left at that
    rate (None while unknown); ``engine`` the engine's name; ``first_step`` the step this
    invocation started from (0 for a fresh run; the throughput counts from it).
    """

    step: int
    total_steps: int
    time: float
    kinetic_energy: float | None
    particle_steps_per_second: float | None
    eta_seconds: float | None
    engine: str = "reference"
    first_step: int = 0

    @property
    def fraction(self) -> float:
        """The fraction of the run done, 0 to 1 (1 for a run of zero steps)."""
        return self.step / self.total_steps if self.total_steps > 0 else 1.0


ProgressCallback = Callable[[RunProgress], object]
"""A callable that receives each :class:`RunProgress` of a run."""

Progress = bool | ProgressCallback | None
"""What a ``progress`` argument accepts: True (the display), False or None (silent), or a
:data:`ProgressCallback`."""


def _jupyter_kernel() -> bool:
    """True inside a Jupyter kernel (notebook, lab, VS Code, Colab): the test ``tqdm.auto``
    makes to choose its widget."""
    return "ipykernel.zmqshell" in sys.modules or (
        "IPython.utils._process_emscripten" in sys.modules)  # JupyterLite


class ProgressDisplay:
    """The display behind ``progress=True``: a callable taking :class:`RunProgress`.

    ``mode`` is ``"bar"`` (a ``tqdm.auto`` bar: steps, rate, ETA, with kinetic energy and
    M particle-steps/s after it), ``"lines"`` (one line per :data:`LINE_INTERVAL` seconds in
    the form ``step 45000/1000000 (4.5%)  KE ...  M particle-steps/s  ETA ... s``) or
    ``"auto"``: the bar when ``stream`` is a terminal or in a Jupyter kernel, lines
    otherwise. ``stream`` defaults to ``sys.stderr`` at the time of the first call.
    :meth:`close` ends the bar (the run calls it).
    """

    def __init__(self, mode: str = "auto", stream: TextIO | None = None,
                 line_interval: float = LINE_INTERVAL) -> None:
        if mode not in ("auto", "bar", "lines"):
            raise ValueError(f"mode = {mode!r}: one of 'auto', 'bar', 'lines'")
        self.mode, self.stream, self.line_interval = mode, stream, line_interval
        self._bar: Any = None
        self._last_line = -math.inf
        self._pending: RunProgress | None = None  # the last record not yet written as a line

    def _resolve(self) -> TextIO:
        stream = self.stream if self.stream is not None else sys.stderr
        if self.mode == "auto":
            isatty = getattr(stream, "isatty", None)
            tty = bool(isatty()) if callable(isatty) else False
            self.mode = "bar" if tty or _jupyter_kernel() else "lines"
        self.stream = stream
        return stream

    def __call__(self, record: RunProgress) -> None:
        stream = self._resolve()
        if self.mode == "bar":
            self._draw_bar(record, stream)
            return
        now = time.perf_counter()
        if now - self._last_line >= self.line_interval:
            self._last_line = now
            self._pending = None
            print(format_line(record), file=stream, flush=True)
        else:
            self._pending = record

    def _draw_bar(self, record: RunProgress, stream: TextIO) -> None:
        if self._bar is None:
            from tqdm.auto import tqdm

            # initial= is done before this invocation: the bar's rate and ETA are this
            # invocation's, as in the lines
            self._bar = tqdm(total=record.total_steps, initial=record.first_step,
                             desc=record.engine, unit="step", unit_scale=True,
                             dynamic_ncols=True, file=stream, mininterval=BAR_INTERVAL,
                             leave=True)
        rate = record.particle_steps_per_second
        postfix = f"KE {record.kinetic_energy:.5g}" if record.kinetic_energy is not None else ""
        if rate is not None:
            postfix += (", " if postfix else "") + f"{rate / 1e6:.2f} M particle-steps/s"
        self._bar.set_postfix_str(postfix, refresh=False)
        self._bar.update(record.step - self._bar.n)

    def close(self) -> None:
        """End the display: the bar is drawn a last time and closed; a line held back by the
        interval (the run's last record) is written."""
        if self._bar is not None:
            self._bar.close()  # draws the last state (leave=True)
            self._bar = None
        elif self._pending is not None and self.stream is not None:
            print(format_line(self._pending), file=self.stream, flush=True)
        self._pending = None


def format_line(record: RunProgress) -> str:
    """One progress line: step, percentage, kinetic energy, throughput and ETA."""
    head = "  " if record.engine == "reference" else f"  [{record.engine}] "
    line = (f"{head}step {record.step:>10d}/{record.total_steps} "
            f"({100.0 * record.step / max(record.total_steps, 1):5.1f}%)  ")
    if record.kinetic_energy is not None:
        line += f"KE {record.kinetic_energy:12.5g}  "
    rate = record.particle_steps_per_second or 0.0
    eta = math.inf if record.eta_seconds is None else record.eta_seconds
    return line + f"{rate / 1e6:6.2f} M particle-steps/s  ETA {eta:7.1f} s"


class ProgressMeter:
    """Turns a run's steps into :class:`RunProgress` records for its ``progress`` argument.

    ``progress`` as documented above; ``total`` the run's total step count, ``start`` the
    step this invocation starts from, ``particles`` the particle count (for the throughput),
    ``dt`` the time step. :meth:`update` may be called from a thread other than the run's
    (an adapter reads its engine's log on one). An exception raised by the callback is kept
    in :attr:`error` and the callback is not called again; the run stops (the reference
    engine) or goes on to its end (an adapter's engine), writes its run directory and then
    raises it.
    """

    def __init__(self, progress: Progress, *, engine: str, total: int, particles: int,
                 dt: float, start: int = 0) -> None:
        if progress is True:
            self.callback: ProgressCallback | None = ProgressDisplay()
        elif progress is False or progress is None:
            self.callback = None
        elif callable(progress):
            self.callback = progress
        else:
            raise TypeError(f"progress = {progress!r}: True, False, None or a callable "
                            "taking a RunProgress")
        self.engine, self.total, self.start = engine, int(total), int(start)
        self.particles, self.dt = int(particles), float(dt)
        self.error: Exception | None = None
        self._t0 = time.perf_counter()
        self._reported: int | None = None
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self.callback is not None

    def record(self, step: int, kinetic_energy: float | None = None,
               time_now: float | None = None) -> RunProgress:
        """The record of ``step`` now (``time_now`` defaults to ``step * dt``)."""
        elapsed = time.perf_counter() - self._t0
        done = step - self.start
        rate = done / elapsed if done > 0 and elapsed > 0 else None
        return RunProgress(
            step=int(step), total_steps=self.total,
            time=float(step * self.dt if time_now is None else time_now),
            kinetic_energy=None if kinetic_energy is None else float(kinetic_energy),
            particle_steps_per_second=None if rate is None else rate * self.particles,
            eta_seconds=None if rate is None else max(self.total - step, 0) / rate,
            engine=self.engine, first_step=self.start)

    def update(self, step: int, kinetic_energy: float | None = None,
               time_now: float | None = None) -> None:
        """Report ``step`` (skipped when it is not beyond the last one reported)."""
        if self.callback is None:
            return
        with self._lock:
            if self.error is not None or (self._reported is not None
                                          and step <= self._reported):
                return
            self._reported = int(step)
            try:
                self.callback(self.record(step, kinetic_energy, time_now))
            except Exception as exc:  # kept and raised by the run once its files are written
                self.error = exc

    def finish(self, step: int, kinetic_energy: float | None = None,
               time_now: float | None = None) -> None:
        """The run's last report (unless ``step`` was reported already); closes a display."""
        self.update(step, kinetic_energy, time_now)
        if isinstance(self.callback, ProgressDisplay):
            self.callback.close()

    def raise_error(self, where: str) -> None:
        """Raise the callback's exception, if it raised one, noting ``where`` the run is."""
        if self.error is not None:
            self.error.add_note(f"bagnold: raised by the progress callback; {where}")
            raise self.error
