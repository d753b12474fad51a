"""Split-conformal calibration of the surrogate's confidence: when to trust a prediction, when to solve.

The score of a sample is the smallest, over the strategies asked for, of the logit margin (largest minus
second largest logit of a head; unlike the softmax probability it does not saturate at 1 in float32). On
``n`` held-out samples (never used for fitting) the calibration keeps each sample's scores and whether each
head was right. A prediction is accepted when its score reaches the threshold ``τ``; below it (and outside
the training domain) the exact solver answers. With the loss ``L_i(τ) = 1[score_i ≥ τ and some head
wrong]``, non-increasing in ``τ``, the threshold

    τ(δ) = min{τ : (Σ_i L_i(τ) + 1) / (n + 1) ≤ δ}

is conformal risk control (Angelopoulos, Bates, Fisch, Lei & Schuster 2022, Thm 1): for a fresh sample
exchangeable with the calibration samples, P(the returned labels are not all exact) ≤ δ, in expectation
over the calibration draw. No threshold satisfies δ < 1/(n + 1): every sample is then solved (δ = 0 means
every label is exact).

That guarantee is an average over calibration sets; one set may give a threshold whose true error rate
exceeds δ. With ``confidence = 1 − α`` the threshold is instead the smallest one accepting at most ``k``
wrong calibration samples, ``k`` the largest count with ``P(Binomial(n, δ) ≤ k) ≤ α``: since the loss is
non-increasing in ``τ``, the true error rate of the returned labels exceeds δ with probability at most α
over the calibration draw (a risk-controlling prediction set in the sense of Bates, Angelopoulos, Lei,
Malik & Jordan 2021, with the exact binomial bound).

Stored in the checkpoint as plain tensors (``calibration.scores (n, S)`` float32, ``calibration.correct
(n, S)`` bool) and JSON metadata (``calibration``: strategies, score, n, source, and — since physics
identities are recorded — the ``physics_hash`` of the calibration data and, when data of other physics was
accepted with ``allow_mismatch``, the ``mismatch`` it was accepted with).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

__all__ = ["SCORE", "Calibration", "logit_margins"]

SCORE = "logit_margin"
"""Name of the confidence score (recorded in the checkpoint)."""


def logit_margins(logits: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Largest minus second largest logit per head: ``{strategy: (B,)}`` (``inf`` for a one-class head)."""
    out = {}
    for s, lo in logits.items():
        if lo.shape[1] < 2:
            out[s] = torch.full(lo.shape[:1], math.inf, dtype=lo.dtype, device=lo.device)
            continue
        top = lo.topk(2, dim=1).values
        out[s] = top[:, 0] - top[:, 1]
    return out


@dataclass
class Calibration:
    """Held-out scores and correctness of a surrogate.

    Attributes:
        strategies: the heads, in column order.
        scores: ``(n, S)`` float32 logit margins.
        correct: ``(n, S)`` bool, the head's class equals the exact label.
        source: where the samples came from (a file name), for the record.
        physics_hash: the physics identity of the calibration data
            (:mod:`morphnet.morphology.identity`; None: not recorded).
        mismatch: the note of calibration data of other physics than the surrogate's, accepted with
            ``allow_mismatch`` (None: the same physics, or not compared).
    """

    strategies: list[str]
    scores: Tensor
    correct: Tensor
    source: str = ""
    physics_hash: str | None = None
    mismatch: str | None = None

    def __post_init__(self) -> None:
        s = len(self.strategies)
        if self.scores.ndim != 2 or self.scores.shape[1] != s or self.correct.shape != self.scores.shape:
            raise ValueError(
                f"calibration: scores {tuple(self.scores.shape)} and correct {tuple(self.correct.shape)} "
                f"must both be (n, {s}) for strategies {self.strategies}"
            )

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    def _columns(self, strategies: Sequence[str] | None) -> list[int]:
        wanted = list(self.strategies if strategies is None else strategies)
        missing = [s for s in wanted if s not in self.strategies]
        if missing:
            raise ValueError(f"strategies: {missing[0]!r} is not calibrated (calibrated: {self.strategies})")
        return [self.strategies.index(s) for s in wanted]

    def threshold(
        self, error_rate: float, strategies: Sequence[str] | None = None, confidence: float | None = None
    ) -> float:
        """The score threshold ``τ(δ)`` for ``error_rate = δ`` over ``strategies`` (default all): ``inf``
        when no threshold is admissible (every sample is solved), ``-inf`` when no calibration error needs
        one. ``confidence = 1 − α``: the high-probability rule (module docstring) instead of the average."""
        if not (isinstance(error_rate, (int, float)) and 0.0 <= float(error_rate) <= 1.0):
            raise ValueError(f"error_rate must be a number in [0, 1], got {error_rate!r}")
        cols = self._columns(strategies)
        score = self.scores[:, cols].double().amin(1)
        wrong = ~self.correct[:, cols].all(1)
        n = len(self)
        if confidence is None:
            allowed = math.floor(float(error_rate) * (n + 1) - 1 + 1e-9)  # wrong samples that may be accepted
        else:
            allowed = _binomial_allowance(n, float(error_rate), _confidence(confidence))
        if allowed < 0:
            return math.inf
        bad = score[wrong].sort(descending=True).values
        if bad.numel() <= allowed:
            return -math.inf
        # accept strictly above the (allowed + 1)-th largest wrong score: at most `allowed` are accepted
        return float(torch.nextafter(bad[allowed], torch.tensor(math.inf, dtype=bad.dtype)))

    def summary(
        self, error_rate: float, strategies: Sequence[str] | None = None, confidence: float | None = None
    ) -> dict[str, float]:
        """Threshold, and the calibration samples' fallback rate and error rate of the accepted labels."""
        tau = self.threshold(error_rate, strategies, confidence)
        cols = self._columns(strategies)
        score = self.scores[:, cols].double().amin(1)
        wrong = ~self.correct[:, cols].all(1)
        accept = score >= tau
        n = max(len(self), 1)
        return {
            "threshold": tau,
            "fallback_rate": float((~accept).sum()) / n,
            "error_rate": float((accept & wrong).sum()) / n,
            "n": float(len(self)),
        }

    # ------------------------------------------------------------------ checkpoint form
    def tensors(self) -> dict[str, Tensor]:
        """Plain tensors for the checkpoint."""
        return {"calibration.scores": self.scores.float().cpu(), "calibration.correct": self.correct.cpu()}

    def metadata(self) -> dict[str, Any]:
        meta: dict[str, Any] = {
            "strategies": list(self.strategies),
            "score": SCORE,
            "n": len(self),
            "source": self.source,
        }
        if self.physics_hash is not None:
            meta["physics_hash"] = self.physics_hash
        if self.mismatch is not None:
            meta["mismatch"] = self.mismatch
        return meta

    @classmethod
    def from_checkpoint(
        cls, tensors: Mapping[str, Tensor], meta: Mapping[str, Any], where: str
    ) -> Calibration:
        """Rebuild from a checkpoint's tensors and ``metadata["calibration"]``; a ``ValueError`` names what is
        inconsistent."""
        if meta.get("score") != SCORE:
            raise ValueError(f"{where}: calibration score {meta.get('score')!r} is not {SCORE!r}")
        try:
            scores, correct = tensors["calibration.scores"], tensors["calibration.correct"]
        except KeyError as exc:
            raise ValueError(f"{where}: calibration metadata without the tensor {exc}") from None
        if correct.dtype != torch.bool or not scores.is_floating_point():
            raise ValueError(f"{where}: calibration tensors have dtypes {scores.dtype}, {correct.dtype}")
        try:
            return cls(
                list(meta["strategies"]),
                scores,
                correct,
                str(meta.get("source", "")),
                None if meta.get("physics_hash") is None else str(meta["physics_hash"]),
                None if meta.get("mismatch") is None else str(meta["mismatch"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None


def _confidence(value: Any) -> float:
    if not (isinstance(value, (int, float)) and 0.0 < float(value) < 1.0):
        raise ValueError(f"confidence must be a number in (0, 1), got {value!r}")
    return float(value)


def _binomial_allowance(n: int, error_rate: float, confidence: float) -> int:
    """Largest ``k`` with ``P(Binomial(n, δ) ≤ k) ≤ 1 − confidence`` (−1: none, every sample is solved)."""
    from scipy.stats import binom

    if error_rate <= 0.0:
        return -1
    alpha = 1.0 - confidence
    k = int(binom.ppf(alpha, n, error_rate))  # smallest k with cdf(k) ≥ α
    while k >= 0 and binom.cdf(k, n, error_rate) > alpha:
        k -= 1
    return k
