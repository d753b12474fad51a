"""Progress of long jobs: a tqdm bar on a terminal, a few plain lines (rate, ETA) anywhere else.

A progress bar redraws itself in place with carriage returns; written into a log file (a batch job, output
piped or captured) every redraw becomes text. :func:`progress_bar` therefore returns a tqdm bar only when
its stream is a terminal, else a :class:`ProgressLines` that prints one line each time another quarter of
the work is done (and at the end), e.g. ``mag3_planar: 50 % (100k/200k samples), 5.1k sample/s,
elapsed 20 s, ETA 20 s``.
"""

from __future__ import annotations

import math
import sys
import time
from typing import IO, Any, Protocol

__all__ = ["Progress", "ProgressLines", "format_count", "format_seconds", "is_terminal", "progress_bar"]


class Progress(Protocol):
    """What a job's progress display offers (tqdm's ``update``/``close``)."""

    def update(self, n: float = 1) -> Any: ...

    def close(self) -> None: ...


def format_seconds(seconds: float) -> str:
    """``42 s``, ``3:07`` or ``1:02:03``."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def format_count(x: float) -> str:
    """``950``, ``12.3k``, ``4.5M``."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}"
    return f"{x:.3g}"


def is_terminal(stream: IO[str] | None) -> bool:
    """Whether ``stream`` is an interactive terminal (False for files, pipes and closed streams)."""
    try:
        return stream is not None and stream.isatty()
    except (AttributeError, ValueError):
        return False


class ProgressLines:
    """Plain-text progress: one line per ``step`` fraction of ``total`` done, and one at the end.

    Args:
        total: amount of work (samples, steps).
        desc: what is running (starts every line).
        unit: unit of ``total``, singular (``sample``).
        initial: work already done (a resumed job); the rate counts only the work done here.
        file: where lines go (default ``sys.stderr``).
        step: fraction of ``total`` between lines (0.25: at most 4 lines).
        postfix: appended to each line (e.g. the epoch and validation loss), settable while running.
    """

    def __init__(
        self,
        total: float,
        desc: str = "",
        unit: str = "it",
        initial: float = 0,
        file: IO[str] | None = None,
        step: float = 0.25,
        postfix: str = "",
    ) -> None:
        self.total, self.desc, self.unit, self.step, self.postfix = float(total), desc, unit, step, postfix
        self.n = self._start = float(initial)
        self.file = file
        self._t0 = time.perf_counter()
        self._next = self._milestone(self.n)
        self._closed = False

    def _milestone(self, n: float) -> float:
        """The amount of work at which the next line is due (the next multiple of ``step · total``)."""
        if self.total <= 0:
            return float("inf")
        k = int(n / (self.step * self.total) + 1e-9) + 1
        return min(k * self.step * self.total, self.total)

    def line(self) -> str:
        """``desc: 50 % (100k/200k samples), 5.1k sample/s, elapsed 20 s, ETA 20 s, postfix``."""
        elapsed = time.perf_counter() - self._t0
        rate = (self.n - self._start) / elapsed if elapsed > 0 else math.nan
        pct = 100 * self.n / self.total if self.total > 0 else 100.0
        parts = [
            f"{self.desc + ': ' if self.desc else ''}{pct:.0f} % "
            f"({format_count(self.n)}/{format_count(self.total)} {self.unit}s)",
            f"elapsed {format_seconds(elapsed)}",
        ]
        if rate > 0:
            parts.insert(1, f"{format_count(rate)} {self.unit}/s")
            if self.n < self.total:
                parts.append(f"ETA {format_seconds((self.total - self.n) / rate)}")
        return ", ".join([*parts, self.postfix] if self.postfix else parts)

    def _write(self) -> None:
        print(self.line(), file=self.file if self.file is not None else sys.stderr, flush=True)

    def update(self, n: float = 1) -> None:
        """Add ``n`` to the work done; print a line when a milestone is passed."""
        self.n += n
        if self.n >= self._next and self.n < self.total:
            self._write()
            self._next = self._milestone(self.n)

    def close(self) -> None:
        """The final line (once), when any work was done here."""
        if not self._closed and self.n > self._start:
            self._write()
        self._closed = True


def progress_bar(
    total: float,
    desc: str = "",
    unit: str = "it",
    initial: float = 0,
    file: IO[str] | None = None,
    enabled: bool = True,
    **tqdm_options: Any,
) -> Progress:
    """A tqdm bar on ``file`` (default stderr) when it is a terminal, else :class:`ProgressLines`;
    nothing at all when not ``enabled``. ``tqdm_options`` go to tqdm only."""
    from tqdm import tqdm

    stream = file if file is not None else sys.stderr
    if not enabled or is_terminal(stream):
        return tqdm(
            total=total,
            desc=desc,
            unit=unit,
            initial=initial,
            file=stream,
            disable=not enabled,
            **tqdm_options,
        )
    return ProgressLines(total, desc, unit, initial, stream)
