"""Typed configuration of ``morphnet-pipeline`` (the ``pipeline`` config group) and the compose helper
that builds each stage's own app config (``generate``, ``train``, ``inverse``) exactly as its command
would."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from morphnet.util.options import from_mapping

__all__ = ["TOP_KEYS", "PipelineConfig"]

TOP_KEYS = {"scene", "solver", "pipeline", "launcher", "out", "threads", "progress", "hydra"}
"""Keys of the composed ``conf/pipeline.yaml`` (anything else is an error)."""

_DIRECTIONS = ("random", "initial", "distal")


@dataclass
class PipelineConfig:
    """Sizes and knobs of one pipeline run (``conf/pipeline/{default,quick,tiny}.yaml``; each is documented
    where it is declared)."""

    n_train: int = 200_000
    """Samples of the training file."""
    n_test: int = 50_000
    """Samples of the test file."""
    workers: int = 1
    """Processes generating each file (shards merged into one file of virtual datasets; the samples do not
    depend on it). One torch thread each. With ``launcher=slurm`` the array size is ``launcher.shards``."""
    seed: int = 1
    """Generator seed of the training file."""
    test_seed: int = 2
    """Generator seed of the test file (must differ from ``seed``: the test file is new data)."""
    chunk_size: int = 65536
    """Samples per resumable part of the generator."""
    experiment: str | None = "auto"
    """``morphnet-train`` experiment config; ``auto`` = the scene's name when ``conf/experiment/<scene>.yaml``
    exists, else none; ``null`` = none."""
    epochs: int = 20
    """Training epochs."""
    hidden: int = 64
    """MLP width."""
    depth: int = 3
    """Number of hidden layers of the MLP."""
    train_overrides: list[str] = field(default_factory=list)
    """More ``morphnet-train`` overrides (e.g. ``data.batch_size=256``)."""
    reuse_training: bool = True
    """Skip training when the run folder holds a surrogate trained with the same overrides on the same data
    files."""
    n_predict: int = 1 << 20
    """Random actuations timed through the surrogate (batches of 65 536, float32)."""
    n_exact: int = 4000
    """Random actuations solved and labelled exactly (float64) for the speed-up and agreement."""
    error_rates: list[float] = field(default_factory=lambda: [0.0, 1e-4, 1e-3])
    """``δ`` of the hybrid (``predict(fallback="exact", error_rate=δ)``) measured on the ``n_exact``
    actuations (agreement with their exact labels, fallback rate, samples/s); ``δ = 0`` solves every
    sample."""
    grid_nx: int = 121
    """Class map grid points along the field angle (for a uniform-field scene)."""
    grid_ny: int = 40
    """Class map grid points along |B| (for a uniform-field scene)."""
    n_shapes: int = 60
    """Random equilibria drawn in the shape figures."""
    n_targets: int = 16
    """Random feasible inverse targets (:func:`morphnet.inverse.random_targets`)."""
    target_direction: str = "random"
    """``random`` (a new direction per target), ``initial`` or ``distal``."""
    target_seed: int = 1
    """Seed of the targets (and of the random actuations of the throughput runs)."""
    inverse_overrides: list[str] = field(default_factory=list)
    """``morphnet-inverse`` overrides (e.g. ``options.n_starts=8``)."""
    n_inverse_figures: int = 4
    """Targets drawn (verified shape with its critical joints)."""

    def __post_init__(self) -> None:
        for name in ("n_train", "n_test", "workers", "chunk_size", "epochs", "hidden", "depth", "n_predict"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"pipeline.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_exact", "grid_nx", "grid_ny", "n_shapes", "n_targets"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"pipeline.{name} must be >= 1, got {getattr(self, name)}")
        if self.n_inverse_figures < 0:
            raise ValueError(f"pipeline.n_inverse_figures must be >= 0, got {self.n_inverse_figures}")
        if min(self.seed, self.test_seed, self.target_seed) < 0:
            raise ValueError("pipeline.seed, test_seed and target_seed must be non-negative")
        if self.seed == self.test_seed:
            raise ValueError(f"pipeline.test_seed must differ from pipeline.seed (both {self.seed})")
        if self.target_direction not in _DIRECTIONS:
            raise ValueError(
                f"pipeline.target_direction must be one of {', '.join(_DIRECTIONS)}, "
                f"got {self.target_direction!r}"
            )
        for name in ("train_overrides", "inverse_overrides"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(x, str) for x in value):
                raise ValueError(f"pipeline.{name} must be a list of override strings, got {value!r}")
        rates = self.error_rates
        if isinstance(rates, str) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1 for x in rates
        ):
            raise ValueError(f"pipeline.error_rates must be a list of numbers in [0, 1], got {rates!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> PipelineConfig:
        """Build from a plain mapping; an unknown key or a bad value is a ``ValueError`` naming
        ``pipeline.<key>``."""
        return from_mapping(cls, data, "pipeline")
