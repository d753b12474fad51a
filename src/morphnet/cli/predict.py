"""``morphnet-predict``: Morse classes of actuations from a trained surrogate, optionally verified exactly.

Examples::

    morphnet-predict ckpt=checkpoints/surrogate.pt input=u.npy
    morphnet-predict ckpt=checkpoints/best-epoch029.ckpt input=u.csv output=pred.csv
    morphnet-predict ckpt=surrogate.pt input=test.h5 verify=true scene=mag3_planar
    morphnet-predict ckpt=surrogate.pt input=u.npy fallback=exact error_rate=1e-4

Inputs: ``.npy`` (``(n, n_u)`` float array), ``.csv`` (a header row naming the actuation columns; other
columns are ignored; ``columns=[…]`` names the columns of a file without one) or ``.h5`` (a morphnet
dataset: its ``actuation``; its stored labels are compared too). Outputs: ``.npy`` (a structured array:
``<strategy>``, ``<strategy>_name``, ``<strategy>_p``, ``<strategy>_prob``, ``regression`` and
``in_domain`` fields; loads with ``allow_pickle=False``), ``.csv``,
or a table on stdout; an existing output is replaced only with ``overwrite=true``, an output that is the
input or the checkpoint is refused, and the file is published atomically under a lock next to it (a second
``morphnet-predict`` writing the same output is refused with one line). ``in_domain`` is False for an
actuation outside the surrogate's training domain (its prediction is an extrapolation; the run reports how
many). A non-finite actuation is an error naming the sample. ``verify=true`` solves and labels the
actuations with the checkpoint's scene, solver and labeller settings (or ``scene=NAME``) and reports the
agreement per strategy and both run times.
``fallback=exact error_rate=δ`` solves and labels exactly every sample below the checkpoint's calibrated
confidence threshold for δ and every sample outside the training domain (a ``fallback`` column says which;
``δ = 0``: all of them), so that a returned label is not exact with probability at most δ
(:meth:`morphnet.Surrogate.predict`); the reported rate includes those solves.

The checkpoint's physics must be the one predicted for: ``scene=`` another scene (robot, magnets, loads,
discretisation) or an ``.h5`` input of other physics (scene, solver, labeller) is refused naming the first
differing field (:meth:`morphnet.Surrogate.check_scene`, :meth:`morphnet.Surrogate.check_data`);
``allow_mismatch=true`` accepts it for a deliberate transfer study, reported as a warning and in the summary's
``identity_notes``.
"""

from __future__ import annotations

import contextlib
import csv
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry
from morphnet.data.tables import read_actuations
from morphnet.util.files import check_output, locked, publish
from morphnet.util.hydra import plain_config

__all__ = ["check_prediction_output", "read_actuations", "run", "verify", "write_predictions"]

OUTPUT_SUFFIXES = (".npy", ".csv")


def _columns(pred: Any) -> tuple[list[str], list[np.ndarray]]:
    names, cols = [], []
    for s in pred.strategies:
        names += [s, f"{s}_name", f"{s}_p"]
        cols += [pred.classes[s].cpu().numpy(), pred.names[s], pred.confidence(s).cpu().numpy()]
    if pred.regression is not None:
        reg = pred.regression.cpu().numpy().reshape(len(pred), -1)
        for k in range(reg.shape[1]):
            names.append(f"{pred.regression_name}_{k}")
            cols.append(reg[:, k])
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
    pred: Any,
    overwrite: bool = True,
    inputs: Iterable[str | Path | None] = (),
    lock: bool = True,
) -> Path:
    """Write predictions to ``.npy`` (structured array) or ``.csv`` (actuation columns first), published
    atomically (:func:`morphnet.util.files.publish`: ``overwrite``, ``inputs`` and ``lock`` as there)."""
    p = check_prediction_output(path, inputs, overwrite)
    with publish(p, overwrite=overwrite, inputs=inputs, lock=lock) as tmp:
        _write_predictions(tmp, p.suffix.lower(), u, actuation_names, pred)
    return p


def _write_predictions(
    tmp: Path, suffix: str, u: np.ndarray, actuation_names: Sequence[str], pred: Any
) -> None:
    if suffix == ".npy":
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
        out["in_domain"] = pred.in_domain.cpu().numpy()
        if pred.fallback is not None:
            out["fallback"] = pred.fallback.cpu().numpy()
        with tmp.open("wb") as fh:
            np.save(fh, out, allow_pickle=False)
        return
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


def _table(u: np.ndarray, actuation_names: Sequence[str], pred: Any, max_rows: int) -> str:
    header = ["#", *actuation_names]
    for s in pred.strategies:
        header += [s, f"{s}_p"]
    header.append("in_domain")
    if pred.fallback is not None:
        header.append("fallback")
    names = pred.names
    conf = {s: pred.confidence(s).cpu().numpy() for s in pred.strategies}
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


def verify(
    surrogate: Any,
    u: np.ndarray,
    pred: Any,
    scene: Any = None,
    solver: Mapping[str, Any] | None = None,
    allow_mismatch: bool = False,
) -> dict[str, Any]:
    """Solve + label ``u`` exactly and compare with the surrogate's classes.

    Args:
        surrogate: a :class:`morphnet.Surrogate`.
        u: ``(n, n_u)`` actuations.
        pred: the surrogate's prediction of ``u``.
        scene: a Scene or shipped scene name (default: the checkpoint's scene config).
        solver: overrides of the checkpoint's solver options.
        allow_mismatch: accept a ``scene`` of other physics than the checkpoint's.

    Returns:
        ``{"agreement": {s: fraction}, "agreement_converged": {…}, "converged": fraction,
        "exact_seconds", "exact_samples_per_s", "n"}``.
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
    return out


def run(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    """Predict (and optionally verify) the actuations of ``cfg.input`` with ``cfg.ckpt``."""
    c: dict[str, Any] = (
        plain_config(cfg, "ckpt=surrogate.pt input=u.npy") if isinstance(cfg, DictConfig) else dict(cfg)
    )
    allowed = {
        "ckpt",
        "input",
        "output",
        "columns",
        "scene",
        "verify",
        "verify_max",
        "solver",
        "device",
        "batch_size",
        "max_rows",
        "threads",
        "allow_mismatch",
        "fallback",
        "error_rate",
        "confidence",
        "overwrite",
        "hydra",
    }
    unknown = sorted(set(c) - allowed)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed - {'hydra'}))})")
    overwrite = c.get("overwrite", False)
    if not isinstance(overwrite, bool):
        raise ValueError(f"overwrite: expected true/false, got {overwrite!r}")
    output = c.get("output") or None
    with contextlib.ExitStack() as stack:
        if output is not None:  # refused before any work; held until the file is published
            check_prediction_output(output, (c.get("input"), c.get("ckpt")), overwrite)
            stack.enter_context(locked(output, what="output"))
        return _run(c, output, overwrite)


def _run(c: dict[str, Any], output: str | None, overwrite: bool) -> dict[str, Any]:
    import torch

    from morphnet.learning.surrogate import Surrogate

    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    allow = bool(c.get("allow_mismatch"))
    sur = Surrogate.load(
        c["ckpt"], scene=c.get("scene") or None, device=c.get("device", "cpu"), allow_mismatch=allow
    )
    if str(c["input"]).lower().endswith((".h5", ".hdf5")) and Path(c["input"]).is_file():
        sur.check_data(c["input"], allow_mismatch=allow)  # the data's physics: refused unless allowed
    for note in sur.notes:
        print(f"warning: {note}")
    u, stored = read_actuations(c["input"], sur.actuation_names, order=c.get("columns"))
    fallback = c.get("fallback") or None
    error_rate = c.get("error_rate")
    confidence = None if c.get("confidence") is None else float(c["confidence"])
    if error_rate is not None and fallback is None:
        raise ValueError("error_rate: needs fallback=exact")
    if confidence is not None and fallback is None:
        raise ValueError("confidence: needs fallback=exact")
    if fallback is not None:
        if fallback != "exact":
            raise ValueError(f"fallback: must be exact or null, got {fallback!r}")
        if error_rate is None:
            raise ValueError("fallback=exact needs error_rate=δ (a number in [0, 1]; 0 solves every sample)")
        sur.threshold(float(error_rate), confidence)  # a missing calibration or a bad δ fails before work
    if len(u):
        sur.predict(u[:1])  # warm-up (first-call initialisation is not prediction time)
    start = time.perf_counter()
    pred = sur.predict(
        u,
        batch_size=int(c.get("batch_size", 65536)),
        fallback=fallback,
        error_rate=None if error_rate is None else float(error_rate),
        confidence=confidence,
    )
    if sur.device.type == "cuda":
        torch.cuda.synchronize()
    t_pred = time.perf_counter() - start
    assert pred.in_domain is not None  # a Surrogate's predictions always carry it
    outside = int((~pred.in_domain).sum())
    summary: dict[str, Any] = {
        "n": len(u),
        "predict_seconds": t_pred,
        "predict_samples_per_s": len(u) / max(t_pred, 1e-12),
        "out_of_domain": outside,
        "identity_notes": list(sur.notes),
    }
    print(
        f"{sur}\npredicted {len(u)} samples in {t_pred * 1e3:.1f} ms "
        f"({summary['predict_samples_per_s']:.3g} samples/s)"
    )
    if pred.fallback is not None:
        assert error_rate is not None
        n_fb = int(pred.fallback.sum())
        summary.update(error_rate=float(error_rate), fallback=n_fb, fallback_rate=n_fb / max(len(u), 1))
        print(
            f"fallback=exact, error_rate={float(error_rate):g}: {n_fb} of {len(u)} samples "
            f"({summary['fallback_rate']:.3%}) solved and labelled exactly (low confidence or outside the "
            "training domain); the timing includes them"
        )
    if outside:
        print(
            f"warning: {outside} of {len(u)} samples lie outside the training domain "
            f"({sur.domain.describe(sur.actuation_names)}): their predictions are extrapolations "
            "(in_domain = false)"
        )
    if output is not None:
        inputs = (c.get("input"), c.get("ckpt"))
        path = write_predictions(output, u, sur.actuation_names, pred, overwrite, inputs, lock=False)
        summary["output"] = str(path)
        print(f"predictions: {path}")
    else:
        print(_table(u, sur.actuation_names, pred, int(c.get("max_rows", 20))))
    if stored:
        summary["stored_agreement"] = {}
        conv = stored["converged"].astype(bool)
        for s in sur.strategies:
            key = f"labels/{s}"
            if key in stored:
                ok = conv & (stored[key] >= 0)
                same = stored[key][ok] == pred.classes[s].cpu().numpy()[ok]
                summary["stored_agreement"][s] = float(same.mean()) if same.size else float("nan")
        print(
            "agreement with the labels stored in the input file (converged samples): "
            + ", ".join(f"{s} {a:.4%}" for s, a in summary["stored_agreement"].items())
        )
    if c.get("verify"):
        n = len(u) if c.get("verify_max") is None else min(len(u), int(c["verify_max"]))
        result = verify(
            sur, u[:n], pred, scene=c.get("scene") or None, solver=c.get("solver") or {}, allow_mismatch=allow
        )
        sur_rate = summary["predict_samples_per_s"]
        result["speedup"] = sur_rate / max(result["exact_samples_per_s"], 1e-12)
        summary["verify"] = result
        print(
            f"verify: solved and labelled {n} samples exactly in {result['exact_seconds']:.2f} s "
            f"({result['exact_samples_per_s']:.3g} samples/s; surrogate {result['speedup']:.0f}× faster), "
            f"converged {result['converged']:.2%}"
        )
        for s in sur.strategies:
            print(
                f"  {s:>8}: agreement {result['agreement'][s]:.4%} "
                f"(converged samples {result['agreement_converged'][s]:.4%})"
            )
    sys.stdout.flush()
    return summary


main = hydra_entry("predict", run)

if __name__ == "__main__":
    main()
