"""LightningModule of the surrogate: cross-entropy per direction strategy (+ optional regression), AdamW
with warmup + cosine (or one-cycle) schedule, accuracy logged per strategy.

All hyperparameters are plain JSON types (``save_hyperparameters``), so the Lightning ``.ckpt`` loads
with ``torch.load(..., weights_only=True)``; ``hparams["morphnet"]`` is the surrogate metadata of
:mod:`morphnet.learning.checkpoint` (network spec, scene, class names, normalisation statistics).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pytorch_lightning as pl
import torch
import torch.nn.functional as F
from torch import Tensor

from morphnet.learning.net import build_net

__all__ = ["OPTIM_DEFAULTS", "MorphModule"]

OPTIM_DEFAULTS: dict[str, Any] = {
    "lr": 3e-3,
    "weight_decay": 1e-4,
    "scheduler": "cosine",  # cosine (linear warmup, then cosine to min_lr_ratio·lr) | onecycle | none
    "warmup_fraction": 0.03,
    "min_lr_ratio": 0.01,
    "label_smoothing": 0.0,
    "regression_weight": 1.0,
}
SCHEDULERS = ("cosine", "onecycle", "none")


class MorphModule(pl.LightningModule):
    """Training wrapper of :class:`MorphNet`.

    Args:
        morphnet: surrogate metadata (``spec``, ``normalisation``, ``strategies``, ``class_names``, …).
        optim: optimiser settings (keys of :data:`OPTIM_DEFAULTS`).
    """

    def __init__(self, morphnet: dict[str, Any], optim: dict[str, Any] | None = None):
        super().__init__()
        optim = {**OPTIM_DEFAULTS, **(optim or {})}
        unknown = sorted(set(optim) - set(OPTIM_DEFAULTS))
        if unknown:
            raise ValueError(f"model.optim.{unknown[0]}: unknown key (allowed: {', '.join(OPTIM_DEFAULTS)})")
        if optim["scheduler"] not in SCHEDULERS:
            raise ValueError(f"model.optim.scheduler: one of {SCHEDULERS}, got {optim['scheduler']!r}")
        self.save_hyperparameters({"morphnet": dict(morphnet), "optim": optim})
        self.net = build_net(morphnet)
        self.strategies = list(morphnet["strategies"])
        self.optim = optim

    def forward(self, u: Tensor) -> tuple[Tensor, Tensor | None]:
        return self.net(u)

    def _step(self, batch: Mapping[str, Tensor], stage: str) -> Tensor:
        logits, reg = self.net(batch["u"])
        parts = self.net.split_logits(logits)
        y, w = batch["y"], batch["w"]
        n = y.shape[0]
        smoothing = float(self.optim["label_smoothing"]) if stage == "train" else 0.0
        losses = []
        accs = []
        for i, s in enumerate(self.strategies):
            ce = F.cross_entropy(parts[s], y[:, i], reduction="none", label_smoothing=smoothing)
            wi = w[:, i]
            losses.append((ce * wi).sum() / wi.sum().clamp_min(1e-12))
            acc = (parts[s].argmax(1) == y[:, i]).float().mean()
            accs.append(acc)
            if stage != "train":
                self.log(f"{stage}/acc_{s}", acc, on_epoch=True, on_step=False, sync_dist=True, batch_size=n)
        loss = torch.stack(losses).mean()
        if reg is not None and "target" in batch:
            target = (batch["target"] - self.net.reg_mean) / self.net.reg_std
            mse = F.mse_loss(reg, target)
            self.log(f"{stage}/mse", mse, on_epoch=True, on_step=False, sync_dist=True, batch_size=n)
            loss = loss + float(self.optim["regression_weight"]) * mse
        if stage == "train":  # per-step value unsynced (cheap); epoch means synced across ranks at epoch end
            self.log("train/loss", loss, on_step=True, on_epoch=False, batch_size=n)
        self.log(
            f"{stage}/loss_epoch" if stage == "train" else f"{stage}/loss",
            loss,
            on_step=False,
            on_epoch=True,
            sync_dist=True,
            batch_size=n,
            prog_bar=stage == "val",
        )
        self.log(
            f"{stage}/acc",
            torch.stack(accs).mean(),
            on_step=False,
            on_epoch=True,
            sync_dist=True,
            batch_size=n,
            prog_bar=stage == "val",
        )
        return loss

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._step(batch, "val")

    def test_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._step(batch, "test")

    def predict_step(self, batch: Any, batch_idx: int) -> dict[str, Tensor]:
        u = batch["u"] if isinstance(batch, Mapping) else batch
        logits, reg = self.net(u)
        out = {s: p.softmax(1) for s, p in self.net.split_logits(logits).items()}
        if reg is not None:
            out["regression"] = self.net.denormalise(reg)
        return out

    def configure_optimizers(self) -> Any:
        lr = float(self.optim["lr"])
        opt = torch.optim.AdamW(self.parameters(), lr=lr, weight_decay=float(self.optim["weight_decay"]))
        name = self.optim["scheduler"]
        if name == "none":
            return opt
        total = max(int(self.trainer.estimated_stepping_batches), 1)
        if name == "onecycle":
            sched: Any = torch.optim.lr_scheduler.OneCycleLR(
                opt, max_lr=lr, total_steps=total, pct_start=max(float(self.optim["warmup_fraction"]), 0.01)
            )
        else:
            warm = int(float(self.optim["warmup_fraction"]) * total)
            floor = float(self.optim["min_lr_ratio"])

            def factor(step: int) -> float:
                if step < warm:
                    return (step + 1) / warm
                t = min((step - warm) / max(total - warm, 1), 1.0)
                return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t))

            sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
