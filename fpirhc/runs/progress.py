"""Plain-text progress bars on stderr: one job's horizons (:class:`HorizonBar`), a sweep's jobs (:class:`SweepBar`).

Redrawn in place on a terminal; on a pipe or a file one line per step (every 10 % of the horizons, every
job of a sweep), so logs stay readable. No dependency: the bars are a few lines each.
"""
from __future__ import annotations

import sys
import time
from typing import Optional, TextIO

__all__ = ["HorizonBar", "SweepBar", "format_seconds"]


def format_seconds(s: Optional[float]) -> str:
    """``73.2`` -> ``'1:13'``; ``None`` -> ``'?'``."""
    if s is None or s != s or s < 0:
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def _bar(frac: float, width: int) -> str:
    n = int(frac * width)
    return "#" * n + "." * (width - n)


class HorizonBar:
    """Progress of one simulation: ``label [####......]  40% 10/25 horizons 1.2s`` (a ``progress=`` callback)."""

    def __init__(self, label: str, width: int = 30, stream: Optional[TextIO] = None):
        self.label, self.width, self.t0, self.last = label, width, time.time(), -1
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()

    def __call__(self, done: int, total: int):
        frac = done / total if total else 1.0
        step = int(frac * 100) if self.tty else int(frac * 10) * 10
        if step == self.last and done != total:
            return
        self.last = step
        line = (f"{self.label} [{_bar(frac, self.width)}] {frac * 100:3.0f}% "
                f"{done}/{total} horizons {time.time() - self.t0:.1f}s")
        self.stream.write(("\r" + line + ("\n" if done >= total else "")) if self.tty else line + "\n")
        self.stream.flush()


class SweepBar:
    """Progress of a sweep: ``label [####......] 2/6 jobs (1 cached) elapsed 0:12 ETA 0:24``.

    ETA = elapsed / jobs computed so far * jobs left to compute (cached jobs cost nothing and are
    counted done from the start). ``update(status)`` after each job; ``close()`` ends the line.
    """

    def __init__(self, total: int, label: str, done: int = 0, width: int = 24, stream: Optional[TextIO] = None):
        self.total, self.label, self.width = total, label, width
        self.skipped = self.done = done
        self.t0 = time.time()
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.counts: dict = {}
        self._draw()

    def eta(self) -> Optional[float]:
        computed = self.done - self.skipped
        left = self.total - self.done
        if left == 0:
            return 0.0
        if computed <= 0:
            return None
        return (time.time() - self.t0) / computed * left

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        extra = ", ".join(f"{v} {k}" for k, v in sorted(self.counts.items()) if k != "ok")
        return (f"{self.label} [{_bar(frac, self.width)}] {self.done}/{self.total} jobs"
                + (f" ({extra})" if extra else "")
                + f" elapsed {format_seconds(time.time() - self.t0)} ETA {format_seconds(self.eta())}")

    def _draw(self):
        if self.tty:
            self.stream.write("\r" + self.line() + ("\n" if self.done >= self.total else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def update(self, status: str = "ok"):
        """One more job done with ``status``."""
        self.done += 1
        self.counts[status] = self.counts.get(status, 0) + 1
        self._maybe_draw()

    def skip(self, status: str = "cached"):
        """One more job that cost nothing (found in the store): done, and not counted in the ETA."""
        self.skipped += 1
        self.update(status)

    def _maybe_draw(self):
        """Redraw: every job of a sweep of at most 100 jobs; a larger one at every percent or every 2 s on a
        pipe (every 0.1 s on a terminal), and at the end."""
        now = time.time()
        last = getattr(self, "_last", 0.0)
        if self.done >= self.total or self.total <= 100:
            pass
        elif self.tty:
            if now - last < 0.1:
                return
        elif now - last < 2.0 and (self.done * 100) // self.total == ((self.done - 1) * 100) // self.total:
            return
        self._last = now
        self._draw()

    def close(self):
        if self.tty and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()
