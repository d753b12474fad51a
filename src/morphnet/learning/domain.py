"""The training domain of a surrogate: which actuations its predictions are interpolations for.

A surrogate checkpoint records the range of its training actuations (metadata key ``domain``, plain
JSON): the per-column box ``[low, high]`` and, for a uniform-field scene, the largest training field
magnitude ``|B|`` over the field columns. :meth:`Domain.contains` flags every actuation outside it (an
extrapolation). Checkpoints written before the domain was recorded get it from their scene's actuation
bounds instead (``source = "scene bounds"``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["RTOL", "Domain"]

RTOL = 1e-2
"""Relative widening of the box (per column, of its range) and of the field bound in :meth:`Domain.contains`:
the extreme training samples lie just inside the bounds they were drawn from, so an actuation on those
bounds is not flagged."""


@dataclass(frozen=True)
class Domain:
    """Actuations a surrogate was trained on.

    Attributes:
        low, high: ``(n_u,)`` per-column bounds (may be infinite for scene bounds).
        field_columns: columns of a uniform field (``B_x``, ``B_y``, ``B_z``); empty without one.
        field_max: bound on the field magnitude over ``field_columns`` (tesla), None without a field.
        source: ``"training data"`` or ``"scene bounds"``.
    """

    low: np.ndarray
    high: np.ndarray
    field_columns: tuple[int, ...] = ()
    field_max: float | None = None
    source: str = "training data"

    @classmethod
    def from_actuations(cls, u: Tensor | np.ndarray, field_columns: Sequence[int]) -> Domain:
        """The range of the training actuations ``u (n, n_u)``."""
        x = np.asarray(u.detach().cpu().numpy() if isinstance(u, Tensor) else u, dtype=np.float64)
        cols = tuple(int(c) for c in field_columns)
        fmax = float(np.linalg.norm(x[:, list(cols)], axis=1).max()) if cols and len(x) else None
        return cls(x.min(0), x.max(0), cols, fmax, "training data")

    @classmethod
    def from_scene(cls, scene: Any) -> Domain:
        """A scene's actuation box and uniform-field bound (for checkpoints without a recorded domain)."""
        lower, upper = scene.bounds
        field = scene.actuation_slices().get("UniformField")
        cols = tuple(range(field.start, field.stop)) if field is not None else ()
        fmax = scene.field_max if cols else None
        return cls(np.asarray(lower, float), np.asarray(upper, float), cols, fmax, "scene bounds")

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Domain:
        return cls(
            np.asarray(data["low"], dtype=np.float64),
            np.asarray(data["high"], dtype=np.float64),
            tuple(int(c) for c in data.get("field_columns", ())),
            None if data.get("field_max") is None else float(data["field_max"]),
            str(data.get("source", "training data")),
        )

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types (the checkpoint metadata's ``domain``)."""
        return {
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "field_columns": list(self.field_columns),
            "field_max": self.field_max,
            "source": self.source,
        }

    def contains(self, u: Tensor, rtol: float = RTOL) -> Tensor:
        """``(B,)`` bool: whether each actuation of ``u (B, n_u)`` lies in the domain, widened by ``rtol``."""
        low = torch.as_tensor(self.low, dtype=torch.float64, device=u.device)
        high = torch.as_tensor(self.high, dtype=torch.float64, device=u.device)
        pad = torch.nan_to_num(rtol * (high - low), nan=0.0, posinf=0.0)
        x = u.detach().to(torch.float64)
        inside = ((x >= low - pad) & (x <= high + pad)).all(dim=1)
        if self.field_max is not None and self.field_columns:
            magnitude = torch.linalg.vector_norm(x[:, list(self.field_columns)], dim=1)
            inside &= magnitude <= self.field_max * (1 + rtol)
        return inside

    def describe(self, names: Sequence[str]) -> str:
        """One line, e.g. ``|B| ≤ 0.08 T, B_x ∈ [-0.08, 0.08], … (training data)``."""
        parts = [f"{n} ∈ [{lo:.4g}, {hi:.4g}]" for n, lo, hi in zip(names, self.low, self.high, strict=True)]
        if self.field_max is not None:
            parts.insert(0, f"|B| ≤ {self.field_max:.4g} T")
        return ", ".join(parts) + f" ({self.source})"
