"""Typed config dataclasses from plain mappings (a resolved Hydra node, YAML, JSON, keyword dicts).

:func:`from_mapping` builds a dataclass from a mapping and checks it against the field annotations: an
unknown key, a missing value or a value of the wrong type is a ``ValueError`` naming the full key
(``sampler.magnitud: unknown key (allowed: …)``, ``labeller.tol: expected a number, got 'small'``), and a
``ValueError`` or ``TypeError`` of the dataclass's ``__post_init__`` is re-raised as a ``ValueError``
prefixed with the section (``solver: steps must be >= 1, got 0``).

Supported annotations: ``bool``, ``int`` (an integral float is accepted), ``float`` (an int is accepted),
``str``, ``Any``, ``X | None`` and other unions (the first option that fits), ``tuple[X, ...]``,
``list[X]`` and ``Sequence[X]`` (from any non-string iterable), ``dict[K, V]`` and ``Mapping[K, V]``,
nested dataclasses, and unions of dataclasses told apart by their ``name`` field (its default is the tag).
"""

from __future__ import annotations

import dataclasses
import numbers
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, TypeVar, Union

__all__ = ["check_choices", "from_mapping"]

T = TypeVar("T")


def from_mapping(cls: type[T], data: Any, where: str = "", *, fixed: Mapping[str, Any] | None = None) -> T:
    """Instantiate dataclass ``cls`` from mapping ``data``, checking keys and value types.

    Args:
        cls: a dataclass.
        data: its fields by name (absent ones keep their defaults).
        where: dotted key of the section (``"solver"``, ``"data.points"``; ``""`` at the top level), the
            prefix of every error message.
        fixed: fields set by the caller, not from ``data`` (they are not allowed keys there and are passed
            to ``cls`` unchecked, e.g. a working ``dtype``).

    Raises:
        ValueError: ``data`` is not a mapping, has a key that is not an init field of ``cls`` (the message
            names ``where.key`` and lists the allowed keys), lacks a required one, has a value of the wrong
            type, or ``cls`` rejects a value (``ValueError``/``TypeError`` of ``__post_init__``).
    """
    label = where or "config"
    if not isinstance(data, Mapping):
        raise ValueError(f"{label}: expected a mapping, got {data!r}")
    given = dict(fixed or {})
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in given]  # type: ignore[arg-type]
    names = [f.name for f in fields]
    unknown = sorted(str(k) for k in data if k not in names)
    if unknown:
        raise ValueError(f"{_key(where, unknown[0])}: unknown key (allowed: {', '.join(sorted(names))})")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in fields:
        key = _key(where, f.name)
        if f.name in data:
            kwargs[f.name] = _coerce(data[f.name], hints[f.name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ValueError(f"{key}: missing value")
    try:
        return cls(**kwargs, **given)
    except (TypeError, ValueError) as exc:
        message = str(exc)
        raise ValueError(message if not where or _names(message, where) else f"{where}: {message}") from None


def check_choices(values: Sequence[str], allowed: Sequence[str], where: str, what: str) -> None:
    """A ``ValueError`` unless ``values`` is a non-empty selection from ``allowed``
    (``strategies must not be empty``, ``strategies: unknown strategy 'x' (one of initial, distal)``)."""
    if not values:
        raise ValueError(f"{where} must not be empty")
    for value in values:
        if value not in allowed:
            raise ValueError(f"{where}: unknown {what} {value!r} (one of {', '.join(allowed)})")


# ------------------------------------------------------------------------------------------ internals
def _key(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _names(message: str, where: str) -> bool:
    """Whether ``message`` already starts with the section's key (``labeller.tol must …``)."""
    n = len(where)
    return message[:n].lower() == where.lower() and message[n : n + 1] in ("", ".", ":", " ", "[", "=")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _items(value: Any, where: str) -> list[Any]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
        raise ValueError(f"{where}: expected a list, got {value!r}")
    return list(value)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` checked against (and converted to) annotation ``tp``; a ``ValueError`` naming ``where``."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return _union(value, typing.get_args(tp), where)
    if tp is Any:
        return value
    if origin is tuple:
        item = typing.get_args(tp)[0]
        return tuple(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(_items(value, where)))
    if origin in (list, Sequence) or tp in (list, Sequence):
        (item,) = typing.get_args(tp) or (Any,)
        return [_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(_items(value, where))]
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: expected a mapping, got {value!r}")
        _, item = typing.get_args(tp) or (Any, Any)
        return {k: _coerce(v, item, f"{where}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, where)
    raise TypeError(f"{where}: unsupported config type {tp!r}")  # pragma: no cover - a schema bug


def _union(value: Any, options: tuple[Any, ...], where: str) -> Any:
    if value is None and type(None) in options:
        return None
    choices = [o for o in options if o is not type(None)]
    tags = _tags(choices)
    if tags:  # dataclasses told apart by their `name`
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: expected a mapping with a 'name', got {value!r}")
        name = value.get("name")
        if name not in tags:
            kind = where.rsplit(".", 1)[-1].split("[", 1)[0] or "name"
            raise ValueError(f"{_key(where, 'name')}: unknown {kind} {name!r} (one of {', '.join(tags)})")
        return from_mapping(tags[name], value, where)
    for option in choices:
        try:
            return _coerce(value, option, where)
        except ValueError:
            continue
    raise ValueError(f"{where}: expected {' or '.join(_type_name(o) for o in options)}, got {value!r}")


def _tags(options: list[Any]) -> dict[str, type] | None:
    """``{name default: dataclass}`` when every option is a dataclass with a distinct default ``name``."""
    tags: dict[str, type] = {}
    for option in options:
        if not (isinstance(option, type) and dataclasses.is_dataclass(option)):
            return None
        name = {f.name: f.default for f in dataclasses.fields(option)}.get("name")
        if not isinstance(name, str) or name in tags:
            return None
        tags[name] = option
    return tags if len(tags) > 1 else None
