"""morphnet.Surrogate: the weights_only checkpoint format (round trip, refusal of pickled objects, foreign
and corrupt files), scene checks, batched prediction, the network's field features, metrics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from morphnet.learning.checkpoint import CHECKPOINT_FORMAT, CheckpointError, read_checkpoint, write_checkpoint
from morphnet.learning.metrics import classification_report, expected_calibration_error
from morphnet.learning.net import MorphNet, field_columns, make_spec
from morphnet.learning.surrogate import SceneMismatchError, Surrogate
from morphnet.physics.scene import Scene
from tests.conftest import run_python

MARKER = Path("/tmp/surrogate_test_pickle_marker")


class _Evil:
    """Unpickling this would run code (create a marker file)."""

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (MARKER.touch, ())


def _meta(regression: bool = False) -> dict:
    spec = make_spec(
        actuation_names=["B_x", "B_z"],
        strategies=["initial", "max"],
        num_classes={"initial": 4, "max": 4},
        hidden=32,
        depth=2,
        harmonics=3,
        regression="projections_initial" if regression else None,
        regression_shape=[9],
    )
    return {
        "spec": spec,
        "scene": "mag3_planar",
        "actuation_names": ["B_x", "B_z"],
        "strategies": ["initial", "max"],
        "class_names": {"initial": ["J", "C", "S", "S+1"], "max": ["M0", "M1", "M2", "M3"]},
        "normalisation": {"mean": [0.0, 0.0], "std": [0.04, 0.04], "field_scale": 0.08},
    }


def _surrogate(regression: bool = False, seed: int = 0) -> Surrogate:
    from morphnet.learning.net import build_net

    torch.manual_seed(seed)
    meta = _meta(regression)
    net = build_net(meta)
    if regression:
        net.set_regression_statistics(np.linspace(-1, 1, 9), np.full(9, 0.5))
    return Surrogate(net, meta)


def _u(n: int = 500, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.08, 0.08, size=(n, 2))


def test_import_morphnet_does_not_import_lightning() -> None:
    code = (
        "import sys, morphnet; assert 'pytorch_lightning' not in sys.modules; "
        "from morphnet import Surrogate; import morphnet.learning.surrogate; "
        "assert 'pytorch_lightning' not in sys.modules and 'h5py' not in sys.modules; print('ok')"
    )
    out = run_python(code, check=True)
    assert out.stdout.strip() == "ok"


def test_round_trip_identical(tmp_path: Path) -> None:
    sur = _surrogate(regression=True)
    u = _u()
    before = sur.predict(u)
    path = sur.save(tmp_path / "s.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == CHECKPOINT_FORMAT and isinstance(raw["metadata"], str)
    json.loads(raw["metadata"])
    again = Surrogate.load(path, scene="mag3_planar")
    after = again.predict(u)
    for s in ("initial", "max"):
        assert torch.equal(before.probabilities[s], after.probabilities[s])
        assert torch.equal(before.classes[s], after.classes[s])
    assert torch.equal(before.regression, after.regression)
    assert after.regression.shape == (500, 9) and after.regression_name == "projections_initial"


def test_trained_checkpoint_round_trip(trained_run) -> None:
    best, exported = trained_run["best_checkpoint"], trained_run["surrogate"]
    a, b = Surrogate.load(best), Surrogate.load(exported)
    u = _u(2000, seed=5)
    pa, pb = a.predict(u), b.predict(u)
    for s in a.strategies:
        assert torch.equal(pa.probabilities[s], pb.probabilities[s])
    assert torch.equal(pa.regression, pb.regression)
    assert a.metadata["normalisation"] == b.metadata["normalisation"]
    assert b.scene().n_joints == 8  # the stored scene config (not the shipped 20-joint scene)


def test_prediction_api() -> None:
    sur = _surrogate()
    u = _u(1000)
    pred = sur.predict(u)
    for s in sur.strategies:
        p = pred.probabilities[s]
        assert p.shape == (1000, 4) and p.dtype == torch.float32
        torch.testing.assert_close(p.sum(1), torch.ones(1000))
        assert torch.equal(pred.classes[s], p.argmax(1))
        names = pred.names[s]
        assert names.shape == (1000,) and set(names) <= set(sur.class_names[s])
        assert all(names[i] == sur.class_names[s][int(pred.classes[s][i])] for i in range(0, 1000, 97))
    chunked = sur.predict(torch.as_tensor(u), batch_size=77)
    for s in sur.strategies:
        torch.testing.assert_close(chunked.probabilities[s], pred.probabilities[s])
    one = sur.predict(u[3])
    assert len(one) == 1 and int(one.classes["initial"][0]) == int(pred.classes["initial"][3])
    assert len(sur.predict(np.zeros((0, 2)))) == 0
    flat = pred.numpy()
    assert flat["initial_prob"].shape == (1000, 4) and flat["max_name"].dtype.kind == "U"
    with pytest.raises(ValueError, match=r"\(B, 2\)"):
        sur.predict(np.zeros((4, 3)))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_predict_refuses_non_finite_actuation_naming_the_sample(bad: float) -> None:
    sur = _surrogate()
    with pytest.raises(ValueError, match=r"actuation B_x is not finite \(sample 1\)"):
        sur.predict([[0.01, 0.0], [bad, 0.01]])
    with pytest.raises(ValueError, match=r"B_z is not finite \(sample 0\)"):
        sur.logits(torch.tensor([[0.0, bad]]))


def test_domain_of_an_older_checkpoint_comes_from_its_scene(tmp_path: Path) -> None:
    """Metadata without a recorded domain (as written before domains were recorded) still loads; the
    domain is the scene's: |B| ≤ 80 mT for mag3_planar."""
    path = _surrogate().save(tmp_path / "old.pt")
    sur = Surrogate.load(path, scene="mag3_planar")
    assert "domain" not in sur.metadata
    dom = sur.domain
    assert (
        dom.source == "scene bounds" and dom.field_max == pytest.approx(0.08) and dom.field_columns == (0, 1)
    )
    u = [[0.0, 0.05], [0.7, 0.7], [0.0, -0.0805], [0.06, 0.06]]  # 50 mT; 0.99 T; 80.5 mT (slack); 85 mT
    assert sur.predict(u).in_domain.tolist() == [True, False, True, False]
    assert dom.describe(sur.actuation_names).startswith("|B| ≤ 0.08 T, B_x ∈ [-0.08, 0.08]")


def test_domain_recorded_from_the_training_actuations(trained_run, surrogate_data) -> None:
    """The checkpoint records the range of its training actuations: against the training file itself."""
    from morphnet.data import read_arrays

    sur = Surrogate.load(trained_run["surrogate"])
    dom = sur.domain
    assert dom.source == "training data" and sur.metadata["domain"] == dom.to_json()
    u = read_arrays(surrogate_data["train"], ["actuation"])["actuation"]
    magnitude = np.linalg.norm(u, axis=1)
    f32 = 1e-6  # the training split holds the actuations in float32
    assert magnitude.max() * 0.99 < dom.field_max <= magnitude.max() * (1 + f32)  # split: 90 % of the file
    assert np.all(dom.low >= u.min(0) - f32 * 0.08) and np.all(dom.high <= u.max(0) + f32 * 0.08)
    assert np.all(dom.high - dom.low > 0.99 * (u.max(0) - u.min(0)))
    pred = sur.predict(np.array([[0.0, 0.05], [1.0, 0.0], [0.06, 0.06], [0.0, -dom.field_max]]))
    assert pred.in_domain.tolist() == [True, False, False, True]
    assert pred.numpy()["in_domain"].dtype == bool
    assert Surrogate.load(trained_run["best_checkpoint"]).domain.to_json() == dom.to_json()  # Lightning .ckpt


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_predict_on_gpu() -> None:
    sur = _surrogate()
    u = _u(4096)
    cpu = sur.predict(u)
    gpu = sur.to("cuda").predict(u)
    for s in sur.strategies:
        assert gpu.probabilities[s].device.type == "cuda"
        torch.testing.assert_close(gpu.probabilities[s].cpu(), cpu.probabilities[s], atol=1e-4, rtol=1e-4)


def test_scene_mismatch_refused(tmp_path: Path) -> None:
    path = _surrogate().save(tmp_path / "s.pt")
    with pytest.raises(SceneMismatchError) as err:
        Surrogate.load(path, scene="mag3_spatial")
    msg = str(err.value)
    assert "mag3_planar" in msg and "mag3_spatial" in msg
    assert "['B_x', 'B_z']" in msg and "['B_x', 'B_y', 'B_z']" in msg

    Surrogate.load(path, scene=Scene.from_config("tip_magnet_planar"))  # same layout: accepted


def test_pickled_objects_refused(tmp_path: Path) -> None:
    MARKER.unlink(missing_ok=True)
    evil = tmp_path / "evil.pt"
    torch.save(
        {"format": CHECKPOINT_FORMAT, "format_version": 1, "metadata": "{}", "state_dict": {}, "x": _Evil()},
        evil,
    )
    with pytest.raises(CheckpointError, match="refusing to load"):
        Surrogate.load(evil)
    assert not MARKER.exists()  # nothing was executed
    # a Lightning-style checkpoint whose hyperparameters hold an object
    lit = tmp_path / "lit.ckpt"
    torch.save({"state_dict": {"net.w": torch.zeros(1)}, "hyper_parameters": {"morphnet": _Evil()}}, lit)
    with pytest.raises(CheckpointError, match="pickled Python objects"):
        read_checkpoint(lit)
    assert not MARKER.exists()


def test_foreign_and_corrupt_refused(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(3)}, "epoch": 3}, foreign)
    with pytest.raises(CheckpointError, match="foreign checkpoint"):
        Surrogate.load(foreign)
    tensor_only = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), tensor_only)
    with pytest.raises(CheckpointError, match="not a morphnet surrogate"):
        Surrogate.load(tensor_only)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00\x01 this is not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        Surrogate.load(garbage)
    good = _surrogate().save(tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError):
        Surrogate.load(truncated)
    # valid container, wrong weights for the spec
    sd, meta = read_checkpoint(good)
    meta["spec"] = {**meta["spec"], "hidden": 16}
    bad = write_checkpoint(tmp_path / "bad.pt", sd, meta)
    with pytest.raises(CheckpointError, match="do not match"):
        Surrogate.load(bad)
    with pytest.raises(CheckpointError, match="lacks"):
        write_checkpoint(tmp_path / "x.pt", sd, {"spec": meta["spec"]})
    with pytest.raises(CheckpointError, match="plain JSON"):
        write_checkpoint(tmp_path / "x.pt", sd, {**meta, "extra": torch.zeros(1)})
    with pytest.raises(FileNotFoundError):
        Surrogate.load(tmp_path / "missing.pt")


def test_field_features() -> None:
    assert field_columns(["B_x", "B_y", "B_z"]) == [0, 1, 2]
    assert field_columns(["T_1", "T_2"]) == []
    net = MorphNet(_meta()["spec"])
    net.encoder.set_statistics([0.0, 0.0], [0.04, 0.04], 0.08)
    phi, r = 0.3, 0.04
    u = torch.tensor([[r * math.sin(phi), r * math.cos(phi)]])
    f = net.encoder(u)[0]
    # raw (2), magnitude (1), direction (2), harmonics k = 2, 3 (cos, cos, sin, sin)
    assert f.shape == (9,) and net.encoder.n_features == 9
    torch.testing.assert_close(f[:2], u[0] / 0.04)
    torch.testing.assert_close(f[2], torch.tensor(2 * r / 0.08 - 1))
    torch.testing.assert_close(f[3:5], torch.tensor([math.sin(phi), math.cos(phi)]))
    torch.testing.assert_close(
        f[5:], torch.tensor([math.cos(2 * phi), math.cos(3 * phi), math.sin(2 * phi), math.sin(3 * phi)])
    )
    assert torch.isfinite(net.encoder(torch.zeros(1, 2))).all()
    with pytest.raises(ValueError, match="field"):
        make_spec(
            actuation_names=["T_1"], strategies=["initial"], num_classes={"initial": 3}, features=["field"]
        )
    tendon = make_spec(actuation_names=["T_1", "T_2"], strategies=["initial"], num_classes={"initial": 3})
    assert tendon["features"] == ["raw"] and tendon["field_columns"] == []


def test_metrics() -> None:
    labels = np.array([0, 0, 1, 1, 2, 2])
    probs = np.eye(3)[[0, 1, 1, 1, 2, 0]]
    r = classification_report(
        probs, labels, class_names=["J", "C", "S"], margins=np.array([0, 0.2, 0.2, 1, 1, 0])
    )
    assert r["accuracy"] == pytest.approx(4 / 6) and r["majority_accuracy"] == pytest.approx(2 / 6)
    assert r["confusion"] == [[1, 1, 0], [0, 2, 0], [1, 0, 1]]
    assert r["recall"] == {"J": 0.5, "C": 1.0, "S": 0.5}
    assert r["ece"] == pytest.approx(2 / 6)  # confidence 1 everywhere, accuracy 4/6
    assert sum(r["margin"]["count"]) == 6
    assert r["margin"]["accuracy"][0] == pytest.approx(1 / 2)  # margin-0 samples: one right, one wrong
    ece, _ = expected_calibration_error(
        np.full((1000, 2), 0.5), np.r_[np.zeros(500), np.ones(500)].astype(int)
    )
    assert ece == pytest.approx(0.0, abs=1e-12)
    json.dumps(r)


def test_warm_start() -> None:
    spec = make_spec(
        actuation_names=["B_x", "B_z"],
        strategies=["initial"],
        num_classes={"initial": 4},
        hidden=16,
        depth=1,
        regression="theta",
        regression_shape=[8, 1],
    )
    meta = {**_meta(), "spec": spec, "strategies": ["initial"]}
    sur = Surrogate(MorphNet(spec), meta)
    theta = sur.warm_start(_u(5))
    assert theta.shape == (5, 8, 1) and theta.dtype == torch.float64
    with pytest.raises(ValueError, match=r"model\.regression=theta"):
        _surrogate().warm_start(_u(5))


def test_differentiable_prediction() -> None:
    sur = _surrogate(regression=True)
    u = torch.tensor(_u(6), dtype=torch.float64, requires_grad=True)
    pred = sur.predict(u, differentiable=True)
    (pred.probabilities["initial"][:, 1].sum() + pred.regression.sum()).backward()
    assert (
        u.grad is not None
        and u.grad.shape == (6, 2)
        and torch.isfinite(u.grad).all()
        and u.grad.abs().sum() > 0
    )
    fast = sur.predict(u.detach())
    assert not fast.probabilities["initial"].requires_grad
    torch.testing.assert_close(fast.probabilities["initial"], pred.probabilities["initial"].detach())
