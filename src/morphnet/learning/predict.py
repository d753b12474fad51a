"""Predictions of a trained surrogate as a table: timed prediction, the prediction file (``.npy``/``.csv``),
the text table, the agreement with stored labels and the verification against the exact solve.

:func:`predict_timed` predicts a batch of actuations and times it (:class:`PredictionRun`);
:func:`write_predictions` writes the prediction file (a structured ``.npy`` array or a ``.csv``, published
atomically, :func:`morphnet.util.files.publish`); :func:`prediction_table` is the text table of
``morphnet-predict``; :func:`stored_agreement` compares with the labels stored in a morphnet data set;
:func:`verify` solves and labels the actuations exactly and reports the agreement per strategy.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from morphnet.util.files import check_output, publish

if TYPE_CHECKING:
    from morphnet.learning.surrogate import Prediction, Surrogate

__all__ = [
    "OUTPUT_SUFFIXES",
    "PredictionRun",
    "check_prediction_output",
    "predict_timed",
    "prediction_table",
    "stored_agreement",
    "verify",
    "write_predictions",
]

OUTPUT_SUFFIXES = (".npy", ".csv")


@dataclass
class PredictionRun:
    """A timed prediction of ``n`` actuations (:func:`predict_timed`).

    Attributes:
        prediction: the surrogate's :class:`morphnet.learning.surrogate.Prediction` (with ``in_domain``).
        seconds: wall time of the prediction (after a warm-up; including the exact solves of a fallback).
        error_rate: δ of ``fallback="exact"``, or None without fallback.
    """

    prediction: Prediction
    seconds: float
    error_rate: float | None = None

    @property
    def n(self) -> int:
        return len(self.prediction)

    @property
    def samples_per_s(self) -> float:
        return self.n / max(self.seconds, 1e-12)

    @property
    def out_of_domain(self) -> int:
        """Samples outside the surrogate's training domain (their predictions are extrapolations)."""
        assert self.prediction.in_domain is not None  # a Surrogate's predictions always carry it
        return int((~self.prediction.in_domain).sum())

    @property
    def n_fallback(self) -> int | None:
        """Samples solved and labelled exactly (``fallback="exact"``), or None without fallback."""
        fb = self.prediction.fallback
        return None if fb is None else int(fb.sum())

    def summary(self, notes: Sequence[str] = ()) -> dict[str, Any]:
        """``n``, ``predict_seconds``, ``predict_samples_per_s``, ``out_of_domain``, ``identity_notes``
        (``notes``) and, with fallback, ``error_rate``, ``fallback`` (count) and ``fallback_rate``."""
        out: dict[str, Any] = {
            "n": self.n,
            "predict_seconds": self.seconds,
            "predict_samples_per_s": self.samples_per_s,
            "out_of_domain": self.out_of_domain,
            "identity_notes": list(notes),
        }
        n_fb = self.n_fallback
        if n_fb is not None:
            assert self.error_rate is not None
            out.update(error_rate=float(self.error_rate), fallback=n_fb, fallback_rate=n_fb / max(self.n, 1))
        return out


def predict_timed(
    surrogate: Surrogate,
    u: np.ndarray,
    *,
    batch_size: int = 65536,
    fallback: str | None = None,
    error_rate: float | None = None,
    confidence: float | None = None,
) -> PredictionRun:
    """Predict ``u (n, n_u)`` with ``surrogate`` (:meth:`morphnet.Surrogate.predict`: ``batch_size``,
    ``fallback``, ``error_rate``, ``confidence`` as there), timed after a one-sample warm-up (first-call
    initialisation is not prediction time) and, on a GPU, until the device is done."""
    import torch

    if len(u):
        surrogate.predict(u[:1])
    start = time.perf_counter()
    pred = surrogate.predict(
        u, batch_size=batch_size, fallback=fallback, error_rate=error_rate, confidence=confidence
    )
    if surrogate.device.type == "cuda":
        torch.cuda.synchronize()
    return PredictionRun(pred, time.perf_counter() - start, error_rate)


def _columns(pred: Prediction) -> tuple[list[str], list[np.ndarray]]:
    names, cols = [], []
    for s in pred.strategies:
        names += [s, f"{s}_name", f"{s}_p"]
        cols += [pred.classes[s].cpu().numpy(), pred.names[s], pred.confidence(s).cpu().numpy()]
    if pred.regression is not None:
        reg = pred.regression.cpu().numpy().reshape(len(pred), -1)
        for k in range(reg.shape[1]):
            names.append(f"{pred.regression_name}_{k}")
            cols.append(reg[:, k])
    assert pred.in_domain is not None
    names.append("in_domain")
    cols.append(pred.in_domain.cpu().numpy())
    if pred.fallback is not None:
        names.append("fallback")
        cols.append(pred.fallback.cpu().numpy())
    return names, cols


def check_prediction_output(
    path: str | Path, inputs: Iterable[str | Path | None] = (), overwrite: bool = False
) -> Path:
    """Refuse, before predicting, an output of unknown type, one that is an input (``inputs``) or an
    existing one without ``overwrite`` (:func:`morphnet.util.files.check_output`)."""
    p = Path(path)
    if p.suffix.lower() not in OUTPUT_SUFFIXES:
        raise ValueError(f"output {p}: unknown file type {p.suffix!r} (use .npy or .csv)")
    return check_output(p, inputs=inputs, overwrite=overwrite, what="output")


def write_predictions(
    path: str | Path,
    u: np.ndarray,
    actuation_names: Sequence[str],
    pred: Prediction,
    overwrite: bool = True,
    inputs: Iterable[str | Path | None] = (),
    lock: bool = True,
) -> Path:
    """Write predictions to ``.npy`` (structured array) or ``.csv`` (actuation columns first), published
    atomically (:func:`morphnet.util.files.publish`: ``overwrite``, ``inputs`` and ``lock`` as there)."""
    p = check_prediction_output(path, inputs, overwrite)
    with publish(p, overwrite=overwrite, inputs=inputs, lock=lock) as tmp:
        if p.suffix.lower() == ".npy":
            with tmp.open("wb") as fh:
                np.save(fh, _structured(u, actuation_names, pred), allow_pickle=False)
        else:
            _write_csv(tmp, u, actuation_names, pred)
    return p


def _structured(u: np.ndarray, actuation_names: Sequence[str], pred: Prediction) -> np.ndarray:
    fields: list[tuple[Any, ...]] = [(n, "f8") for n in actuation_names]
    for s in pred.strategies:
        width = max(len(x) for x in pred.class_names[s])
        c = pred.probabilities[s].shape[1]
        fields += [(s, "i2"), (f"{s}_name", f"U{width}"), (f"{s}_p", "f4"), (f"{s}_prob", "f4", (c,))]
    if pred.regression is not None:
        fields.append(("regression", "f4", tuple(pred.regression.shape[1:])))
    fields.append(("in_domain", "?"))
    if pred.fallback is not None:
        fields.append(("fallback", "?"))
    out = np.zeros(len(u), dtype=np.dtype(fields))
    for i, n in enumerate(actuation_names):
        out[n] = u[:, i]
    for s in pred.strategies:
        out[s] = pred.classes[s].cpu().numpy()
        out[f"{s}_name"] = pred.names[s]
        out[f"{s}_p"] = pred.confidence(s).cpu().numpy()
        out[f"{s}_prob"] = pred.probabilities[s].cpu().numpy()
    if pred.regression is not None:
        out["regression"] = pred.regression.cpu().numpy()
    assert pred.in_domain is not None
    out["in_domain"] = pred.in_domain.cpu().numpy()
    if pred.fallback is not None:
        out["fallback"] = pred.fallback.cpu().numpy()
    return out


def _write_csv(tmp: Path, u: np.ndarray, actuation_names: Sequence[str], pred: Prediction) -> None:
    names, cols = _columns(pred)
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*actuation_names, *names])
        for i in range(len(u)):
            w.writerow([*(repr(float(x)) for x in u[i]), *(_fmt(c[i]) for c in cols)])


def _fmt(x: Any) -> str:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)


def prediction_table(u: np.ndarray, actuation_names: Sequence[str], pred: Prediction, max_rows: int) -> str:
    """The first ``max_rows`` rows (actuation, class and confidence per strategy, in-domain, fallback) and
    a histogram of the classes per strategy, as text."""
    header = ["#", *actuation_names]
    for s in pred.strategies:
        header += [s, f"{s}_p"]
    header.append("in_domain")
    if pred.fallback is not None:
        header.append("fallback")
    names = pred.names
    conf = {s: pred.confidence(s).cpu().numpy() for s in pred.strategies}
    assert pred.in_domain is not None
    inside = pred.in_domain.cpu().numpy()
    lines = ["  ".join(f"{h:>10}" for h in header)]
    shown = min(len(u), max_rows)
    for i in range(shown):
        cells = [str(i), *(f"{x:.6g}" for x in u[i])]
        for s in pred.strategies:
            cells += [str(names[s][i]), f"{conf[s][i]:.4f}"]
        cells.append("yes" if inside[i] else "NO")
        if pred.fallback is not None:
            cells.append("exact" if bool(pred.fallback[i]) else "-")
        lines.append("  ".join(f"{c:>10}" for c in cells))
    if len(u) > shown:
        lines.append(f"… {len(u) - shown} more rows (give output=FILE.csv or .npy for all)")
    for s in pred.strategies:
        counts = np.bincount(pred.classes[s].cpu().numpy(), minlength=len(pred.class_names[s]))
        hist = ", ".join(f"{pred.class_names[s][c]}={int(n)}" for c, n in enumerate(counts) if n)
        lines.append(f"{s:>10}: {hist}")
    return "\n".join(lines)


def stored_agreement(
    pred: Prediction, stored: Mapping[str, np.ndarray], strategies: Sequence[str]
) -> dict[str, float]:
    """Fraction of the converged, labelled samples whose stored label (``stored``: ``converged`` and
    ``labels/<s>`` of a morphnet data set, :func:`morphnet.data.tables.read_actuations`) the prediction
    matches, per strategy with stored labels (NaN where none counts)."""
    out: dict[str, float] = {}
    conv = stored["converged"].astype(bool)
    for s in strategies:
        key = f"labels/{s}"
        if key in stored:
            ok = conv & (stored[key] >= 0)
            same = stored[key][ok] == pred.classes[s].cpu().numpy()[ok]
            out[s] = float(same.mean()) if same.size else float("nan")
    return out


def verify(
    surrogate: Any,
    u: np.ndarray,
    pred: Any,
    scene: Any = None,
    solver: Mapping[str, Any] | None = None,
    allow_mismatch: bool = False,
    surrogate_rate: float | None = None,
) -> dict[str, Any]:
    """Solve + label ``u`` exactly and compare with the surrogate's classes.

    Args:
        surrogate: a :class:`morphnet.Surrogate`.
        u: ``(n, n_u)`` actuations.
        pred: the surrogate's prediction of ``u`` (or of more samples, ``u`` its first ones).
        scene: a Scene or shipped scene name (default: the checkpoint's scene config).
        solver: overrides of the checkpoint's solver options.
        allow_mismatch: accept a ``scene`` of other physics than the checkpoint's.
        surrogate_rate: the surrogate's samples/s; given, the result has its ``speedup`` over the exact one.

    Returns:
        ``{"agreement": {s: fraction}, "agreement_converged": {…}, "converged": fraction,
        "exact_seconds", "exact_samples_per_s", "n"}`` (and ``"speedup"`` with ``surrogate_rate``).
    """
    start = time.perf_counter()
    eq, labels = surrogate.exact(u, scene=scene, solver=solver, allow_mismatch=allow_mismatch)
    elapsed = time.perf_counter() - start
    conv = eq.converged.cpu().numpy().astype(bool)
    out: dict[str, Any] = {
        "n": len(u),
        "converged": float(conv.mean()) if len(u) else float("nan"),
        "exact_seconds": elapsed,
        "exact_samples_per_s": len(u) / max(elapsed, 1e-12),
        "agreement": {},
        "agreement_converged": {},
    }
    for s in surrogate.strategies:
        exact = labels[s].count.cpu().numpy()
        same = exact == pred.classes[s].cpu().numpy()[: len(u)]
        out["agreement"][s] = float(same.mean()) if len(u) else float("nan")
        out["agreement_converged"][s] = float(same[conv].mean()) if conv.any() else float("nan")
    if surrogate_rate is not None:
        out["speedup"] = surrogate_rate / max(out["exact_samples_per_s"], 1e-12)
    return out
