"""The physical identity of labelled data: scene and solver (:mod:`morphnet.physics.identity`) and labeller.

Datasets (root attributes), surrogate checkpoints (metadata), their calibrations and trace files record

* ``identity``: the readable description ``{"scene": …, "solver": …, "labels": …}`` (a trace file: the
  scene only),
* ``scene_hash``: :func:`~morphnet.physics.identity.identity_hash` of ``{"scene": …}``,
* ``physics_hash``: the hash of the whole description — what the labels of a sample mean.

:func:`recorded_identity` reads it back from a file's attributes or a checkpoint's metadata; a file or
checkpoint written before identities were recorded gets the identity recomputed from the scene, solver and
labeller config it does record (with the labelling of that time, version 1; ``how == "recomputed"``, said
in every note), or none (``"unknown"``) when
it records no scene config. :func:`compare` checks a recorded identity against the physics here, part
``"scene"`` (a scene to predict or trace with) or ``"physics"`` (data whose labels are compared or
trained on), and refuses a mismatch naming the first differing field unless ``allow_mismatch``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from morphnet.physics.identity import PhysicsMismatchError, check_identity, identity_hash, scene_identity

if TYPE_CHECKING:
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.scene import Scene

__all__ = [
    "LABEL_VERSION",
    "PARTS",
    "PhysicsMismatchError",
    "Recorded",
    "compare",
    "identity_attrs",
    "labels_identity",
    "physics_identity",
    "recorded_identity",
]

LABEL_VERSION = 2
"""Version of the Morse labelling (:mod:`morphnet.morphology.morse`) whose labels a dataset holds: raise it
when a strategy's labels change for the same equilibria, so that data labelled before is told apart.
1: ``max`` the exact maximum over the sphere (every record written before identities were recorded has
these labels); 2: ``max`` the robust maximum of the τ-count (the exact one is ``max_exact``)."""

_FIRST_LABEL_VERSION = 1
"""The labelling of records written before identities were recorded."""

PARTS = ("scene", "physics")
"""What :func:`compare` checks: the scene only, or scene, solver and labeller."""


def labels_identity(
    tol: float = 1e-6, n_directions: int = 1000, version: int = LABEL_VERSION, tau: float | str = "default"
) -> dict[str, Any]:
    """The labeller settings that change a label (``labeller.tol``, ``labeller.n_directions``,
    ``labeller.tau`` where it is not the default) and the labelling's ``version`` (:data:`LABEL_VERSION`)."""
    out: dict[str, Any] = {"version": int(version), "tol": float(tol), "n_directions": int(n_directions)}
    if tau != "default":
        out["tau"] = tau if isinstance(tau, str) else float(tau)
    return out


def physics_identity(
    scene: Scene,
    options: SolverOptions,
    tol: float = 1e-6,
    n_directions: int = 1000,
    tau: float | str = "default",
) -> dict[str, Any]:
    """``{"scene", "solver", "labels"}``: the whole identity of data solved and labelled with these."""
    from morphnet.physics.identity import solver_identity

    return {
        "scene": scene_identity(scene),
        "solver": solver_identity(options),
        "labels": labels_identity(tol, n_directions, tau=tau),
    }


def identity_attrs(identity: Mapping[str, Any]) -> dict[str, Any]:
    """``scene_hash``, ``physics_hash`` (None without a solver or labeller part) and ``identity`` of a
    description, as recorded in files and checkpoints."""
    whole = "solver" in identity and "labels" in identity
    return {
        "scene_hash": identity_hash({"scene": identity["scene"]}),
        "physics_hash": identity_hash(dict(identity)) if whole else None,
        "identity": dict(identity),
    }


@dataclass(frozen=True)
class Recorded:
    """An identity read back from a record.

    Attributes:
        identity: the description (None: unknown).
        how: ``"recorded"``, ``"recomputed"`` (from the recorded config of a record written before
            identities were) or ``"unknown"``.
        note: what was assumed while recomputing (e.g. the physics model version), or "".
    """

    identity: dict[str, Any] | None
    how: str
    note: str = ""

    def part(self, part: str) -> dict[str, Any] | None:
        """``{"scene": …}`` or the whole description; None where this record lacks it."""
        if part not in PARTS:
            raise ValueError(f"part must be one of {PARTS}, got {part!r}")
        if self.identity is None or "scene" not in self.identity:
            return None
        if part == "scene":
            return {"scene": self.identity["scene"]}
        if "solver" not in self.identity or "labels" not in self.identity:
            return None
        return dict(self.identity)

    @property
    def scene_hash(self) -> str | None:
        part = self.part("scene")
        return None if part is None else identity_hash(part)

    @property
    def physics_hash(self) -> str | None:
        part = self.part("physics")
        return None if part is None else identity_hash(part)


def _mapping(value: Any) -> dict[str, Any] | None:
    if isinstance(value, Mapping):
        return dict(value)
    if isinstance(value, (str, bytes)):
        text = value.decode() if isinstance(value, bytes) else value
        try:
            out = json.loads(text)
        except ValueError:
            import yaml

            try:
                out = yaml.safe_load(text)
            except yaml.YAMLError:
                return None
        return dict(out) if isinstance(out, Mapping) else None
    return None


def recorded_identity(record: Mapping[str, Any]) -> Recorded:
    """The identity a dataset's or trace file's root attributes, or a checkpoint's metadata, record
    (module docstring)."""
    recorded = _mapping(record.get("identity"))
    if recorded is not None and "scene" in recorded:
        return Recorded(recorded, "recorded")
    if "scene_config" in record or "spec" in record:  # checkpoint metadata
        scene_cfg: Any = record.get("scene_config") or None
        solver, labeller, dtype = record.get("solver"), record.get("labeller"), record.get("dtype")
        version = record.get("physics_version")
    else:  # a file's attributes: its config
        config = _mapping(record.get("config")) or {}
        scene_cfg = config.get("scene")
        solver, labeller, dtype = config.get("solver"), config.get("labeller"), config.get("dtype")
        version = record.get("physics_version", 1 if "config_hash" in record else None)
    if not scene_cfg:
        return Recorded(None, "unknown")
    return _recompute(scene_cfg, solver, labeller, dtype, version)


def _recompute(scene_cfg: Any, solver: Any, labeller: Any, dtype: Any, version: Any) -> Recorded:
    import torch

    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.identity import solver_identity
    from morphnet.physics.scene import PHYSICS_VERSION, Scene

    try:
        scene = Scene.from_config(scene_cfg)
        dt = torch.float32 if dtype == "float32" else torch.float64
        options = SolverOptions.from_mapping(dict(solver or {}), dt, "cpu")
    except (TypeError, ValueError):
        return Recorded(None, "unknown")
    lab = labeller if isinstance(labeller, Mapping) else {}
    identity = {
        "scene": scene_identity(scene),
        "solver": solver_identity(options),
        "labels": labels_identity(
            float(lab.get("tol", 1e-6)), int(lab.get("n_directions", 1000)), _FIRST_LABEL_VERSION
        ),
    }
    note = ""
    if isinstance(version, int):
        identity["scene"]["physics_version"] = version
    else:
        note = f"physics model version not recorded, assumed {PHYSICS_VERSION}"
    return Recorded(identity, "recomputed", note)


def compare(
    recorded: Recorded,
    here: Mapping[str, Any],
    *,
    part: str,
    what: str,
    recorded_as: str,
    here_as: str = "here",
    allow_mismatch: bool = False,
    error: type[Exception] = PhysicsMismatchError,
) -> str | None:
    """Check ``recorded`` against the identity ``here`` (``part`` of it, see :data:`PARTS`).

    Returns:
        None when equal and recorded; otherwise a one-line note for the report: an accepted mismatch
        (``allow_mismatch``), an identity recomputed from an older record's config, or an unknown one.

    Raises:
        ``error`` (a :class:`PhysicsMismatchError` by default) naming the first differing field, unless
        ``allow_mismatch``.
    """
    mine = recorded.part(part)
    theirs = Recorded(dict(here), "recorded").part(part)
    if theirs is None:
        raise ValueError(f"compare: the identity here has no {part} part")
    older = {
        "recomputed": "written before physics identities were recorded: compared the physics recomputed "
        "from its recorded config" + (f" ({recorded.note})" if recorded.note else ""),
        "unknown": "records no physics identity and no scene config: only its scene name and actuation "
        "were compared",
    }.get(recorded.how, "")
    if mine is None and recorded.how == "recorded":
        older = f"records no {part} identity: only its scene was compared"
        mine = recorded.part("scene")
        theirs = {"scene": theirs["scene"]}
    note = check_identity(
        mine,
        theirs,
        what=what,
        recorded_as=recorded_as,
        here_as=here_as,
        allow_mismatch=allow_mismatch,
        unknown=f"{what}: {older}",
        error=lambda message: error(message + (f" [{older}]" if older and mine is not None else "")),
    )
    if note is None and older:
        return f"{what}: {older}"
    if note is not None and older and mine is not None:
        return f"{note} [{older}]"
    return note
