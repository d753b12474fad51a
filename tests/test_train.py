"""morphnet-train: config composition of every group option, data module (split, filters, weights,
normalisation), fast_dev_run, a short real training run, checkpoint contents, DDP on two CPU processes."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from morphnet.util.hydra import conf_dir
from tests.test_surrogate_helpers import (
    N_TRAIN,
    QUIET,
    train_config,
)

GROUPS = ("data", "model", "trainer", "callbacks", "logger", "experiment")


def _options() -> list[tuple[str, str]]:
    return [(g, p.stem) for g in GROUPS for p in sorted((conf_dir() / g).glob("*.yaml"))]


def test_every_group_has_options() -> None:
    found = {g for g, _ in _options()}
    assert found == set(GROUPS)
    assert ("trainer", "ddp_sim") in _options()


@pytest.mark.parametrize(("group", "option"), _options(), ids=lambda x: str(x))
def test_compose_group_option(group: str, option: str) -> None:
    from morphnet.learning.datamodule import DataConfig
    from morphnet.learning.module import OPTIM_DEFAULTS
    from morphnet.learning.net import make_spec
    from morphnet.learning.train import build_callbacks, build_loggers, trainer_kwargs

    overrides = [f"{group}={option}", "data.path=dummy.h5"]
    if group == "experiment":  # the benchmark recipes train on one file and test on another
        overrides.append("data.test_path=dummy_test.h5")
    cfg = train_config(overrides)
    c = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(c, dict)
    assert set(c) >= {"data", "model", "trainer", "callbacks", "logger", "seed"}
    assert not OmegaConf.missing_keys(cfg)
    DataConfig.from_mapping(c["data"])
    kw = trainer_kwargs(c["trainer"])
    assert "accelerator" in kw and "devices" in kw
    m = c["model"]
    assert set(m["optim"]) <= set(OPTIM_DEFAULTS)
    make_spec(
        actuation_names=["B_x", "B_z"],
        strategies=["initial", "max"],
        num_classes={"initial": 4, "max": 4},
        regression="theta" if m["regression"] else None,
        regression_shape=[8, 1],
        **{
            k: m[k]
            for k in (
                "hidden",
                "depth",
                "activation",
                "dropout",
                "residual",
                "layer_norm",
                "features",
                "harmonics",
            )
        },
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="logger.tensorboard")
        build_loggers(c["logger"], Path("unused"))
    build_callbacks(c["callbacks"], Path("unused"), has_logger=True, progress=True)
    if group == "trainer" and option == "ddp_sim":
        assert kw["accelerator"] == "cpu" and kw["devices"] == 2 and kw["strategy"] in ("ddp_spawn", "ddp")
    if group == "experiment":
        assert (conf_dir() / "experiment" / f"{option}.yaml").read_text().startswith("# @package _global_")


def test_config_errors_name_the_key(surrogate_data) -> None:
    from morphnet.learning.datamodule import DataConfig
    from morphnet.learning.train import train, trainer_kwargs

    with pytest.raises(ValueError, match=r"data\.bogus"):
        DataConfig.from_mapping({"path": "x.h5", "bogus": 1})
    with pytest.raises(ValueError, match=r"data\.path"):
        DataConfig.from_mapping({"path": "???"})
    with pytest.raises(ValueError, match=r"trainer\.max_epoch"):
        trainer_kwargs({"max_epoch": 3})
    with pytest.raises(ValueError, match=r"missing value for data\.path"):
        train(train_config([]))
    with pytest.raises(ValueError, match=r"model\.optim\.lrate"):
        train(train_config([f"data.path={surrogate_data['train']}", "+model.optim.lrate=1", *QUIET]))
    with pytest.raises(ValueError, match=r"model\.activation"):
        train(train_config([f"data.path={surrogate_data['train']}", "model.activation=swish", *QUIET]))


def test_datamodule_split_filters_weights(surrogate_data) -> None:
    from morphnet.data import read_arrays
    from morphnet.learning.datamodule import MorphDataModule

    path = surrogate_data["train"]
    base = {"path": str(path), "split": [0.7, 0.15, 0.15], "split_seed": 3}
    dm = MorphDataModule(base)
    meta = dm.metadata()
    d = meta["data"]
    assert d["n_train"] + d["n_val"] + d["n_test"] == N_TRAIN  # every sample converged, no ambiguous label
    rows = {k: dm._rows[k] for k in ("train", "val", "test")}
    assert not set(rows["train"]) & set(rows["val"]) and not set(rows["train"]) & set(rows["test"])
    again = MorphDataModule(base)
    again.load()
    assert all(np.array_equal(rows[k], again._rows[k]) for k in rows)
    u = read_arrays(path, ["actuation"])["actuation"]
    np.testing.assert_allclose(meta["normalisation"]["mean"], u[rows["train"]].mean(0), rtol=1e-5)
    np.testing.assert_allclose(meta["normalisation"]["std"], u[rows["train"]].std(0), rtol=1e-4)
    assert meta["actuation_names"] == ["B_x", "B_z"]
    assert meta["strategies"] == ["initial", "distal", "max"]
    assert meta["class_names"]["initial"][:3] == ["J", "C", "S"]
    assert meta["scene"] == "mag3_planar" and meta["scene_config"]["robot"]["n_joints"] == 8
    json.dumps(meta)  # plain types only

    filt = MorphDataModule(
        {**base, "min_margin": 0.05, "margin_weighting": "linear", "margin_scale": 0.2, "weight_floor": 0.25}
    )
    f = filt.metadata()["data"]
    train = filt.split("train")
    assert f["n_train"] < d["n_train"] and train["m"].min() >= 0.05
    assert f["n_test"] == d["n_test"]  # the test split is not margin-filtered
    w = train["w"]
    assert w.min() >= 0.25 and w.max() <= 1.0 and (w < 1).any()
    np.testing.assert_allclose(
        w.numpy(), np.maximum(np.minimum(train["m"].numpy() / 0.2, 1), 0.25), rtol=1e-6
    )
    batch = next(iter(filt.train_dataloader()))
    assert set(batch) == {"u", "y", "m", "w"} and batch["u"].dtype == torch.float32
    assert batch["y"].shape == (filt.config.batch_size, 3)

    streamed = MorphDataModule({**base, "in_memory": False}, regression="theta")
    b = next(iter(streamed.val_dataloader()))
    assert b["target"].shape[1] == 8 and torch.equal(b["u"], streamed.split("val")["u"][: len(b["u"])])
    with pytest.raises(ValueError, match=r"num_classes\.initial"):
        MorphDataModule(base, num_classes={"initial": 2}).load()
    with pytest.raises(ValueError, match="regression"):
        MorphDataModule(base, regression="velocity").load()


def test_fast_dev_run_and_seed(surrogate_data, tmp_path: Path, restore_threads) -> None:
    from morphnet.learning.surrogate import Surrogate
    from morphnet.learning.train import train

    over = [f"data.path={surrogate_data['train']}", "trainer.fast_dev_run=true", "plots=false", *QUIET]
    a = train(train_config([*over, f"output_dir={tmp_path / 'a'}"]))
    b = train(train_config([*over, f"output_dir={tmp_path / 'b'}"]))
    assert a["best_checkpoint"] is None  # fast_dev_run saves no checkpoint; the surrogate is still exported
    sa, sb = Surrogate.load(a["surrogate"]), Surrogate.load(b["surrogate"])
    for (ka, va), (kb, vb) in zip(sa.net.state_dict().items(), sb.net.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb), ka  # seed_everything: identical runs
    assert set(a["test"]) == {"initial", "distal", "max"}


def test_real_training_beats_majority(trained_run) -> None:
    test = trained_run["test"]
    ini = test["initial"]
    assert ini["accuracy"] >= ini["majority_accuracy"] + 0.2, test
    assert ini["accuracy"] >= 0.95, test
    for s in ("distal", "max"):
        assert test[s]["accuracy"] > test[s]["majority_accuracy"] + 0.05, test
    assert test["regression"]["name"] == "projections_initial" and test["regression"]["rmse"] < 0.1
    ckpt_dir = Path(trained_run["best_checkpoint"]).parent
    for name in (
        "surrogate.pt",
        "test_metrics.json",
        "summary.json",
        "test_confusion.png",
        "test_recall.png",
        "test_calibration.png",
        "test_margin.png",
    ):
        assert (ckpt_dir / name).is_file(), name
    metrics = json.loads((ckpt_dir / "test_metrics.json").read_text())
    r = metrics["strategies"]["initial"]
    assert np.asarray(r["confusion"]).sum() == r["n"] == 1000  # the separate test file (another seed)
    assert 0 <= r["ece"] < 0.1 and sum(r["margin"]["count"]) == r["n"]
    assert set(r["recall"]) == set(r["class_names"])
    assert list(Path(trained_run["output_dir"]).glob("csv/*/metrics.csv"))


def test_checkpoint_is_plain(trained_run) -> None:
    ckpt = torch.load(trained_run["best_checkpoint"], map_location="cpu", weights_only=True)
    meta = ckpt["hyper_parameters"]["morphnet"]
    json.dumps(ckpt["hyper_parameters"])
    assert meta["scene"] == "mag3_planar" and meta["actuation_names"] == ["B_x", "B_z"]
    assert meta["strategies"] == ["initial", "distal", "max"]
    assert meta["class_names"]["initial"][:4] == ["J", "C", "S", "S+1"]
    assert set(meta["normalisation"]) >= {"mean", "std", "field_scale", "regression_mean", "regression_std"}
    assert meta["spec"]["hidden"] == 128 and meta["data"]["test_seed"] == 1
    sd = ckpt["state_dict"]
    np.testing.assert_allclose(sd["net.encoder.mean"].numpy(), meta["normalisation"]["mean"], rtol=1e-6)
    np.testing.assert_allclose(sd["net.encoder.std"].numpy(), meta["normalisation"]["std"], rtol=1e-6)


def test_ddp_sim(surrogate_data, tmp_path: Path, restore_threads) -> None:
    from morphnet.learning.surrogate import Surrogate
    from morphnet.learning.train import train

    summary = train(
        train_config(
            [
                f"data.path={surrogate_data['train']}",
                "trainer=ddp_sim",
                "trainer.max_epochs=1",
                "trainer.limit_train_batches=2",
                "trainer.limit_val_batches=1",
                "model=mlp_small",
                "plots=false",
                f"output_dir={tmp_path}",
                "logger=none",
                *QUIET,
            ]
        )
    )
    assert summary["best_checkpoint"] and Path(summary["best_checkpoint"]).is_file()
    sur = Surrogate.load(summary["best_checkpoint"])
    assert sur.predict(np.zeros((3, 2))).classes["initial"].shape == (3,)


def test_console_main(surrogate_data, tmp_path: Path, monkeypatch, capsys, restore_threads) -> None:
    from morphnet.cli.train import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "morphnet-train",
            f"data.path={surrogate_data['train']}",
            "trainer.fast_dev_run=true",
            "model=mlp_small",
            "plots=false",
            f"hydra.run.dir={tmp_path / 'run'}",
            *QUIET,
        ],
    )
    main()
    out = capsys.readouterr().out
    assert "best checkpoint:" in out and "surrogate: " in out
    assert (tmp_path / "run" / "checkpoints" / "surrogate.pt").is_file()


def test_tensorboard_is_optional(tmp_path: Path) -> None:
    import importlib.util

    from morphnet.learning.train import build_loggers

    installed = any(importlib.util.find_spec(m) for m in ("tensorboard", "tensorboardX"))
    if installed:
        assert len(build_loggers({"tensorboard": {"name": "tb"}}, tmp_path)) == 1
    else:
        with pytest.warns(UserWarning, match="tensorboard is not installed"):
            assert build_loggers({"tensorboard": {"name": "tb"}, "csv": None}, tmp_path) == []


def test_merged_virtual_file(tmp_path: Path, restore_threads) -> None:
    """A merged (virtual) file of two shards trains like a plain one (fast_dev_run, theta regression head)."""
    from morphnet.datagen import GenerateConfig, generate, merge
    from morphnet.learning.train import train
    from tests.conftest import small_scene

    out = tmp_path / "merged.h5"
    for shard in (0, 1):
        generate(
            GenerateConfig.from_dict(
                {
                    "scene": small_scene(),
                    "solver": {"method": "direct"},
                    "n_samples": 512,
                    "seed": 4,
                    "out": str(out),
                    "progress": False,
                    "block_size": 128,
                    "chunk_size": 256,
                    "shard": shard,
                    "num_shards": 2,
                }
            ),
            echo=lambda _: None,
        )
    merge(out, echo=lambda _: None)
    summary = train(
        train_config(
            [
                f"data.path={out}",
                "trainer.fast_dev_run=true",
                "model=mlp_small",
                "plots=false",
                f"output_dir={tmp_path / 'run'}",
                *QUIET,
            ]
        )
    )
    assert summary["test"]["initial"]["n"] == round(0.1 * 512)
