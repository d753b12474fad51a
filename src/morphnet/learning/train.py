"""The training job: a plain function of the composed ``train`` config (``conf/train.yaml``) that builds the
data module, the network and the Lightning trainer, trains, evaluates on the test split, calibrates and
exports ``surrogate.pt`` (the ``morphnet-train`` console script calls it; tests call it with ``compose``).

Next to the best checkpoint (``<output_dir>/checkpoints/``) go ``surrogate.pt`` (the weights_only-loadable
export for :class:`morphnet.Surrogate`), ``summary.json``, ``test_metrics.json`` (strict JSON) and the metric
plots, each published atomically (:mod:`morphnet.util.files`). The run holds a lock in ``output_dir``
(``.lock``: a second run into it is refused) and refuses an ``output_dir`` that holds another run's
artefacts unless ``overwrite=true``; splits too small to choose a checkpoint, test or calibrate on are
refused before training.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import secrets
import sys
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from morphnet.util.files import OutputExistsError, locked_dir, write_json
from morphnet.util.progress import is_terminal
from morphnet.util.slurm import allocated_cpus

log = logging.getLogger(__name__)

_TOP_KEYS = {
    "seed",
    "output_dir",
    "overwrite",
    "threads",
    "evaluate",
    "plots",
    "calibrate",
    "data",
    "model",
    "trainer",
    "callbacks",
    "logger",
    "experiment",
    "hydra",
}
_MODEL_ARCH = ("hidden", "depth", "activation", "dropout", "residual", "layer_norm", "features", "harmonics")
_MODEL_KEYS = {*_MODEL_ARCH, "num_classes", "regression", "optim"}
_TRAINER_RESERVED = {"callbacks", "logger", "default_root_dir", "enable_checkpointing"}


def _plain(cfg: Any) -> Any:
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg


def _output_dir(cfg: Mapping[str, Any]) -> Path:
    if cfg.get("output_dir"):
        return Path(cfg["output_dir"])
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path("outputs") / "train" / f"{time.strftime('%Y-%m-%d_%H-%M-%S')}-{secrets.token_hex(3)}"


ARTEFACTS = ("surrogate.pt", "summary.json", "test_metrics.json")
"""The files a run exports next to its best checkpoint."""


def _check_artefacts(ckpt_dirs: list[Path], out_dir: Path, overwrite: bool) -> None:
    """Refuse an ``output_dir`` whose checkpoint folder holds another run's artefacts (without overwrite)."""
    if overwrite:
        return
    found: list[str] = []
    for d in dict.fromkeys(ckpt_dirs):
        if d.is_dir():
            found += [str(p) for p in sorted(d.iterdir()) if p.name in ARTEFACTS or p.suffix == ".ckpt"]
    if found:
        shown = ", ".join(found[:3]) + (f", … {len(found) - 3} more" if len(found) > 3 else "")
        raise OutputExistsError(
            f"output_dir: {out_dir} holds another run's artefacts ({shown}); refusing to overwrite them "
            "(pass overwrite=true to replace them, or choose another output_dir)"
        )


def _monitors_val(callbacks: Mapping[str, Any] | None) -> bool:
    """Whether a configured checkpoint or early-stopping callback watches a validation metric."""
    for name in ("model_checkpoint", "early_stopping"):
        kwargs = (callbacks or {}).get(name)
        if isinstance(kwargs, Mapping) and str(kwargs.get("monitor") or "").startswith("val"):
            return True
    return False


def check_splits(data: Mapping[str, Any], needs_val: bool, needs_test: bool) -> None:
    """Refuse, before training, a validation split the checkpoint choice needs or a test split the
    evaluation and the calibration need that is empty (``data``: the data module's ``metadata()["data"]``)."""
    counts = (
        f"{data['n_train']} train / {data['n_val']} validation / {data['n_test']} test samples after the "
        f"split {list(data['split'])} and the filters"
    )
    source = f"data.path {data['path']} ({data['n_file']} sample{'s' if data['n_file'] != 1 else ''})"
    if needs_val and not data["n_val"]:
        raise ValueError(
            f"{source} leaves {counts}: the validation split, on which the checkpoint is chosen, is empty; "
            "give more samples or a larger validation fraction in data.split"
        )
    if needs_test and not data["n_test"]:
        if data.get("test_path"):
            raise ValueError(
                f"data.test_path: {data['test_path']} has no usable test sample (0 after dropping "
                "unconverged samples and non-finite labels); the test metrics and the calibration need "
                "them: give another test file, or evaluate=false calibrate=false"
            )
        raise ValueError(
            f"{source} leaves {counts}: the test split, which the test metrics and the calibration "
            "need, is empty; give more samples, data.test_path=FILE, or evaluate=false calibrate=false"
        )


def _check_keys(where: str, data: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})")


def trainer_kwargs(trainer_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """``pytorch_lightning.Trainer`` keyword arguments from the ``trainer`` group (checked against the
    Trainer's signature, so that a typo names the bad key)."""
    import pytorch_lightning as pl

    allowed = set(inspect.signature(pl.Trainer.__init__).parameters) - {"self"} - _TRAINER_RESERVED
    _check_keys("trainer", trainer_cfg, allowed)
    return dict(trainer_cfg)


def build_callbacks(
    cfg: Mapping[str, Any] | None, ckpt_dir: Path, has_logger: bool, progress: bool
) -> list[Any]:
    """Callbacks from the ``callbacks`` group: named entries, each a mapping of keyword arguments or null.

    With ``progress`` and stdout not a terminal, :class:`morphnet.learning.progress.PlainProgressBar`
    (a few plain lines) replaces the tqdm ``progress_bar``.
    """
    from pytorch_lightning.callbacks import (
        EarlyStopping,
        LearningRateMonitor,
        ModelCheckpoint,
        TQDMProgressBar,
    )

    table: dict[str, Any] = {
        "model_checkpoint": ModelCheckpoint,
        "early_stopping": EarlyStopping,
        "lr_monitor": LearningRateMonitor,
        "progress_bar": TQDMProgressBar,
    }
    cfg = dict(cfg or {})
    _check_keys("callbacks", cfg, set(table))
    out = []
    for name, kwargs in cfg.items():
        if kwargs is None:
            continue
        if name == "lr_monitor" and not has_logger:
            continue
        if name == "progress_bar" and not (progress and is_terminal(sys.stdout)):
            continue
        kwargs = dict(kwargs)
        if name == "model_checkpoint":
            kwargs.setdefault("dirpath", str(ckpt_dir))
        try:
            out.append(table[name](**kwargs))
        except TypeError as exc:
            raise ValueError(f"callbacks.{name}: {exc}") from None
    if progress and not is_terminal(sys.stdout):
        from morphnet.learning.progress import PlainProgressBar

        out.append(PlainProgressBar())
    return out


def build_loggers(cfg: Mapping[str, Any] | None, out_dir: Path) -> list[Any]:
    """Loggers from the ``logger`` group (``csv``, ``tensorboard``); TensorBoard is skipped with a warning
    when neither ``tensorboard`` nor ``tensorboardX`` is installed."""
    import importlib.util

    from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

    cfg = dict(cfg or {})
    _check_keys("logger", cfg, {"csv", "tensorboard"})
    out: list[Any] = []
    for name, kwargs in cfg.items():
        if kwargs is None:
            continue
        kwargs = {"save_dir": str(out_dir), **dict(kwargs)}
        if name == "tensorboard":
            if not any(importlib.util.find_spec(m) for m in ("tensorboard", "tensorboardX")):
                warnings.warn(
                    "logger.tensorboard: tensorboard is not installed; the logger is skipped "
                    "(pip install tensorboard)",
                    stacklevel=2,
                )
                continue
            out.append(TensorBoardLogger(**kwargs))
        else:
            out.append(CSVLogger(**kwargs))
    return out


def evaluate(surrogate: Any, split: Mapping[str, Any], out_dir: Path, plots: bool = True) -> dict[str, Any]:
    """Test metrics of ``surrogate`` on a data-module split (``u``, ``y``, ``m``; a step dataset's also
    ``baseline/<name>``: per strategy ``baselines.<name>``, see
    :func:`~morphnet.learning.metrics.baseline_report`); writes ``test_metrics.json`` and the plots into
    ``out_dir``."""
    from morphnet.learning.metrics import baseline_report, classification_report

    u = split["u"]
    start = time.perf_counter()
    pred = surrogate.predict(u)
    elapsed = time.perf_counter() - start
    reports: dict[str, Any] = {}
    for i, s in enumerate(surrogate.strategies):
        reports[s] = classification_report(
            pred.probabilities[s].cpu().numpy(),
            split["y"][:, i].numpy(),
            class_names=surrogate.class_names[s],
            margins=split["m"][:, i].numpy(),
        )
        baselines = {k.split("/", 1)[1]: v for k, v in split.items() if k.startswith("baseline/")}
        if baselines:
            predicted, labels = pred.classes[s].cpu().numpy(), split["y"][:, i].numpy()
            reports[s]["baselines"] = {
                name: baseline_report(predicted, labels, b[:, i].numpy()) for name, b in baselines.items()
            }
    result: dict[str, Any] = {
        "strategies": reports,
        "n": len(u),
        "predict_samples_per_s": len(u) / max(elapsed, 1e-9),
    }
    if pred.regression is not None and "target" in split:
        target = split["target"].to(pred.regression.device).reshape(pred.regression.shape)
        err = (pred.regression - target).reshape(len(u), -1)
        result["regression"] = {
            "name": pred.regression_name,
            "rmse": float(err.pow(2).mean().sqrt()),
            "mae": float(err.abs().mean()),
            "rmse_per_output": err.pow(2).mean(0).sqrt().tolist(),
        }
    write_json(out_dir / "test_metrics.json", result, overwrite=True)
    if plots and len(u):
        from morphnet.viz.learning import plot_report

        result["plots"] = [str(p) for p in plot_report(reports, out_dir)]
    return result


def _calibrate(surrogate: Any, dm: Any, data: Mapping[str, Any]) -> dict[str, Any] | None:
    """Split-conformal calibration of ``surrogate`` on the test split (held out from fitting and from the
    checkpoint choice); None when there is no test split."""
    test = dm.split("test")
    if not len(test["u"]):
        print("calibration: no test split, the surrogate stays uncalibrated", flush=True)
        return None
    labels = {s: test["y"][:, i].numpy() for i, s in enumerate(surrogate.strategies)}
    source = f"test split of {data.get('test_path') or data.get('path')}"
    cal = surrogate.calibrate(
        test["u"],
        labels,
        source=source,
        identity=dm.identity("test"),
        allow_mismatch=bool(data.get("allow_mismatch")),
    )
    rates = {d: cal.summary(d) for d in (1e-4, 1e-3)}
    print(
        f"calibration: {len(cal)} held-out samples ({source}); fallback on them at error_rate "
        + ", ".join(f"{d:g}: {r['fallback_rate']:.3%}" for d, r in rates.items()),
        flush=True,
    )
    fallback = {f"fallback_rate_{d:g}": r["fallback_rate"] for d, r in rates.items()}
    identity = {"physics_hash": cal.physics_hash, "mismatch": cal.mismatch}
    return {"n": len(cal), "source": source, **fallback, **identity}


def _drop_advert(record: logging.LogRecord) -> bool:
    return "litlogger" not in record.getMessage()


def _quiet_lightning() -> None:
    """Drop Lightning's advertisement line and its warning about short epochs (metrics are logged per
    epoch here); device and strategy messages stay."""
    rank_zero = logging.getLogger("pytorch_lightning.utilities.rank_zero")
    if _drop_advert not in rank_zero.filters:
        rank_zero.addFilter(_drop_advert)
    warnings.filterwarnings("ignore", message=r".*smaller than the logging interval", category=UserWarning)


def train(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    """Train on ``cfg.data.path``; returns a summary (``best_checkpoint``, ``surrogate``, ``test``).

    Runs on every rank under multi-process DDP; only rank 0 holds the lock of ``output_dir``, evaluates and
    exports.

    Raises:
        OutputExistsError: ``output_dir`` holds another run's artefacts (without ``overwrite``).
        OutputBusyError: another run is writing ``output_dir``.
        ValueError: a bad config, or a split too small (:func:`check_splits`).
    """
    import pytorch_lightning as pl
    import torch

    if isinstance(cfg, DictConfig):
        missing = sorted(OmegaConf.missing_keys(cfg))
        if missing:
            raise ValueError(f"missing value for {', '.join(missing)} (e.g. data.path=FILE.h5)")
    c: dict[str, Any] = _plain(cfg)
    _check_keys("config", c, _TOP_KEYS)
    model_cfg = dict(c["model"])
    _check_keys("model", model_cfg, _MODEL_KEYS)
    threads = c.get("threads") or allocated_cpus()  # under Slurm: the CPUs of each task
    if threads:
        torch.set_num_threads(int(threads))
    overwrite = c.get("overwrite", False)
    if not isinstance(overwrite, bool):
        raise ValueError(f"overwrite: expected true/false, got {overwrite!r}")
    pl.seed_everything(int(c["seed"]), workers=True, verbose=False)
    out_dir = _output_dir(c)
    ckpt_dir = out_dir / "checkpoints"
    from pytorch_lightning.utilities.rank_zero import rank_zero_only

    with contextlib.ExitStack() as stack:
        if int(getattr(rank_zero_only, "rank", 0)) == 0:  # other DDP ranks run inside rank 0's run
            stack.enter_context(locked_dir(out_dir, what="output_dir"))
            mc = (c.get("callbacks") or {}).get("model_checkpoint") or {}
            dirs = [ckpt_dir, *([Path(str(mc["dirpath"]))] if mc.get("dirpath") else [])]
            _check_artefacts(dirs, out_dir, overwrite)
        return _train(c, model_cfg, out_dir, ckpt_dir)


def _train(c: dict[str, Any], model_cfg: dict[str, Any], out_dir: Path, ckpt_dir: Path) -> dict[str, Any]:
    import pytorch_lightning as pl

    from morphnet.learning.datamodule import DataConfig, MorphDataModule
    from morphnet.learning.module import MorphModule
    from morphnet.learning.net import make_spec
    from morphnet.learning.surrogate import Surrogate

    dm = MorphDataModule(
        DataConfig.from_mapping(c["data"]),
        regression=model_cfg.get("regression"),
        num_classes=model_cfg.get("num_classes"),
    )
    meta = dm.metadata()
    meta["spec"] = make_spec(
        actuation_names=meta["actuation_names"],
        strategies=meta["strategies"],
        num_classes=meta["num_classes"],
        regression=meta["regression"],
        regression_shape=meta["regression_shape"],
        **{k: model_cfg[k] for k in _MODEL_ARCH if k in model_cfg},
    )
    meta["seed"] = int(c["seed"])
    fast = bool(dict(c["trainer"]).get("fast_dev_run"))  # no checkpoint is chosen in a fast dev run
    check_splits(
        meta["data"],
        needs_val=_monitors_val(c.get("callbacks")) and not fast,
        needs_test=bool(c.get("evaluate", True) or c.get("calibrate", True)),
    )
    module = MorphModule(meta, model_cfg.get("optim"))

    tkw = trainer_kwargs(c["trainer"])
    loggers = build_loggers(c.get("logger"), out_dir)
    progress = bool(tkw.get("enable_progress_bar", True))
    callbacks = build_callbacks(c.get("callbacks"), ckpt_dir, bool(loggers), progress)
    ckpt_cb = next((cb for cb in callbacks if isinstance(cb, pl.callbacks.ModelCheckpoint)), None)
    _quiet_lightning()
    trainer = pl.Trainer(
        **tkw,
        callbacks=callbacks,
        logger=loggers or False,
        enable_checkpointing=ckpt_cb is not None,
        default_root_dir=str(out_dir),
    )
    d = meta["data"]
    if trainer.is_global_zero:
        print(
            f"training on {d['path']}: {d['n_train']} train / {d['n_val']} val / {d['n_test']} test samples, "
            f"strategies {meta['strategies']}, classes {meta['num_classes']}, "
            f"{module.net.n_parameters()} parameters",
            flush=True,
        )
        for note in d.get("identity_notes") or ():
            print(f"warning: {note}", flush=True)
    start = time.perf_counter()
    trainer.fit(module, datamodule=dm)
    fit_time = time.perf_counter() - start
    if not trainer.is_global_zero:
        return {}

    best = ckpt_cb.best_model_path if ckpt_cb is not None else ""
    summary: dict[str, Any] = {
        "output_dir": str(out_dir),
        "best_checkpoint": best or None,
        "fit_seconds": fit_time,
        "epochs": trainer.current_epoch,
        "n_parameters": module.net.n_parameters(),
        "physics_hash": meta.get("physics_hash"),
        "identity_notes": list(d.get("identity_notes") or ()),
    }
    if best and ckpt_cb is not None:
        surrogate = Surrogate.load(best)
        score = ckpt_cb.best_model_score
        summary["best_score"] = None if score is None else float(score)
    else:
        surrogate = Surrogate(module.net.cpu(), meta)
    export_dir = Path(best).parent if best else ckpt_dir
    if c.get("calibrate", True):
        summary["calibration"] = _calibrate(surrogate, dm, meta["data"])
    surrogate_path = surrogate.save(export_dir / "surrogate.pt", {"fit_seconds": fit_time})
    summary["surrogate"] = str(surrogate_path)
    if c.get("evaluate", True):
        result = evaluate(surrogate, dm.split("test"), export_dir, plots=bool(c.get("plots", True)))
        summary["test"] = {
            s: {k: r[k] for k in ("accuracy", "majority_accuracy", "ece", "n", "baselines") if k in r}
            for s, r in result["strategies"].items()
        }
        if "regression" in result:
            summary["test"]["regression"] = {k: result["regression"][k] for k in ("name", "rmse", "mae")}
        lines = [f"{'strategy':>10} {'accuracy':>9} {'majority':>9} {'ECE':>7} {'n':>8}"]
        for s, r in summary["test"].items():
            if s != "regression":
                lines.append(
                    f"{s:>10} {r['accuracy']:9.4%} {r['majority_accuracy']:9.4%} {r['ece']:7.4f} {r['n']:8d}"
                )
        for s, r in summary["test"].items():
            for name, b in (r.get("baselines") or {}).items() if s != "regression" else ():
                where = b["accuracy_where_differs"]
                lines.append(
                    f"{s:>10} baseline {name}: accuracy {b['accuracy']:.4%}; the class differs from it in "
                    f"{b['differs']:.2%} ({b['n_differs']}), surrogate accuracy there "
                    + ("-" if where is None else f"{where:.2%}")
                )
        print("test split:\n" + "\n".join(lines), flush=True)
    write_json(export_dir / "summary.json", summary, overwrite=True)
    print(
        f"best checkpoint: {best or '(none saved; see surrogate)'}\nsurrogate: {surrogate_path}", flush=True
    )
    return summary
