"""Typed configuration of a dataset-generation job (built from the plain mapping of a Hydra config).

Every section is a frozen dataclass; :func:`morphnet.util.options.from_mapping` rejects unknown keys and
wrong types with the full key in the message (``sampler.magnitud: unknown key …``). The ``scene`` and
``solver`` sections are checked by :func:`morphnet.physics.scene.Scene.from_config` and
:meth:`morphnet.physics.equilibrium.SolverOptions.from_mapping`.

Two hashes identify a job's content (everything that changes the samples, not ``out``, ``chunk_size``,
``overwrite``, ``progress`` or ``threads``): ``config_hash`` (one shard) and ``job_hash`` (the same with
the shard index left out: equal for all shards of one job).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Union

import torch
from omegaconf import DictConfig

from morphnet.morphology import morse
from morphnet.util.hydra import plain_config
from morphnet.util.options import check_choices, from_mapping

__all__ = [
    "NON_CONTENT_KEYS",
    "FieldSampler",
    "FilterConfig",
    "GenerateConfig",
    "LHSSampler",
    "LabellerConfig",
    "SobolSampler",
    "StoreConfig",
    "UniformSampler",
    "config_diff",
    "content_config",
    "from_mapping",
    "without_new_defaults",
]

NON_CONTENT_KEYS = ("out", "chunk_size", "overwrite", "progress", "threads")
"""Top-level keys that do not change a job's samples (left out of the hashes)."""


# ------------------------------------------------------------------------------------------ sections
@dataclass(frozen=True)
class UniformSampler:
    """Independent uniform samples in the box ``scene.bounds`` (numpy generator per internal block)."""

    name: str = "uniform"


@dataclass(frozen=True)
class SobolSampler:
    """Scrambled Sobol' points (``scipy.stats.qmc.Sobol``) mapped to the box; sample ``i`` is point ``i``
    of one sequence (``fast_forward``), scrambled once from the seed."""

    name: str = "sobol"
    scramble: bool = True


@dataclass(frozen=True)
class LHSSampler:
    """Latin hypercube (``scipy.stats.qmc.LatinHypercube``) mapped to the box, stratified per internal
    block of :data:`morphnet.datagen.sampling.RNG_BLOCK` samples (each block is a Latin hypercube of its
    own; a partial last block is the head of a full one)."""

    name: str = "lhs"
    scramble: bool = True


@dataclass(frozen=True)
class FieldSampler:
    """Uniform-field vectors as magnitude × direction; other actuation columns uniform in the box.

    The direction is uniform on the circle (planar) or sphere; the magnitude law is ``ball`` (uniform in
    the ball, or the shell ``min_magnitude ≤ |B|``: ``|B|^dim`` uniform), ``uniform`` (``|B|`` uniform),
    ``log_uniform`` (``log |B|`` uniform, needs ``min_magnitude > 0``) or ``power``
    (``|B| = min + (max − min) U^exponent``). ``max_magnitude`` defaults to the scene's field bound.
    """

    name: str = "field"
    magnitude: str = "ball"
    min_magnitude: float = 0.0
    max_magnitude: float | None = None
    exponent: float = 1.0


SamplerConfig = Union[UniformSampler, SobolSampler, LHSSampler, FieldSampler]  # noqa: UP007
"""A ``sampler`` section: the dataclass whose ``name`` default is the section's ``name``."""


@dataclass(frozen=True)
class LabellerConfig:
    """Morse labelling: every strategy in ``strategies`` (``morse.describe``) with ambiguity ``tol`` (rad)."""

    strategies: tuple[str, ...] = ("initial", "distal", "max")
    tol: float = 1e-6
    n_directions: int = 1000
    tau: float | str = "default"
    """Tolerance of the robust ``max``: ``default``, a number, or ``certifiable`` (from the discretisation
    error estimate; needs ``store.certify``), see :func:`morphnet.morphology.certify.label_equilibria`."""


@dataclass(frozen=True)
class StoreConfig:
    """What is written and how (each field is documented where it is declared)."""

    projections: bool | tuple[str, ...] | None = None
    """Strategies whose ``v·t_k`` profile is stored; None = ``[initial]`` if labelled, True = all, False =
    none."""
    directions: bool | tuple[str, ...] | None = None
    """Strategies whose direction is stored; None = ``[max]`` if labelled, True/False as for
    ``projections``."""
    positions: bool = False
    """Store ``positions (n, N + 2, 3)``."""
    hysteresis: bool = False
    """Store ``hysteresis/<s>`` per labelled strategy: whether another stable class than the default rule's
    exists for the sample's actuation on a swept path (:func:`morphnet.tracing.hysteresis.hysteresis_flags`:
    the field rotated a turn up and a turn down about the sample, or the straight paths from the box's
    corners; costs a trace per sample)."""
    hysteresis_steps: int = 72
    """Steps of each swept turn (or corner path)."""
    certify: bool = True
    """Store ``certified/<s>`` per labelled strategy and the discretisation error estimate ``error/tangent``,
    ``error/tip``, ``error/min_eigenvalue`` (:func:`morphnet.morphology.certify.certify`: one warm-started
    solve with half the joints per sample, 5–40 % of the solve + label time)."""
    compression: str = "gzip"
    """``gzip``, ``lzf`` or ``none`` (always with the shuffle filter and fletcher32)."""
    compression_level: int = 4
    """Gzip level."""
    hdf5_chunk: int = 4096
    """Rows per HDF5 chunk."""


@dataclass(frozen=True)
class FilterConfig:
    """``exclude_unconverged``: drop samples whose status is not CONVERGED (counted in the file)."""

    exclude_unconverged: bool = False


@dataclass(frozen=True)
class GenerateConfig:
    """A generation job (one shard of it; each field is documented where it is declared)."""

    scene: str | dict[str, Any]
    """Scene mapping (``conf/scene/*.yaml``) or a shipped scene's name."""
    out: str
    """Output file; with ``num_shards > 1`` shard ``i`` writes ``<stem>-shard-<i>-of-<n><suffix>``."""
    solver: Mapping[str, Any] = field(default_factory=dict)
    """``SolverOptions`` fields (``conf/solver/default.yaml``)."""
    sampler: SamplerConfig = field(default_factory=FieldSampler)
    labeller: LabellerConfig = field(default_factory=LabellerConfig)
    store: StoreConfig = field(default_factory=StoreConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    n_samples: int = 10000
    """Samples of the whole job (all shards)."""
    seed: int = 0
    """The job's seed; sample ``i`` depends only on ``(seed, i)`` (and the sampler)."""
    chunk_size: int = 65536
    """Samples per resumable part (rounded to whole solve blocks)."""
    block_size: int = 4096
    """Samples solved and labelled together — the deterministic unit (results can depend on the batch
    composition at round-off level, so blocks are fixed by the global index)."""
    shard: int = 0
    """This job covers blocks ``[⌊shard·B/n⌋, ⌊(shard+1)·B/n⌋)`` of ``B`` blocks (``n = num_shards``)."""
    num_shards: int = 1
    """Shards of the whole job (see ``shard``)."""
    overwrite: bool = False
    """Replace an existing file / work directory of another config."""
    device: str = "cpu"
    """Solver device."""
    dtype: str = "float64"
    """Solver precision."""
    threads: int | None = None
    """CPU threads of the job: ``torch.set_num_threads(threads)`` (None = torch's default; in a Slurm job its
    CPUs per task), then that many solve blocks computed at a time, each on one thread. Not part of the
    hash: the samples do not depend on it."""
    progress: bool = True
    """Show progress on stderr (a tqdm bar on a terminal, else a few plain lines)."""

    def __post_init__(self) -> None:
        for name in ("n_samples", "chunk_size", "block_size", "num_shards"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")
        if not 0 <= self.shard < self.num_shards:
            raise ValueError(f"shard must be in [0, num_shards={self.num_shards}), got {self.shard}")
        if not str(self.out):
            raise ValueError("out must name the output file")
        if self.dtype not in ("float64", "float32"):
            raise ValueError(f"dtype must be float64 or float32, got {self.dtype!r}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1 or null, got {self.threads}")
        lab = self.labeller
        check_choices(lab.strategies, morse.STRATEGIES, "labeller.strategies", "strategy")
        if len(set(lab.strategies)) != len(lab.strategies):
            raise ValueError(f"labeller.strategies has duplicates: {list(lab.strategies)}")
        if not lab.tol >= 0:
            raise ValueError(f"labeller.tol must be >= 0, got {lab.tol}")
        if lab.n_directions < 1:
            raise ValueError(f"labeller.n_directions must be >= 1, got {lab.n_directions}")
        if isinstance(lab.tau, str):
            if lab.tau not in ("default", "certifiable"):
                raise ValueError(f"labeller.tau must be a number, default or certifiable, got {lab.tau!r}")
            if lab.tau == "certifiable" and not self.store.certify:
                raise ValueError("labeller.tau=certifiable needs store.certify=true (the error estimate)")
        elif not (math.isfinite(lab.tau) and lab.tau > 0):
            raise ValueError(f"labeller.tau must be a positive number, default or certifiable, got {lab.tau}")
        st = self.store
        if st.compression not in ("gzip", "lzf", "none"):
            raise ValueError(f"store.compression must be gzip, lzf or none, got {st.compression!r}")
        if not 0 <= st.compression_level <= 9:
            raise ValueError(f"store.compression_level must be in 0..9, got {st.compression_level}")
        if st.hdf5_chunk < 1:
            raise ValueError(f"store.hdf5_chunk must be >= 1, got {st.hdf5_chunk}")
        if st.hysteresis_steps < 1:
            raise ValueError(f"store.hysteresis_steps must be >= 1, got {st.hysteresis_steps}")
        self.stored_strategies("projections")
        self.stored_strategies("directions")
        smp = self.sampler
        if isinstance(smp, FieldSampler):
            if smp.magnitude not in ("ball", "uniform", "log_uniform", "power"):
                raise ValueError(
                    f"sampler.magnitude must be ball, uniform, log_uniform or power, got {smp.magnitude!r}"
                )
            if smp.min_magnitude < 0 or (
                smp.max_magnitude is not None and smp.max_magnitude <= smp.min_magnitude
            ):
                raise ValueError("sampler: need 0 <= min_magnitude < max_magnitude")
            if smp.magnitude == "log_uniform" and smp.min_magnitude <= 0:
                raise ValueError("sampler.magnitude=log_uniform needs min_magnitude > 0")
            if smp.exponent <= 0:
                raise ValueError(f"sampler.exponent must be positive, got {smp.exponent}")

    # ------------------------------------------------------------------ derived
    def stored_strategies(self, what: str) -> tuple[str, ...]:
        """Strategies whose ``projections`` or ``directions`` are written."""
        value = getattr(self.store, what)
        strategies = self.labeller.strategies
        if value is None:
            default = "initial" if what == "projections" else "max"
            return (default,) if default in strategies else ()
        if value is True:
            return tuple(strategies)
        if value is False:
            return ()
        bad = [s for s in value if s not in strategies]
        if bad:
            raise ValueError(f"store.{what}: {bad[0]!r} is not one of labeller.strategies {list(strategies)}")
        return tuple(dict.fromkeys(value))

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch.float64 if self.dtype == "float64" else torch.float32

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping (lists, not tuples) of the whole config."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GenerateConfig:
        """Build and check a config from a plain mapping (e.g. a resolved Hydra config)."""
        return from_mapping(cls, data, "")


def _plain(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def content_config(cfg: GenerateConfig, with_shard: bool = True) -> dict[str, Any]:
    """The part of the config that determines the samples (plus the package and physics versions)."""
    from morphnet.physics.scene import PHYSICS_VERSION
    from morphnet.util.version import __version__

    data = {k: v for k, v in cfg.to_dict().items() if k not in NON_CONTENT_KEYS}
    if isinstance(cfg.scene, str):
        from morphnet.physics.config import load_scene_config

        data["scene"] = _plain(load_scene_config(cfg.scene))
    if not with_shard:
        data.pop("shard")
    data["package_version"] = __version__
    data["physics_version"] = PHYSICS_VERSION
    return without_new_defaults(data)


def without_new_defaults(content: dict[str, Any]) -> dict[str, Any]:
    """``content`` without the keys added since files were first written that hold their defaults
    (``labeller.tau: default``), so the content of those files and their hashes stay what they were."""
    lab = content.get("labeller")
    if isinstance(lab, Mapping) and lab.get("tau") == "default":
        content = {**content, "labeller": {k: v for k, v in lab.items() if k != "tau"}}
    return content


def config_hash(data: Mapping[str, Any]) -> str:
    """SHA-256 of a canonical JSON encoding."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, Mapping):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: data}


def config_diff(a: Mapping[str, Any], b: Mapping[str, Any], limit: int = 6) -> str:
    """Human-readable list of the keys whose values differ (``n_samples: 100 → 200``)."""
    fa, fb = _flatten(a), _flatten(b)
    keys = sorted(k for k in set(fa) | set(fb) if fa.get(k, "<absent>") != fb.get(k, "<absent>"))
    parts = [f"{k}: {fa.get(k, '<absent>')!r} → {fb.get(k, '<absent>')!r}" for k in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"… {len(keys) - limit} more")
    return "; ".join(parts) if parts else "(no difference in the content keys)"


def config_from_hydra(cfg: DictConfig) -> GenerateConfig:
    """Typed job config from the composed Hydra config (missing or unknown keys are errors)."""
    return GenerateConfig.from_dict(plain_config(cfg, "out=FILE.h5"))
