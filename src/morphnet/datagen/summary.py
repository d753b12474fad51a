"""Running summary of a dataset: class histograms, solver rates, ambiguity, throughput, bytes per sample."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from morphnet.morphology import morse

__all__ = ["Summary"]


class Summary:
    """Accumulates per-chunk arrays; :meth:`report` gives a dict and :meth:`text` a printable table."""

    def __init__(self, strategies: Sequence[str]) -> None:
        self.strategies = tuple(strategies)
        self.rows = 0
        self.converged = 0
        self.stable = 0
        self.hist = {s: np.zeros(0, dtype=np.int64) for s in self.strategies}
        self.unlabelled = dict.fromkeys(self.strategies, 0)
        self.ambiguous = dict.fromkeys(self.strategies, 0)
        self.certified: dict[str, int] = {}

    def add(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.rows += len(arrays["converged"])
        self.converged += int(np.count_nonzero(arrays["converged"]))
        self.stable += int(np.count_nonzero(arrays["stable"]))
        for s in self.strategies:
            labels = np.asarray(arrays[f"labels/{s}"]).astype(np.int64)
            self.unlabelled[s] += int(np.count_nonzero(labels < 0))
            counts = np.bincount(labels[labels >= 0], minlength=self.hist[s].size)
            if counts.size > self.hist[s].size:
                self.hist[s] = np.pad(self.hist[s], (0, counts.size - self.hist[s].size))
            self.hist[s] = self.hist[s] + counts
            self.ambiguous[s] += int(np.count_nonzero(arrays[f"ambiguous/{s}"]))
            if f"certified/{s}" in arrays:
                self.certified[s] = self.certified.get(s, 0) + int(np.count_nonzero(arrays[f"certified/{s}"]))

    def report(self, **extra: Any) -> dict[str, Any]:
        n = max(self.rows, 1)
        out: dict[str, Any] = {
            "samples": self.rows,
            "converged_rate": self.converged / n,
            "stable_rate": self.stable / n,
        }
        for s in self.strategies:
            out[f"classes_{s}"] = {morse.class_name(c, s): int(k) for c, k in enumerate(self.hist[s]) if k}
            if self.unlabelled[s]:
                out[f"classes_{s}"]["unlabelled"] = self.unlabelled[s]
            out[f"ambiguous_{s}"] = self.ambiguous[s] / n
            if s in self.certified:
                out[f"certified_{s}"] = self.certified[s] / n
        out.update(extra)
        return out

    def text(self, **extra: Any) -> str:
        r = self.report(**extra)
        n = max(self.rows, 1)
        lines = [
            f"samples {self.rows}: converged {r['converged_rate']:.4%}, stable {r['stable_rate']:.4%}",
        ]
        for s in self.strategies:
            hist = ", ".join(f"{name}={k} ({k / n:.1%})" for name, k in r[f"classes_{s}"].items())
            certified = f", certified {r[f'certified_{s}']:.3%}" if f"certified_{s}" in r else ""
            lines.append(f"  {s:>8}: {hist}   ambiguous {r[f'ambiguous_{s}']:.3%}{certified}")
        for key, fmt in (
            ("excluded_unconverged", "excluded (unconverged) {}"),
            ("samples_per_s", "throughput {:.0f} samples/s (this run)"),
            ("bytes_per_sample", "file size {:.1f} bytes/sample"),
        ):
            if key in extra and extra[key] is not None:
                lines.append(fmt.format(extra[key]))
        return "\n".join(lines)
