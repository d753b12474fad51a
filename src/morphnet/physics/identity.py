"""The physical identity of a scene and of the solver settings: a readable description and its content hash.

Two scenes are the same physics when their descriptions are equal, whatever they are called: the
description holds the resolved robot (every field of :class:`~morphnet.physics.robot.Robot`), the magnets
(arc length, moment, length, mass), the loads (type and every constructor parameter), the actuation names
and box, the discretisation (joints per elastic section and a digest of the chain's joint positions, link
lengths, stiffnesses, rest angles and link masses) and :data:`~morphnet.physics.scene.PHYSICS_VERSION`.
The scene's ``name`` and ``description`` are labels, not physics, and are left out. The solver part holds
every :class:`~morphnet.physics.equilibrium.SolverOptions` field that changes an equilibrium (not
``chunk_size`` or ``device``), with the resolved tolerances.

:func:`identity_hash` is the SHA-256 of a canonical JSON encoding of such a description (numbers as
floats, non-finite ones as strings, keys sorted); :func:`first_difference` names the first field in which
two descriptions differ (``scene.robot.youngs_modulus: 1000000 in the checkpoint, 2000000 here``), and
:func:`check_identity` refuses a mismatch unless it is explicitly allowed.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.scene import Scene

__all__ = [
    "ACCEPTED",
    "ALLOW_HINT",
    "PhysicsMismatchError",
    "canonical",
    "check_identity",
    "first_difference",
    "identity_hash",
    "scene_identity",
    "solver_identity",
]

ALLOW_HINT = "allow_mismatch=true uses it anyway, for a deliberate transfer study"
"""How a refusal says the mismatch can be accepted."""

ACCEPTED = "other physics accepted with allow_mismatch=true"
"""The words of the note of an accepted mismatch."""

_SOLVER_EXCLUDED = ("chunk_size", "device")
"""Solver options that change how a batch is scheduled, not its equilibria."""


class PhysicsMismatchError(ValueError):
    """Two things that must describe the same physics (a checkpoint and a scene, a training and a test
    file, …) do not; the message names the first differing field."""


# ------------------------------------------------------------------------------------------ encoding
def canonical(value: Any, floats: bool = False) -> Any:
    """A plain JSON-able copy of ``value``: numpy scalars as Python numbers (``inf``/``nan`` as strings),
    arrays and tuples as lists, mappings with string keys, callables by their qualified name; ``floats``:
    integers as floats too (the hashed form, so that ``1000000`` and ``1.0e6`` are the same value)."""
    if value is None or isinstance(value, (bool, np.bool_, str)):
        return bool(value) if isinstance(value, np.bool_) else value
    if isinstance(value, (int, np.integer)) and not floats:
        return int(value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else str(x)
    if isinstance(value, Mapping):
        return {str(k): canonical(v, floats) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return canonical(value.tolist(), floats)
    if isinstance(value, (list, tuple)):
        return [canonical(v, floats) for v in value]
    if callable(value):
        return f"<function {getattr(value, '__module__', '?')}.{getattr(value, '__qualname__', '?')}>"
    return str(value)


def identity_hash(description: Any) -> str:
    """SHA-256 (hex) of the canonical JSON encoding of a description (numbers as floats, keys sorted)."""
    text = json.dumps(canonical(description, floats=True), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _digest(arrays: Sequence[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        arr = np.ascontiguousarray(a, dtype=np.float64)
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()[:32]


# ------------------------------------------------------------------------------------------ descriptions
def _load_type(load: Any) -> str:
    from morphnet.physics.config import LOAD_TYPES

    for key, cls in LOAD_TYPES.items():
        if type(load) is cls:
            return key
    return f"{type(load).__module__}.{type(load).__qualname__}"


def _load_parameters(load: Any) -> dict[str, Any]:
    """Every constructor parameter of a load, read back from the attribute of the same name."""
    params = [p for p in inspect.signature(type(load).__init__).parameters if p != "self"]
    return {p: canonical(getattr(load, p)) for p in params if hasattr(load, p)}


def scene_identity(scene: Scene) -> dict[str, Any]:
    """The readable physical description of ``scene`` (module docstring), in comparison order: robot,
    magnets, loads, actuation, discretisation, model version."""
    from morphnet.physics.scene import PHYSICS_VERSION

    robot = scene.robot
    disc = scene.discretisation
    mid = disc.joint_spans.mean(axis=1)
    per_section = [int(((mid >= a) & (mid <= b)).sum()) for a, b in disc.sections]
    return {
        "robot": {f.name: canonical(getattr(robot, f.name)) for f in fields(robot)},
        "magnets": [
            {"s": m.s, "moment": list(m.moment), "length": m.length, "mass": m.mass} for m in scene.magnets
        ],
        "loads": [{"type": _load_type(load), **_load_parameters(load)} for load in scene.loads],
        "actuation": list(scene.actuation_names),
        "bounds": {"lower": canonical(scene.bounds[0]), "upper": canonical(scene.bounds[1])},
        "discretisation": {
            "n_joints": disc.n_joints,
            "sections": canonical(disc.sections),
            "section_joints": per_section,
            "digest": _digest(
                [disc.joint_s, disc.link_lengths, disc.stiffness, disc.rest_angles, disc.link_mass]
            ),
        },
        "physics_version": PHYSICS_VERSION,
    }


def solver_identity(options: SolverOptions) -> dict[str, Any]:
    """The solver settings that change an equilibrium (resolved: ``tol`` filled in, ``dtype`` by name)."""
    out: dict[str, Any] = {}
    for f in fields(options):
        if f.name in _SOLVER_EXCLUDED:
            continue
        value = getattr(options, f.name)
        out[f.name] = str(value).replace("torch.", "") if f.name == "dtype" else canonical(value)
    return out


# ------------------------------------------------------------------------------------------ comparison
def _show(value: Any) -> str:
    if isinstance(value, float):
        return format(value, ".16g")
    if isinstance(value, (list, Mapping)):
        text = json.dumps(value, sort_keys=False)
        return text if len(text) <= 60 else text[:57] + "…"
    return repr(value) if isinstance(value, str) else str(value)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return bool(a == b)


def _rank(key: str) -> tuple[int, str]:
    """Comparison order of a description's keys (JSON round trips sort them): physics before layout."""
    from morphnet.physics.robot import Robot

    order = [
        *("scene", "solver", "labels", "robot", "magnets", "loads", "actuation", "bounds", "discretisation"),
        *(f.name for f in fields(Robot)),
        *("type", "s", "moment", "length", "mass", "n_joints", "sections", "section_joints", "digest"),
    ]
    return (order.index(key), "") if key in order else (len(order), key)


def _walk(a: Any, b: Any, path: str) -> tuple[str, Any, Any] | None:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        keys = sorted(dict.fromkeys([*b, *a]), key=_rank)
        for k in keys:
            sub = f"{path}.{k}" if path else str(k)
            if k not in a:
                return sub, "<absent>", b[k]
            if k not in b:
                return sub, a[k], "<absent>"
            found = _walk(a[k], b[k], sub)
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b) and not all(isinstance(x, (int, float)) for x in a + b):
            return f"{path} (entries)", len(a), len(b)
        if len(a) != len(b):
            return path, a, b
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            found = _walk(x, y, f"{path}[{i}]")
            if found:
                return found
        return None
    return None if _same(a, b) else (path, a, b)


def first_difference(
    recorded: Mapping[str, Any], here: Mapping[str, Any], recorded_as: str = "recorded", here_as: str = "here"
) -> str | None:
    """``"<field>: <value> <recorded_as>, <value> <here_as>"`` for the first field (in ``here``'s order)
    whose values differ, None when the descriptions are equal."""
    found = _walk(canonical(recorded), canonical(here), "")
    if found is None:
        return None
    path, a, b = found
    return f"{path}: {_show(a)} {recorded_as}, {_show(b)} {here_as}"


def check_identity(
    recorded: Mapping[str, Any] | None,
    here: Mapping[str, Any],
    *,
    what: str,
    recorded_as: str,
    here_as: str = "here",
    allow_mismatch: bool = False,
    unknown: str = "",
    error: Callable[[str], Exception] = PhysicsMismatchError,
) -> str | None:
    """Compare a recorded description with the one here.

    Args:
        recorded: the recorded description (None: unknown, nothing to compare).
        here: the description it must equal.
        what: the thing checked, for the messages (``"data.test_path x.h5"``).
        recorded_as, here_as: how the two values are named (``"in the checkpoint"``, ``"here"``).
        allow_mismatch: accept a difference (returned as a note) instead of raising.
        unknown: the note returned when ``recorded`` is None.
        error: the exception type raised.

    Returns:
        None when equal; the note of an accepted mismatch (``"… (allow_mismatch=true)"``) or of an unknown
        identity.

    Raises:
        ``error`` (a :class:`PhysicsMismatchError` by default) naming the first differing field.
    """
    if recorded is None:
        return unknown or f"{what}: no physics identity recorded, not compared"
    diff = first_difference(recorded, here, recorded_as, here_as)
    if diff is None:
        return None
    if allow_mismatch:
        return f"{what}: {ACCEPTED}: {diff}"
    raise error(f"{what}: other physics — {diff}; refusing it ({ALLOW_HINT})")
