"""What a long command says while it works: a progress bar on a terminal, periodic one-line
progress elsewhere (a log file, Slurm, ``| tee``), and a line before each slow phase.

A terminal gets tqdm's bar. Where stderr is not a terminal a bar would be either silent
(tqdm disables itself) or a stream of carriage returns, so :class:`Progress` writes a plain
line instead every :data:`LINE_EVERY_S` seconds or tenth of the work, whichever comes later,
and one at the end, e.g. ``insim: paper: 10/20 runs (50 %), 24 s, about 24 s left``.
"""

from __future__ import annotations

import sys
import time

LINE_EVERY_S = 15.0
"""Least interval between two progress lines when stderr is not a terminal, s."""


class Progress:
    """Progress of ``total`` units of work (``unit``, e.g. "run") named ``what``; a tqdm bar
    on a terminal, lines otherwise, nothing when ``enabled`` is false. Use as a context
    manager and call :meth:`update` per unit done."""

    def __init__(self, total: int, what: str, unit: str, enabled: bool = True, stream=None):
        self.total, self.what, self.unit = total, what, unit
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and total > 0
        tty = getattr(self.stream, "isatty", lambda: False)()
        self.bar = None
        if self.enabled and tty:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=total, desc=what, unit=unit, leave=False, file=self.stream)
        self.done = 0
        self.t0 = self.last = time.monotonic()
        self.step = max(1, total // 10)
        self.next_line = self.step

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
            return
        if not self.enabled:
            return
        now = time.monotonic()
        end = self.done >= self.total
        if end or (self.done >= self.next_line and now - self.last >= LINE_EVERY_S):
            self.stream.write(self.line(now) + "\n")
            self.stream.flush()
            self.last = now
            while self.next_line <= self.done:
                self.next_line += self.step

    def line(self, now: float | None = None) -> str:
        """The progress line: done/total, per cent, elapsed and (before the end) the time
        left at the rate so far."""
        now = time.monotonic() if now is None else now
        elapsed = now - self.t0
        text = (f"insim: {self.what}: {self.done}/{self.total} {self.unit}s "
                f"({100 * self.done / self.total:.0f} %), {elapsed:.0f} s")
        if 0 < self.done < self.total:
            text += f", about {elapsed * (self.total - self.done) / self.done:.0f} s left"
        return text


def phase(message: str, enabled: bool = True) -> None:
    """Say what a slow phase is doing (drawing figures, ...)."""
    if enabled:
        print(f"insim: {message}", file=sys.stderr, flush=True)


def compile_note(enabled: bool = True) -> None:
    """Say that the first run compiles the kernels, when it will: numba has not cached the
    filter's run loop on this machine (compiling it takes about a minute)."""
    from ..base import compiled

    if enabled and not compiled.is_cached("insim.navigation.ekf", "_kernel"):
        phase("first run on this machine: compiling the filter kernels (numba; about a minute, "
              "cached for later runs)")


__all__ = ["Progress", "compile_note", "phase"]
