"""The surrogate network: actuation encoder (normalisation + field features) and an MLP with one
classification head per direction strategy and an optional regression head.

Pure torch (no Lightning, Hydra or h5py), so that :class:`morphnet.Surrogate` loads and predicts with torch
alone. The architecture is described completely by a plain JSON-able ``spec`` mapping (see
:func:`make_spec`); the normalisation statistics are buffers, so they travel in every ``state_dict``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["ACTIVATIONS", "ActuationEncoder", "MorphNet", "build_net", "field_columns", "make_spec"]

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "silu": nn.SiLU,
    "gelu": nn.GELU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "mish": nn.Mish,
}

FEATURES = ("raw", "field")
"""Input feature sets: ``raw`` is the standardised actuation; ``field`` adds the field magnitude
(scaled by its training maximum) and the unit field direction (plus angle harmonics in a plane)."""

_FIELD_NAME = re.compile(r"^B_([xyz])$")
_EPS = 1e-12  # field magnitudes below this (tesla) count as zero; the direction is then 0


def field_columns(actuation_names: Sequence[str]) -> list[int]:
    """Columns of a uniform field (``B_x``, ``B_y``, ``B_z``) in an actuation layout ([] when absent)."""
    return [i for i, n in enumerate(actuation_names) if _FIELD_NAME.match(str(n))]


def make_spec(
    *,
    actuation_names: Sequence[str],
    strategies: Sequence[str],
    num_classes: Mapping[str, int],
    hidden: int = 256,
    depth: int = 3,
    activation: str = "silu",
    dropout: float = 0.0,
    residual: bool = False,
    layer_norm: bool = False,
    features: str | Sequence[str] = "auto",
    harmonics: int = 0,
    regression: str | None = None,
    regression_shape: Sequence[int] | None = None,
) -> dict[str, Any]:
    """A validated, JSON-able architecture description for :class:`MorphNet`.

    Args:
        actuation_names: the scene's actuation layout (input columns, in order).
        strategies: direction strategies, one classification head each.
        num_classes: classes per strategy (counts ``0 … C - 1``).
        hidden: width of the hidden layers.
        depth: number of hidden layers (≥ 1).
        activation: one of :data:`ACTIVATIONS`.
        dropout: dropout probability after each hidden activation.
        residual: skip connections around the hidden-to-hidden layers.
        layer_norm: LayerNorm before each hidden activation.
        features: ``"auto"`` (``field`` features when the actuation holds ``B_*`` columns), or a list out
            of :data:`FEATURES`.
        harmonics: with ``field`` features of a planar (two-column) field, also ``cos kφ, sin kφ`` of the
            field angle for ``k = 2 … harmonics``.
        regression: name of the regression target (``None`` for none).
        regression_shape: per-sample shape of the regression target.

    Raises:
        ValueError: naming the offending field.
    """
    names = [str(n) for n in actuation_names]
    if not names:
        raise ValueError("model: the actuation layout is empty")
    strategies = [str(s) for s in strategies]
    if not strategies:
        raise ValueError("model: no direction strategy to predict")
    classes = {str(k): int(v) for k, v in num_classes.items()}
    for s in strategies:
        if classes.get(s, 0) < 2:
            raise ValueError(f"model.num_classes.{s} must be >= 2, got {classes.get(s)}")
    if int(hidden) < 1 or int(depth) < 1:
        raise ValueError(f"model.hidden and model.depth must be >= 1, got {hidden}, {depth}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"model.activation: unknown {activation!r} (one of {', '.join(ACTIVATIONS)})")
    if not 0.0 <= float(dropout) < 1.0:
        raise ValueError(f"model.dropout must lie in [0, 1), got {dropout}")
    cols = field_columns(names)
    if features == "auto":
        feats = ["raw", "field"] if cols else ["raw"]
    else:
        feats = [str(f) for f in ([features] if isinstance(features, str) else features)]
        unknown = [f for f in feats if f not in FEATURES]
        if unknown or not feats:
            raise ValueError(
                f"model.features: unknown {unknown or feats!r} (use 'auto' or a list of {FEATURES})"
            )
        if "field" in feats and not cols:
            raise ValueError(
                f"model.features: 'field' needs B_x/B_y/B_z actuation columns, layout is {names}"
            )
    if int(harmonics) < 0:
        raise ValueError(f"model.harmonics must be >= 0, got {harmonics}")
    reg_shape = [int(x) for x in regression_shape] if regression is not None and regression_shape else []
    if regression is not None and not reg_shape:
        raise ValueError(f"model.regression={regression!r} needs the target's per-sample shape")
    return {
        "actuation_names": names,
        "strategies": strategies,
        "num_classes": {s: classes[s] for s in strategies},
        "hidden": int(hidden),
        "depth": int(depth),
        "activation": str(activation),
        "dropout": float(dropout),
        "residual": bool(residual),
        "layer_norm": bool(layer_norm),
        "features": feats,
        "field_columns": cols if "field" in feats else [],
        "harmonics": int(harmonics) if "field" in feats and len(cols) == 2 else 0,
        "regression": None if regression is None else str(regression),
        "regression_shape": reg_shape,
    }


class ActuationEncoder(nn.Module):
    """Raw actuation ``u (B, n_u)`` in SI units → model features.

    Buffers (filled by :meth:`set_statistics`, saved in the ``state_dict``): ``mean``/``std`` of the
    actuation and ``field_scale`` (largest training field magnitude).
    """

    mean: Tensor
    std: Tensor
    field_scale: Tensor
    field_index: Tensor

    def __init__(self, n_inputs: int, field_cols: Sequence[int] = (), harmonics: int = 0, raw: bool = True):
        super().__init__()
        self.n_inputs = int(n_inputs)
        self.raw = bool(raw)
        self.harmonics = int(harmonics)
        self.register_buffer("mean", torch.zeros(n_inputs))
        self.register_buffer("std", torch.ones(n_inputs))
        self.register_buffer("field_scale", torch.ones(()))
        self.register_buffer(
            "field_index", torch.tensor(list(field_cols), dtype=torch.long), persistent=False
        )
        n_field = len(field_cols)
        self.n_features = (n_inputs if raw else 0) + (
            (1 + n_field + 2 * max(0, self.harmonics - 1)) if n_field else 0
        )

    def set_statistics(self, mean: Sequence[float], std: Sequence[float], field_scale: float = 1.0) -> None:
        """Sets the normalisation (``std`` entries ≤ 0 or non-finite become 1)."""
        m = torch.as_tensor(mean, dtype=torch.float32).reshape(self.n_inputs)
        s = torch.as_tensor(std, dtype=torch.float32).reshape(self.n_inputs)
        s = torch.where(torch.isfinite(s) & (s > 0), s, torch.ones_like(s))
        f = float(field_scale) if math.isfinite(float(field_scale)) and float(field_scale) > 0 else 1.0
        with torch.no_grad():
            self.mean.copy_(m)
            self.std.copy_(s)
            self.field_scale.fill_(f)

    def forward(self, u: Tensor) -> Tensor:
        u = u.to(self.mean.dtype)
        parts = [(u - self.mean) / self.std] if self.raw else []
        if self.field_index.numel():
            b = u.index_select(1, self.field_index)
            r = torch.linalg.vector_norm(b, dim=1, keepdim=True)
            d = b / r.clamp_min(_EPS)
            parts += [2.0 * r / self.field_scale - 1.0, d]
            if self.harmonics > 1:
                phi = torch.atan2(d[:, :1], d[:, 1:2])  # angle from the second column (B_z) toward B_x
                k = torch.arange(2, self.harmonics + 1, dtype=u.dtype, device=u.device)
                parts += [torch.cos(phi * k), torch.sin(phi * k)]
        return torch.cat(parts, dim=1)


class MorphNet(nn.Module):
    """Actuation → per-strategy class logits (+ normalised regression output).

    ``forward(u)`` returns ``(logits, regression)``: ``logits`` is ``(B, ΣC)`` with the strategies' blocks
    in ``spec["strategies"]`` order (see :meth:`split_logits`), ``regression`` is ``(B, R)`` in normalised
    units (``None`` without a regression head); :meth:`denormalise` maps it back to physical units.
    """

    reg_mean: Tensor
    reg_std: Tensor

    def __init__(self, spec: Mapping[str, Any]):
        super().__init__()
        self.spec = dict(spec)
        n_u = len(spec["actuation_names"])
        self.encoder = ActuationEncoder(
            n_u, spec["field_columns"], spec["harmonics"], raw="raw" in spec["features"]
        )
        act = ACTIVATIONS[spec["activation"]]
        width, depth = int(spec["hidden"]), int(spec["depth"])
        self.residual = bool(spec["residual"])
        n_in = self.encoder.n_features
        self.blocks = nn.ModuleList()
        for _ in range(depth):
            block: list[nn.Module] = [nn.Linear(n_in, width)]
            if spec["layer_norm"]:
                block.append(nn.LayerNorm(width))
            block.append(act())
            if spec["dropout"] > 0:
                block.append(nn.Dropout(spec["dropout"]))
            self.blocks.append(nn.Sequential(*block))
            n_in = width
        self.class_sizes = [int(spec["num_classes"][s]) for s in spec["strategies"]]
        self.n_regression = int(math.prod(spec["regression_shape"])) if spec["regression"] else 0
        self.head = nn.Linear(width, sum(self.class_sizes) + self.n_regression)
        self.register_buffer("reg_mean", torch.zeros(self.n_regression))
        self.register_buffer("reg_std", torch.ones(self.n_regression))

    @property
    def strategies(self) -> list[str]:
        return list(self.spec["strategies"])

    def set_regression_statistics(self, mean: Sequence[float], std: Sequence[float]) -> None:
        m = torch.as_tensor(mean, dtype=torch.float32).reshape(self.n_regression)
        s = torch.as_tensor(std, dtype=torch.float32).reshape(self.n_regression)
        s = torch.where(torch.isfinite(s) & (s > 0), s, torch.ones_like(s))
        with torch.no_grad():
            self.reg_mean.copy_(m)
            self.reg_std.copy_(s)

    def forward(self, u: Tensor) -> tuple[Tensor, Tensor | None]:
        h = self.encoder(u)
        for i, block in enumerate(self.blocks):
            h = h + block(h) if self.residual and i > 0 else block(h)
        out = self.head(h)
        n_cls = sum(self.class_sizes)
        return out[:, :n_cls], (out[:, n_cls:] if self.n_regression else None)

    def split_logits(self, logits: Tensor) -> dict[str, Tensor]:
        """``(B, ΣC)`` → ``{strategy: (B, C_s)}``."""
        return dict(zip(self.strategies, torch.split(logits, self.class_sizes, dim=1), strict=True))

    def denormalise(self, regression: Tensor) -> Tensor:
        """Normalised regression output ``(B, R)`` → physical units ``(B, *regression_shape)``."""
        out = regression * self.reg_std + self.reg_mean
        return out.reshape(regression.shape[0], *self.spec["regression_shape"])

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def build_net(meta: Mapping[str, Any]) -> MorphNet:
    """A :class:`MorphNet` from surrogate metadata, with its normalisation buffers filled."""
    net = MorphNet(meta["spec"])
    norm = meta.get("normalisation") or {}
    if norm:
        net.encoder.set_statistics(norm["mean"], norm["std"], norm.get("field_scale", 1.0))
        if net.n_regression and "regression_mean" in norm:
            net.set_regression_statistics(norm["regression_mean"], norm["regression_std"])
    return net
