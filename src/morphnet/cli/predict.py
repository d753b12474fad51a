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

A surrogate trained on a step dataset (``morphnet-simulate steps.n=…``) reads the actuations before and
after each step side by side (columns ``B_x_before, …, B_x, …``; an ``.h5`` input must be a step dataset,
a static checkpoint refuses one, naming its input fields); ``verify`` and ``fallback`` are refused for it (the
exact solver labels static equilibria, not the class after a motion).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry
from morphnet.data.tables import read_actuations
from morphnet.learning.predict import (
    check_prediction_output,
    predict_timed,
    prediction_table,
    stored_agreement,
    verify,
    write_predictions,
)
from morphnet.util.files import locked
from morphnet.util.hydra import plain_config

__all__ = ["check_prediction_output", "main", "read_actuations", "run", "verify", "write_predictions"]

KEYS = (
    "ckpt", "input", "output", "columns", "scene", "verify", "verify_max", "solver", "device", "batch_size",
    "max_rows", "threads", "allow_mismatch", "fallback", "error_rate", "confidence", "overwrite",
)  # fmt: skip


def run(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    """Predict (and optionally verify) the actuations of ``cfg.input`` with ``cfg.ckpt``."""
    c: dict[str, Any] = (
        plain_config(cfg, "ckpt=surrogate.pt input=u.npy") if isinstance(cfg, DictConfig) else dict(cfg)
    )
    unknown = sorted(set(c) - {*KEYS, "hydra"})
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(KEYS))})")
    overwrite = c.get("overwrite", False)
    if not isinstance(overwrite, bool):
        raise ValueError(f"overwrite: expected true/false, got {overwrite!r}")
    output = c.get("output") or None
    with contextlib.ExitStack() as stack:
        if output is not None:  # refused before any work; held until the file is published
            check_prediction_output(output, (c.get("input"), c.get("ckpt")), overwrite)
            stack.enter_context(locked(output, what="output"))
        return _run(c, output, overwrite)


def _fallback(c: Mapping[str, Any]) -> tuple[str | None, float | None, float | None]:
    """``fallback``, ``error_rate`` and ``confidence`` of the config, checked together."""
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
    return fallback, None if error_rate is None else float(error_rate), confidence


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
    fallback, error_rate, confidence = _fallback(c)
    if fallback is not None or c.get("verify"):  # refused before any work for a step surrogate
        sur.require_static("fallback=exact" if fallback is not None else "verify=true")
    if fallback is not None:
        sur.threshold(error_rate, confidence)  # a missing calibration or a bad δ fails before work
    res = predict_timed(
        sur, u, batch_size=int(c.get("batch_size", 65536)), fallback=fallback, error_rate=error_rate,
        confidence=confidence,
    )  # fmt: skip
    pred, summary = res.prediction, res.summary(sur.notes)
    print(
        f"{sur}\npredicted {len(u)} samples in {res.seconds * 1e3:.1f} ms ({res.samples_per_s:.3g} samples/s)"
    )
    if res.n_fallback is not None:
        print(
            f"fallback=exact, error_rate={error_rate:g}: {res.n_fallback} of {len(u)} samples "
            f"({summary['fallback_rate']:.3%}) solved and labelled exactly (low confidence or outside the "
            "training domain); the timing includes them"
        )
    if res.out_of_domain:
        print(
            f"warning: {res.out_of_domain} of {len(u)} samples lie outside the training domain "
            f"({sur.domain.describe(sur.actuation_names)}): their predictions are extrapolations "
            "(in_domain = false)"
        )
    if output is not None:
        inputs = (c.get("input"), c.get("ckpt"))
        path = write_predictions(output, u, sur.actuation_names, pred, overwrite, inputs, lock=False)
        summary["output"] = str(path)
        print(f"predictions: {path}")
    else:
        print(prediction_table(u, sur.actuation_names, pred, int(c.get("max_rows", 20))))
    if stored:
        summary["stored_agreement"] = stored_agreement(pred, stored, sur.strategies)
        print(
            "agreement with the labels stored in the input file (converged samples): "
            + ", ".join(f"{s} {a:.4%}" for s, a in summary["stored_agreement"].items())
        )
    if c.get("verify"):
        n = len(u) if c.get("verify_max") is None else min(len(u), int(c["verify_max"]))
        scene, solver = c.get("scene") or None, c.get("solver") or {}
        v = verify(sur, u[:n], pred, scene, solver, allow_mismatch=allow, surrogate_rate=res.samples_per_s)
        summary["verify"] = v
        print(
            f"verify: solved and labelled {n} samples exactly in {v['exact_seconds']:.2f} s "
            f"({v['exact_samples_per_s']:.3g} samples/s; surrogate {v['speedup']:.0f}× faster), "
            f"converged {v['converged']:.2%}"
        )
        for s in sur.strategies:
            print(
                f"  {s:>8}: agreement {v['agreement'][s]:.4%} "
                f"(converged samples {v['agreement_converged'][s]:.4%})"
            )
    sys.stdout.flush()
    return summary


main = hydra_entry("predict", run)

if __name__ == "__main__":
    main()
