"""A progress bar for long runs: simulated time, what the run is measuring, and the ETA.

On a terminal it redraws one line; in a log (CI, ``mpirun``, a pipe) it prints a line every
``every_s`` seconds of wall clock. Rank 0 only.
"""

from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """``update(t, figures)`` for a phase of ``duration`` simulated seconds; ``figures`` is a
    callable returning ``{label: text}``, called only when a line is printed."""

    def __init__(self, phase: str, duration: float, *, enabled: bool = True, stream=None,
                 every_s: float = 5.0, width: int = 24, rank: int = 0):
        self.phase = phase
        self.duration = max(float(duration), 1e-30)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and rank == 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s if not self.tty else 0.25
        self.width = width
        self._start = time.perf_counter()
        self._t0: float | None = None
        self._last = -1e30
        self._shown = False

    def update(self, t_phase: float, figures=None, *, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if self._t0 is None:
            self._t0, self._start = t_phase, now
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        frac = min(max(t_phase / self.duration, 0.0), 1.0)
        done = int(round(frac * self.width))
        bar = "#" * done + "." * (self.width - done)
        elapsed = now - self._start
        rate = (t_phase - self._t0) / elapsed if elapsed > 0 else 0.0
        eta = (self.duration - t_phase) / rate if rate > 0 else float("nan")
        extra = "  ".join(f"{k} {v}" for k, v in (figures() if figures else {}).items())
        eta_s = _clock(eta) if eta == eta else "?"
        line = (f"[{self.phase}] {bar} t = {t_phase:.3g}/{self.duration:.3g} s  {extra}  "
                f"elapsed {_clock(elapsed)}  ETA {eta_s}")
        if self.tty:
            self.stream.write("\r" + line[:200].ljust(120))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self._shown = True

    def close(self, note: str = "") -> None:
        if not self.enabled:
            return
        if self.tty and self._shown:
            self.stream.write("\n")
        if note:
            self.stream.write(f"[{self.phase}] {note}\n")
        self.stream.flush()
