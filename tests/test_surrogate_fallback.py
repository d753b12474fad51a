"""Prediction that never guesses silently: the split-conformal threshold against brute force and its
guarantee by simulation, ``predict(fallback="exact", error_rate=δ)`` on a real trained surrogate (δ = 0:
every label exact; fallback rows equal the exact solver's; out-of-domain rows always solved), the
calibration in the checkpoint (plain tensors; older checkpoints load and refuse δ > 0), and
``morphnet-predict fallback=exact``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from morphnet.learning.calibration import Calibration
from morphnet.learning.checkpoint import read_checkpoint, read_checkpoint_tensors, write_checkpoint
from tests.test_predict import predict_cfg


def _calibration(n: int, gen: torch.Generator) -> Calibration:
    """Scores that separate right from wrong imperfectly (wrong ones lower on average), three heads."""
    wrong = torch.rand(n, 3, generator=gen) < torch.tensor([0.05, 0.02, 0.03])
    scores = torch.rand(n, 3, generator=gen) * 4 + torch.where(wrong, 0.0, 2.0)
    return Calibration(["initial", "distal", "max"], scores.float(), ~wrong)


def test_threshold_is_the_smallest_admissible_one() -> None:
    """τ(δ) is the smallest threshold with (accepted wrong + 1)/(n + 1) ≤ δ (brute force over all scores)."""
    gen = torch.Generator().manual_seed(0)
    cal = _calibration(300, gen)
    score = cal.scores.double().amin(1)
    wrong = ~cal.correct.all(1)
    for delta in (0.0, 1e-3, 1 / 301, 0.01, 0.05, 0.2, 1.0):
        tau = cal.threshold(delta)
        admissible = [
            x
            for x in [*score.tolist(), math.inf, -math.inf]
            if (int((wrong & (score >= x)).sum()) + 1) / 301 <= delta
        ]
        best = min(admissible) if admissible else math.inf
        # same accepted set as the brute-force threshold (τ sits just above a wrong sample's score)
        assert torch.equal(score >= tau, score >= best) or (best == -math.inf and bool((score >= tau).all()))
    assert cal.threshold(0.0) == math.inf and cal.threshold(1 / 302) == math.inf
    with pytest.raises(ValueError, match="error_rate"):
        cal.threshold(1.5)
    with pytest.raises(ValueError, match="not calibrated"):
        cal.threshold(0.1, ["sampled"])


def test_conformal_guarantee_by_simulation() -> None:
    """Exchangeable calibration and test draws: the rate of accepted wrong labels averages at most δ, and
    the threshold does accept most samples (the check is not vacuous)."""
    gen = torch.Generator().manual_seed(1)
    delta, n, reps = 0.02, 200, 3000
    errors, accepted = 0, 0
    for _ in range(reps):
        cal = _calibration(n + 1, gen)
        tau = Calibration(cal.strategies, cal.scores[:n], cal.correct[:n]).threshold(delta)
        score, wrong = float(cal.scores[n].double().min()), not bool(cal.correct[n].all())
        accepted += score >= tau
        errors += (score >= tau) and wrong
    assert errors / reps <= delta + 3 * math.sqrt(delta / reps)
    assert accepted / reps > 0.5


def test_confidence_threshold_controls_the_risk_with_high_probability() -> None:
    """``confidence = 1 − α``: the allowance is the largest k with P(Bin(n, δ) ≤ k) ≤ α (checked against
    the binomial sum), and over many calibration draws the true error rate of the accepted labels exceeds δ
    in at most about α of them — where the average rule exceeds it far more often."""
    from morphnet.learning.calibration import _binomial_allowance

    for n, delta, conf in ((50_000, 1e-4, 0.95), (300, 0.02, 0.9), (1000, 1e-5, 0.95)):
        k = _binomial_allowance(n, delta, conf)
        cdf = [
            sum(math.comb(n, i) * delta**i * (1 - delta) ** (n - i) for i in range(j + 1)) for j in (k, k + 1)
        ]
        assert (k == -1 or cdf[0] <= 1 - conf) and cdf[1] > 1 - conf
    assert _binomial_allowance(50_000, 1e-4, 0.95) == 1

    gen = torch.Generator().manual_seed(3)
    delta, n, reps, alpha = 0.02, 400, 400, 0.1
    population = _calibration(200_000, gen)  # the "true" distribution: risks measured on it
    pop_score = population.scores.double().amin(1)
    pop_wrong = ~population.correct.all(1)

    def risk(tau: float) -> float:
        return float((pop_wrong & (pop_score >= tau)).double().mean())

    exceed = {"average": 0, "confidence": 0}
    for _ in range(reps):
        cal = _calibration(n, gen)
        exceed["average"] += risk(cal.threshold(delta)) > delta
        exceed["confidence"] += risk(cal.threshold(delta, confidence=1 - alpha)) > delta
    assert exceed["confidence"] / reps <= alpha + 3 * math.sqrt(alpha / reps)
    assert exceed["average"] > exceed["confidence"]
    with pytest.raises(ValueError, match="confidence"):
        population.threshold(0.01, confidence=1.0)


def test_delta_zero_every_label_is_exact(trained_run) -> None:
    from morphnet.learning.surrogate import Surrogate

    sur = Surrogate.load(trained_run["surrogate"])
    u = np.random.default_rng(4).uniform(-0.05, 0.05, size=(40, 2))
    pred = sur.predict(u, fallback="exact", error_rate=0)
    assert bool(pred.fallback.all())
    _, labels = sur.exact(u)
    for s in sur.strategies:
        assert torch.equal(pred.classes[s], labels[s].count)
        assert torch.equal(pred.probabilities[s].argmax(1), labels[s].count)
        assert bool((pred.probabilities[s].max(1).values == 1).all())


def test_fallback_rows_are_exact_and_out_of_domain_rows_always_fall_back(trained_run) -> None:
    from morphnet.learning.surrogate import Surrogate

    sur = Surrogate.load(trained_run["surrogate"])
    assert sur.calibration is not None and len(sur.calibration) > 500  # calibrated by morphnet-train
    u = np.random.default_rng(5).uniform(-0.05, 0.05, size=(60, 2))
    u[:3] = [[1.0, 0.0], [0.0, -0.5], [0.3, 0.3]]  # far outside the training fields (≤ 80 mT)
    plain = sur.predict(u)
    pred = sur.predict(u, fallback="exact", error_rate=0.05)
    assert bool(pred.fallback[:3].all()) and not bool(pred.in_domain[:3].any())
    rows = pred.fallback.nonzero()[:, 0]
    assert 3 <= rows.numel() < len(u)
    _, labels = sur.exact(u[rows.numpy()])
    score = torch.stack([plain.probabilities[s].max(1).values for s in sur.strategies], 1)
    for s in sur.strategies:
        assert torch.equal(pred.classes[s][rows], labels[s].count)
        keep = ~pred.fallback
        assert torch.equal(pred.classes[s][keep], plain.classes[s][keep])
    assert float(score[~pred.fallback].min()) > 0.5  # the accepted ones are confident
    everything = sur.predict(u, fallback="exact", error_rate=1.0)
    assert torch.equal(everything.fallback, ~everything.in_domain)  # δ = 1: only the domain check


def test_calibration_round_trip_and_older_checkpoints(trained_run, tmp_path: Path) -> None:
    from morphnet.learning.surrogate import Surrogate

    sur = Surrogate.load(trained_run["surrogate"])
    state, meta, tensors = read_checkpoint_tensors(trained_run["surrogate"])  # weights_only, plain tensors
    assert set(tensors) == {"calibration.scores", "calibration.correct"}
    assert meta["calibration"]["n"] == len(sur.calibration) and meta["calibration"]["score"] == "logit_margin"
    again = Surrogate.load(sur.save(tmp_path / "again.pt"))
    assert torch.equal(again.calibration.scores, sur.calibration.scores)
    assert again.threshold(1e-2) == sur.threshold(1e-2)
    # a checkpoint written before calibrations were stored: loads, predicts, refuses δ > 0, allows δ = 0
    meta.pop("calibration")
    old = write_checkpoint(tmp_path / "old.pt", state, meta)
    assert read_checkpoint(old)[1].get("calibration") is None
    legacy = Surrogate.load(old)
    assert legacy.calibration is None
    u = np.array([[0.01, 0.02], [0.03, -0.04]])
    assert len(legacy.predict(u)) == 2
    with pytest.raises(ValueError, match="no calibration"):
        legacy.predict(u, fallback="exact", error_rate=1e-3)
    assert bool(legacy.predict(u, fallback="exact", error_rate=0).fallback.all())
    for bad in ({"fallback": "guess", "error_rate": 0.1}, {"fallback": "exact"}, {"error_rate": 0.1}):
        with pytest.raises(ValueError, match=r"fallback|error_rate"):
            sur.predict(u, **bad)


def test_predict_cli_fallback(trained_run, tmp_path: Path, capsys) -> None:
    from morphnet.cli.predict import run

    u = np.random.default_rng(6).uniform(-0.05, 0.05, size=(30, 2))
    np.save(tmp_path / "u.npy", u)
    ckpt = trained_run["surrogate"]
    args = [f"ckpt={ckpt}", f"input={tmp_path / 'u.npy'}", f"output={tmp_path / 'p.npy'}"]
    summary = run(predict_cfg([*args, "fallback=exact", "error_rate=0", "verify=true"]))
    assert summary["fallback"] == 30 and summary["verify"]["agreement"]["initial"] == 1.0
    arr = np.load(tmp_path / "p.npy", allow_pickle=False)
    assert arr["fallback"].all()
    assert "solved and labelled exactly" in capsys.readouterr().out
    args.append("overwrite=true")  # p.npy exists now: an existing output is replaced only when asked
    summary = run(predict_cfg([*args, "fallback=exact", "error_rate=0.01"]))
    assert 0 <= summary["fallback_rate"] < 1
    sure = run(predict_cfg([*args, "fallback=exact", "error_rate=0.01", "confidence=0.95"]))
    assert sure["fallback_rate"] >= summary["fallback_rate"]  # the high-probability rule is stricter
    with pytest.raises(ValueError, match="confidence: needs fallback=exact"):
        run(predict_cfg([*args, "confidence=0.95"]))
    with pytest.raises(ValueError, match="error_rate: needs fallback=exact"):
        run(predict_cfg([*args, "error_rate=0.01"]))
    with pytest.raises(ValueError, match="needs error_rate"):
        run(predict_cfg([*args, "fallback=exact"]))
