"""Actuation samplers whose sample ``i`` depends only on ``(seed, i)`` and the sampler config.

Random samplers draw in fixed internal blocks of :data:`RNG_BLOCK` samples, block ``k`` from its own
generator ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(k,)))`` (the ``k``-th child of
``SeedSequence(seed).spawn``); a block is always drawn in full and then cut, so neither the chunk size,
the sharding nor ``n_samples`` changes any sample. Sobol' points are one scrambled sequence (scrambled
from ``SeedSequence(seed)``'s generator) read at offset ``i`` with ``fast_forward``. The Latin hypercube
is stratified per internal block (a 10⁶-point design cannot be built piecewise).
"""

from __future__ import annotations

import inspect
import math
import warnings
from typing import Any

import numpy as np

from morphnet.datagen.config import FieldSampler, LHSSampler, SamplerConfig, SobolSampler, UniformSampler
from morphnet.physics.scene import Scene

__all__ = ["RNG_BLOCK", "Sampler", "make_sampler"]

RNG_BLOCK = 4096
"""Samples per internal random block (part of the sample definition: changing it changes the samples)."""

_SOBOL_BITS = 30  # scipy's default; the sequence has 2^30 points


def _qmc() -> Any:
    from scipy.stats import qmc  # imported on use: scipy.stats takes seconds to import

    return qmc


def _qmc_rng_kw(cls: type) -> str:
    return "rng" if "rng" in inspect.signature(cls).parameters else "seed"  # scipy < 1.15: seed


def _block_rng(seed: int, block: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(block,)))


def _finite_box(scene: Scene, what: str) -> tuple[np.ndarray, np.ndarray]:
    lower, upper = (np.asarray(b, dtype=np.float64) for b in scene.bounds)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        names = [
            n
            for n, lo, hi in zip(scene.actuation_names, lower, upper, strict=True)
            if not (np.isfinite(lo) and np.isfinite(hi))
        ]
        raise ValueError(
            f"sampler={what}: the scene's actuation bounds are not finite for {names}; "
            "set scene.bounds (or the load's max_* bound)"
        )
    return lower, upper


class Sampler:
    """Draws the actuations of global sample ranges.

    Args:
        config: a sampler section (:mod:`morphnet.datagen.config`).
        scene: the scene (bounds, actuation layout, field bound).
        seed: the job's seed.
    """

    def __init__(self, config: SamplerConfig, scene: Scene, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        self.dim = scene.actuation_dim
        self.field_columns: slice | None = None
        self.field_range = (0.0, 0.0)
        if isinstance(config, FieldSampler):
            columns = scene.actuation_slices().get("UniformField")
            box_cols = [
                i for i in range(self.dim) if columns is None or not columns.start <= i < columns.stop
            ]
            lower, upper = (np.asarray(b, dtype=np.float64) for b in scene.bounds)
            if box_cols:
                lo, hi = lower[box_cols], upper[box_cols]
                if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                    _finite_box(scene, config.name)
            self.lower, self.upper = lower, upper
            if columns is not None:
                top = config.max_magnitude if config.max_magnitude is not None else scene.field_max
                if top is None or not math.isfinite(top):
                    raise ValueError(
                        "sampler=field: the scene's uniform field has no max_magnitude; "
                        "set sampler.max_magnitude"
                    )
                if top <= config.min_magnitude:
                    raise ValueError(
                        f"sampler: max_magnitude {top} must exceed min_magnitude {config.min_magnitude}"
                    )
                self.field_columns = columns
                self.field_range = (float(config.min_magnitude), float(top))
        else:
            self.lower, self.upper = _finite_box(scene, config.name)
        if isinstance(config, SobolSampler) and self.dim < 1:
            raise ValueError("sampler=sobol: the scene has no actuation")

    def check_range(self, n_samples: int) -> None:
        """Raises when the sampler cannot draw ``n_samples`` samples."""
        if isinstance(self.config, SobolSampler) and n_samples > 2**_SOBOL_BITS:
            raise ValueError(f"sampler=sobol: at most 2^{_SOBOL_BITS} samples, got n_samples={n_samples}")

    # ------------------------------------------------------------------ unit-cube points
    def _unit(self, start: int, stop: int) -> np.ndarray:
        """Points in ``[0, 1)^dim`` of the samples ``[start, stop)``."""
        cfg = self.config
        if isinstance(cfg, SobolSampler):
            qmc = _qmc()
            engine = qmc.Sobol(
                self.dim,
                scramble=cfg.scramble,
                bits=_SOBOL_BITS,
                **{_qmc_rng_kw(qmc.Sobol): np.random.default_rng(np.random.SeedSequence(self.seed))},
            )
            if start:  # scipy's fast_forward(0) on a fresh engine raises (it skips n - 1 points first)
                engine.fast_forward(start)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*balance properties.*")
                return engine.random(stop - start)
        parts = []
        for block in range(start // RNG_BLOCK, (stop - 1) // RNG_BLOCK + 1):
            b0 = block * RNG_BLOCK
            lo, hi = max(start, b0) - b0, min(stop, b0 + RNG_BLOCK) - b0
            parts.append(self._block_unit(block)[lo:hi])
        return np.concatenate(parts) if parts else np.zeros((0, self.dim))

    def _block_unit(self, block: int) -> np.ndarray:
        rng = _block_rng(self.seed, block)
        if isinstance(self.config, LHSSampler):
            qmc = _qmc()
            engine = qmc.LatinHypercube(
                self.dim, scramble=self.config.scramble, **{_qmc_rng_kw(qmc.LatinHypercube): rng}
            )
            return engine.random(RNG_BLOCK)
        if isinstance(self.config, FieldSampler) and self.field_columns is not None:
            # columns of the field: standard normals (direction) then U (magnitude); others U(0, 1)
            w = self.field_columns.stop - self.field_columns.start
            normal = rng.standard_normal((RNG_BLOCK, w))
            radius = rng.random((RNG_BLOCK, 1))
            rest = rng.random((RNG_BLOCK, self.dim))
            return np.concatenate([normal, radius, rest], axis=1)
        return rng.random((RNG_BLOCK, self.dim))

    # ------------------------------------------------------------------ public
    def sample(self, start: int, stop: int) -> np.ndarray:
        """Actuations ``(stop − start, actuation_dim)`` (float64, SI) of global samples ``[start, stop)``."""
        if not 0 <= start <= stop:
            raise ValueError(f"bad sample range [{start}, {stop})")
        if stop == start:
            return np.zeros((0, self.dim))
        x = self._unit(start, stop)
        cfg = self.config
        if isinstance(cfg, FieldSampler) and self.field_columns is not None:
            cols = self.field_columns
            w = cols.stop - cols.start
            normal, radius, rest = x[:, :w], x[:, w], x[:, w + 1 :]
            norm = np.linalg.norm(normal, axis=1, keepdims=True)
            direction = normal / np.where(norm > 0, norm, 1.0)
            direction[norm[:, 0] == 0] = np.eye(w)[0]
            u = self.lower + (self.upper - self.lower) * rest
            u[:, cols] = direction * self._magnitude(radius, w)[:, None]
            return u
        if isinstance(cfg, (UniformSampler, SobolSampler, LHSSampler, FieldSampler)):
            return self.lower + (self.upper - self.lower) * x
        raise TypeError(f"unknown sampler config {cfg!r}")  # pragma: no cover

    def _magnitude(self, unif: np.ndarray, dim: int) -> np.ndarray:
        cfg = self.config
        assert isinstance(cfg, FieldSampler)
        lo, hi = self.field_range
        if cfg.magnitude == "ball":
            return (lo**dim + unif * (hi**dim - lo**dim)) ** (1.0 / dim)
        if cfg.magnitude == "uniform":
            return lo + unif * (hi - lo)
        if cfg.magnitude == "log_uniform":
            return np.exp(math.log(lo) + unif * (math.log(hi) - math.log(lo)))
        return lo + (hi - lo) * unif**cfg.exponent


def make_sampler(config: SamplerConfig, scene: Scene, seed: int) -> Sampler:
    """The sampler of a config section for ``scene``."""
    return Sampler(config, scene, seed)
