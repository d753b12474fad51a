"""Scene configuration: typed construction of scenes from mappings (Hydra nodes) and shipped YAML files.

Only the load types listed in :data:`LOAD_TYPES` can be built — a config never names arbitrary Python
objects. Every mapping is checked for unknown keys, and errors name the offending field
(``scene.magnets[1].s``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from morphnet.physics.loads import DipoleField, Gravity, Tendon, TipForce, UniformField
from morphnet.physics.loads.base import Load
from morphnet.physics.robot import Magnet, Robot, magnet_moment
from morphnet.util.hydra import conf_dir

__all__ = ["LOAD_TYPES", "list_scenes", "load_scene_config", "scene_arguments"]

LOAD_TYPES: dict[str, type[Load]] = {
    "uniform_field": UniformField,
    "dipole_field": DipoleField,
    "gravity": Gravity,
    "tendon": Tendon,
    "tip_force": TipForce,
}

_ROBOT_KEYS = {
    "length",
    "n_joints",
    "EI",
    "GJ",
    "youngs_modulus",
    "poisson",
    "outer_diameter",
    "inner_diameter",
    "density",
    "precurvature",
    "planar",
    "layout",
    "split_at_loads",
}
_MAGNET_KEYS = {
    "s",
    "s_rel",
    "moment",
    "direction",
    "magnitude",
    "remanence",
    "diameter",
    "height",
    "length",
    "mass",
    "inertia",
}
_SCENE_KEYS = {"name", "robot", "magnets", "loads", "bounds", "description"}


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that also reads ``1e6``/``1.0e-3`` as floats (YAML 1.2 style, as OmegaConf does)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with :class:`_Loader` (no object construction)."""
    with path.open() as fh:
        return yaml.load(fh, Loader=_Loader)


def list_scenes() -> list[str]:
    """Names of the shipped scenes (``conf/scene/*.yaml``)."""
    return sorted(p.stem for p in (conf_dir() / "scene").glob("*.yaml"))


def load_scene_config(name: str) -> dict[str, Any]:
    """The mapping of a shipped scene."""
    path = conf_dir() / "scene" / f"{name}.yaml"
    if not path.is_file():
        raise ValueError(f"scene: unknown scene {name!r}; shipped scenes: {', '.join(list_scenes())}")
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ValueError(f"scene file {path.name} does not hold a mapping")
    return data


def _plain(cfg: Any) -> Any:
    """Convert OmegaConf containers to plain Python without importing OmegaConf eagerly."""
    if hasattr(cfg, "_metadata") and type(cfg).__module__.startswith("omegaconf"):
        from omegaconf import OmegaConf

        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def _check_keys(where: str, data: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def _vector(where: str, value: Any, n: int = 3) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where} must be {n} finite numbers, got {value!r}")
    return tuple(float(x) for x in arr)


def _magnet(where: str, data: Mapping[str, Any], length: float) -> Magnet:
    _check_keys(where, data, _MAGNET_KEYS)
    if ("s" in data) == ("s_rel" in data):
        raise ValueError(f"{where}: give exactly one of 's' (m) or 's_rel' (fraction of the length)")
    s = float(data["s"]) if "s" in data else float(data["s_rel"]) * length
    moment: tuple[float, float, float]
    if "moment" in data:
        mx, my, mz = _vector(f"{where}.moment", data["moment"])  # _vector checked: 3 numbers
        moment = (mx, my, mz)
    else:
        if "direction" not in data:
            raise ValueError(f"{where}: give 'moment' or 'direction' with 'magnitude' or a magnet size")
        direction = np.asarray(_vector(f"{where}.direction", data["direction"]))
        norm = float(np.linalg.norm(direction))
        if norm == 0:
            raise ValueError(f"{where}.direction must be non-zero")
        if "magnitude" in data:
            magnitude = float(data["magnitude"])
        else:
            try:
                magnitude = magnet_moment(data["remanence"], data["diameter"], data["height"])
            except KeyError as exc:
                raise ValueError(f"{where}: missing {exc.args[0]!r} (remanence, diameter, height)") from None
        mx, my, mz = (float(x) for x in direction / norm * magnitude)
        moment = (mx, my, mz)
    try:
        return Magnet(
            s=s, moment=moment, length=float(data.get("length", 0.0)), mass=float(data.get("mass", 0.0)),
            inertia=None if data.get("inertia") is None else float(data["inertia"]),
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _load(where: str, data: Mapping[str, Any]) -> Load:
    if "type" not in data:
        raise ValueError(f"{where}: missing 'type' (one of {', '.join(LOAD_TYPES)})")
    kind = data["type"]
    if kind not in LOAD_TYPES:
        raise ValueError(f"{where}.type: unknown load {kind!r} (one of {', '.join(LOAD_TYPES)})")
    params = {k: v for k, v in data.items() if k != "type"}
    cls = LOAD_TYPES[kind]
    import inspect

    allowed = set(inspect.signature(cls.__init__).parameters) - {"self"}
    _check_keys(where, params, allowed)
    try:
        return cls(**params)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def scene_arguments(cfg: Mapping[str, Any] | str) -> dict[str, Any]:
    """The checked arguments of :class:`~morphnet.physics.scene.Scene` (``robot``, ``magnets``, ``loads``,
    ``bounds``, ``name``) from a mapping or the name of a shipped scene (:meth:`Scene.from_config` builds it).

    Mapping layout (see ``conf/scene/*.yaml``)::

        name: mag3_planar
        robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, outer_diameter: 2.0e-3, planar: true}
        magnets: [{s_rel: 0.3333333, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}]
        loads: [{type: uniform_field, max_magnitude: 0.025}]
    """
    data = load_scene_config(cfg) if isinstance(cfg, str) else _plain(cfg)
    if not isinstance(data, Mapping):
        raise ValueError(f"scene config must be a mapping or a scene name, got {type(cfg).__name__}")
    _check_keys("scene", data, _SCENE_KEYS)
    robot_cfg = data.get("robot")
    if not isinstance(robot_cfg, Mapping):
        raise ValueError("scene.robot: missing robot section")
    _check_keys("scene.robot", robot_cfg, _ROBOT_KEYS)
    try:
        robot = Robot(**robot_cfg)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scene.robot: {exc}") from None
    magnets_cfg: Sequence[Mapping[str, Any]] = data.get("magnets") or []
    magnets = [_magnet(f"scene.magnets[{i}]", m, robot.length) for i, m in enumerate(magnets_cfg)]
    loads = [_load(f"scene.loads[{i}]", ld) for i, ld in enumerate(data.get("loads") or [])]
    bounds = data.get("bounds")
    if bounds is not None:
        if not isinstance(bounds, Mapping) or set(bounds) != {"lower", "upper"}:
            raise ValueError("scene.bounds must be a mapping with 'lower' and 'upper'")
        bounds = (list(bounds["lower"]), list(bounds["upper"]))
    if bounds is not None and not all(
        math.isfinite(x) or math.isinf(x)
        for x in np.r_[np.asarray(bounds[0], float), np.asarray(bounds[1], float)]
    ):
        raise ValueError("scene.bounds must not contain NaN")
    return {
        "robot": robot,
        "magnets": magnets,
        "loads": loads,
        "bounds": bounds,
        "name": str(data.get("name", "scene")),
    }
