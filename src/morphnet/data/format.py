"""The morphnet HDF5 dataset format (version 1): names, dtypes and shapes of every dataset.

One dataset per field, sample axis first, chunked along samples and compressed (shuffle + gzip/lzf,
fletcher32 checksums). ``B`` = samples in the file, ``n_u`` = actuation width, ``N`` joints, ``d`` DoF
per joint, ``s`` = a direction strategy (:data:`morphnet.morphology.morse.STRATEGIES`):

=========================  ======================  =========  ==============================================
dataset                    shape                   dtype      content
=========================  ======================  =========  ==============================================
``sample_index``           ``(B,)``                int64      global sample index (``seed``, index → sample)
``actuation``              ``(B, n_u)``            float64    the solver's input, SI (``actuation_names``)
``labels/<s>``             ``(B,)``                int16      Morse count; −1 where the state is non-finite
``margins/<s>``            ``(B,)``                float32    angular margin (rad); NaN where non-finite
``ambiguous/<s>``          ``(B,)``                bool       margin < labeller tol (or non-finite)
``hysteresis/<s>``         ``(B,)``                bool       another stable class on a swept path (option)
``certified/<s>``          ``(B,)``                bool       label certified against the discretisation error
``error/tangent``          ``(B,)``                float32    estimated link tangent error, largest link (rad)
``error/tip``              ``(B,)``                float32    estimated tip position error / L
``error/min_eigenvalue``   ``(B,)``                float32    estimated error of ``min_eigenvalue``
``directions/<s>``         ``(B, 3)``              float32    direction used (default: ``max`` only)
``projections/<s>``        ``(B, N + 1)``          float32    ``v·t_k`` for every link (default: ``initial``)
``theta``                  ``(B, N, d)``           float32    joint coordinates
``positions``              ``(B, N + 2, 3)``       float32    only with ``store.positions=true``
``converged``              ``(B,)``                bool       status == CONVERGED
``stable``                 ``(B,)``                bool       positive-definite Hessian
``status``                 ``(B,)``                uint8      :class:`morphnet.physics.equilibrium.Status`
``min_eigenvalue``         ``(B,)``                float32    ``λ_min(K^-½ H K^-½)``
``residual``               ``(B,)``                float32    ``‖∇U‖`` (EI/L)
``iterations``             ``(B,)``                int32      Newton iterations
=========================  ======================  =========  ==============================================

A *step dataset* (``morphnet-simulate steps.n=…``, root attribute ``kind = "steps"``) holds actuation steps
instead of static equilibria: its ``inputs`` attribute names the fields a surrogate reads,
``["actuation_before", "actuation"]`` (each ``(B, n_u)``), its ``labels/<s>``, ``margins/<s>``,
``ambiguous/<s>`` and ``theta`` describe the state after the motion, ``converged`` says the motion settled
without failing, and it adds ``quasi_static/<s>``, ``static/<s>``, ``start/<s>``, ``transient/<s>``,
``settling_time``, ``motion_status`` and ``failed`` (:func:`morphnet.dynamics.snap.step_dataset`). A file
without ``inputs`` reads ``["actuation"]``.

The ``certified/<s>`` and ``error/*`` datasets are written with ``store.certify`` (files written before it
have none). Root attributes: see :data:`REQUIRED_ATTRS` (JSON-encoded where :data:`JSON_ATTRS` says so);
files written since physics identities are recorded also hold ``scene_hash``, ``physics_hash`` and the
readable ``identity`` of their scene, solver and labeller (:mod:`morphnet.morphology.identity`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "BASELINES",
    "DATASET_FORMAT",
    "DIAGNOSTICS",
    "ERROR_FIELDS",
    "FORMAT_VERSION",
    "JSON_ATTRS",
    "REQUIRED_ATTRS",
    "SUPPORTED_VERSIONS",
    "field_specs",
    "input_fields",
    "input_names",
]

DATASET_FORMAT = "morphnet-dataset"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)

DIAGNOSTICS: dict[str, np.dtype] = {
    "converged": np.dtype(bool),
    "stable": np.dtype(bool),
    "status": np.dtype(np.uint8),
    "min_eigenvalue": np.dtype(np.float32),
    "residual": np.dtype(np.float32),
    "iterations": np.dtype(np.int32),
}

REQUIRED_ATTRS = (
    "format",
    "format_version",
    "config",
    "config_hash",
    "job_hash",
    "actuation_names",
    "class_names",
    "strategies",
    "fields",
    "scene",
    "seed",
    "n_samples",
    "n_requested",
    "job_n_samples",
    "sample_offset",
    "shard",
    "num_shards",
    "package_version",
    "n_joints",
    "dof",
    "excluded_unconverged",
)
"""Every file has these root attributes. ``n_samples`` = rows in the file, ``n_requested`` = samples drawn
for its global range ``[sample_offset, sample_offset + n_requested)`` (they differ by
``excluded_unconverged``), ``job_n_samples`` = samples of the whole job over all shards."""

ERROR_FIELDS = ("error/tangent", "error/tip", "error/min_eigenvalue")
"""Discretisation error estimates stored with ``store.certify``."""

JSON_ATTRS = ("actuation_names", "class_names", "strategies", "fields", "shards", "identity", "inputs")

BASELINES = ("quasi_static", "static")
"""Label fields of a step dataset that predict its ``labels/<s>`` without the dynamics (``<name>/<s>``):
the end of the quasi-static ramp from the same start, and the static equilibrium at the final actuation."""


def input_fields(attrs: Mapping[str, Any]) -> list[str]:
    """The fields a surrogate reads from a file with root attributes ``attrs`` (its ``inputs``; default
    ``["actuation"]``)."""
    return [str(f) for f in attrs.get("inputs") or ["actuation"]]


def input_names(actuation_names: Sequence[str], fields: Sequence[str]) -> list[str]:
    """Column names of the input fields side by side: ``actuation`` keeps the actuation names,
    ``actuation_<tag>`` suffixes them (``B_x_before``)."""
    out: list[str] = []
    for f in fields:
        tag = f.removeprefix("actuation")
        out += [f"{n}{tag}" for n in actuation_names]
    return out


def field_specs(
    strategies: Sequence[str],
    n_u: int,
    n_joints: int,
    dof: int,
    *,
    directions: Sequence[str] = ("max",),
    projections: Sequence[str] = ("initial",),
    positions: bool = False,
    hysteresis: Sequence[str] = (),
    certified: Sequence[str] = (),
) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """``{dataset name: (dtype, per-sample shape)}`` of a file, in writing order."""
    specs: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
        "sample_index": (np.dtype(np.int64), ()),
        "actuation": (np.dtype(np.float64), (n_u,)),
    }
    for s in strategies:
        specs[f"labels/{s}"] = (np.dtype(np.int16), ())
        specs[f"margins/{s}"] = (np.dtype(np.float32), ())
        specs[f"ambiguous/{s}"] = (np.dtype(bool), ())
    for s in hysteresis:
        specs[f"hysteresis/{s}"] = (np.dtype(bool), ())
    for s in certified:
        specs[f"certified/{s}"] = (np.dtype(bool), ())
    if certified:
        for name in ERROR_FIELDS:
            specs[name] = (np.dtype(np.float32), ())
    for s in directions:
        specs[f"directions/{s}"] = (np.dtype(np.float32), (3,))
    for s in projections:
        specs[f"projections/{s}"] = (np.dtype(np.float32), (n_joints + 1,))
    specs["theta"] = (np.dtype(np.float32), (n_joints, dof))
    if positions:
        specs["positions"] = (np.dtype(np.float32), (n_joints + 2, 3))
    for name, dt in DIAGNOSTICS.items():
        specs[name] = (dt, ())
    return specs
