"""Stage headers with elapsed time and ETA for the pipeline's progress display."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from morphnet.util.progress import format_seconds

__all__ = ["StageClock"]


@dataclass
class StageClock:
    """Prints one header per stage: its number, name, the total elapsed time, the stage's estimate and
    the estimated time left for the whole run.

    The estimates (seconds, from the configured sizes and nominal rates) are rescaled by how long the
    finished stages took against their own estimates, so the ETA tracks the machine's actual speed.

    Args:
        stages: ``(name, estimated seconds)`` in run order.
        echo: where lines go.
    """

    stages: Sequence[tuple[str, float]]
    echo: Callable[[str], None] = print
    start_time: float = field(default_factory=time.perf_counter)
    durations: dict[str, float] = field(default_factory=dict)
    reused: set[str] = field(default_factory=set)
    _current: str | None = None
    _stage_start: float = 0.0

    def elapsed(self) -> float:
        return time.perf_counter() - self.start_time

    def _scale(self) -> float:
        done = [n for n in self.durations if n not in self.reused]
        est = sum(e for n, e in self.stages if n in done)
        return sum(self.durations[n] for n in done) / est if est > 0 else 1.0

    def remaining(self) -> float:
        """Estimated seconds left (rescaled), the current stage counted in full."""
        return self._scale() * sum(e for n, e in self.stages if n not in self.durations)

    def start(self, name: str) -> None:
        """Print the header of stage ``name``."""
        self._current, self._stage_start = name, time.perf_counter()
        index = [n for n, _ in self.stages].index(name)
        estimate = self._scale() * dict(self.stages)[name]
        line = (
            f"[{index + 1}/{len(self.stages)}] {name} — elapsed {format_seconds(self.elapsed())}, "
            f"this stage ≈ {format_seconds(estimate)}, ETA ≈ {format_seconds(self.remaining())}"
        )
        self.echo("\n" + line + "\n" + "─" * min(len(line), 100))

    def stop(self, reused: bool = False) -> float:
        """End the current stage (``reused``: its results were found on disk, so its time says nothing
        about the machine's speed); returns its duration and prints it."""
        assert self._current is not None, "no stage started"
        took = time.perf_counter() - self._stage_start
        self.durations[self._current] = took
        if reused:
            self.reused.add(self._current)
        self.echo(
            f"    {self._current} done in {format_seconds(took)} (elapsed {format_seconds(self.elapsed())})"
        )
        self._current = None
        return took
