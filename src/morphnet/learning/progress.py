"""Training progress as a few plain lines, for output that is not a terminal (logs of batch jobs).

Lightning's tqdm bar redraws itself at every refresh (every batch, every validation pass); in a log each
redraw is text. :class:`PlainProgressBar` takes its place there: one line per quarter of the training
steps and one at the end (epoch, rate, ETA, validation loss and accuracy).
"""

from __future__ import annotations

import sys
from typing import Any

import pytorch_lightning as pl
from pytorch_lightning.callbacks import ProgressBar

from morphnet.util.progress import ProgressLines

__all__ = ["PlainProgressBar"]


class PlainProgressBar(ProgressBar):
    """A Lightning progress bar that prints :class:`morphnet.util.progress.ProgressLines` to stdout (rank
    0)."""

    def __init__(self) -> None:
        super().__init__()
        self._enabled = True
        self._lines: ProgressLines | None = None

    def disable(self) -> None:
        self._enabled = False

    def enable(self) -> None:
        self._enabled = True

    def _set_postfix(self, trainer: pl.Trainer) -> None:
        if self._lines is None:
            return
        epoch = min(trainer.current_epoch + 1, trainer.max_epochs or trainer.current_epoch + 1)
        parts = [f"epoch {epoch}/{trainer.max_epochs}"]
        for key in ("val/loss", "val/acc"):
            value = trainer.callback_metrics.get(key)
            if value is not None:
                parts.append(f"{key} {float(value):.4g}")
        self._lines.postfix = ", ".join(parts)

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self._enabled:
            self._lines = ProgressLines(
                trainer.estimated_stepping_batches, "training", "step", file=sys.stdout
            )

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._set_postfix(trainer)

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._set_postfix(trainer)

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if self._lines is not None:
            self._lines.update(1)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self._lines is not None:
            self._set_postfix(trainer)
            self._lines.close()
            self._lines = None
