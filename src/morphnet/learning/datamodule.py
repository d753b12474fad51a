"""LightningDataModule over a generated morphnet dataset (a file or a merged virtual file).

Reads through :mod:`morphnet.data` (the project's only HDF5 reader). The split into train/val/test is
drawn once from a seeded generator over the file's rows (before any filter, so it does not depend on
the filter settings); with ``test_path`` the whole of that file (drawn with another seed) is the test set
and the main file is split into train/val only. The test file must hold the training file's physics (scene,
solver, labeller: :mod:`morphnet.morphology.identity`), else it is refused naming the first differing field
(``allow_mismatch: true`` accepts it for a deliberate transfer study; the metadata and the training summary
then say so). The physics identity of the training data goes into the metadata (and so the checkpoint).
Filters (training and validation): converged (and optionally stable) samples, ``min_margin`` on the label
margins, no ambiguous labels; optional per-sample, per-strategy loss weights that grow with the margin. The
test split is only filtered for convergence (and finite labels), so that its metrics describe the data as
generated.

The normalisation statistics (actuation mean/std, field scale, regression target mean/std) and the
training domain (the range of the training actuations, :class:`morphnet.learning.domain.Domain`) are
computed on the (filtered) training split and returned in :meth:`MorphDataModule.metadata`, which the
LightningModule stores in its checkpoint.

The batches' ``u`` is the file's input fields side by side (:func:`morphnet.data.input_fields`; a generated
dataset: ``actuation``; a step dataset of ``morphnet-simulate steps.n=…``: ``actuation_before, actuation``,
the class after the motion of each step as the label), or ``input_fields`` of them; the metadata's
``actuation_names`` are then the input columns (``B_x_before, …``) and ``inputs`` records the fields and the
scene's actuation names. The test split of a step dataset also holds its baseline labels
(``baseline/<name> (B, S)``: the quasi-static and the static class, :data:`morphnet.data.format.BASELINES`),
which the test metrics compare with.

With ``inputs: points`` the network reads noisy measurements instead of the actuation: every equilibrium's
centreline (``positions``, or the kinematics of ``theta``) is measured once per file by
:meth:`morphnet.morphology.measurements.PointInputs.simulate` (seeded; the test file with the next seed) and
its resampled points are the batches' ``u``; the metadata's ``actuation_names`` are then the feature names and
``inputs`` records the measurement settings, so that a surrogate can classify a seen shape directly
(:func:`morphnet.sensing.classify_points`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
import yaml
from torch.utils.data import DataLoader, Dataset

from morphnet.data import MorphDataset, collate, input_fields, input_names, read_arrays, read_attrs
from morphnet.data.format import BASELINES
from morphnet.learning.domain import Domain
from morphnet.learning.net import field_columns
from morphnet.morphology import morse
from morphnet.morphology.identity import Recorded, compare, recorded_identity
from morphnet.morphology.measurements import PointInputs
from morphnet.physics.scene import Scene
from morphnet.util.options import from_mapping

__all__ = ["DataConfig", "MorphDataModule", "regression_field"]

MARGIN_WEIGHTING = ("none", "linear", "sqrt")
INPUTS = ("actuation", "points")


def _identity_note(what: str, identity: Recorded) -> str:
    if identity.how == "recomputed":
        extra = f" ({identity.note})" if identity.note else ""
        return (
            f"{what}: written before physics identities were recorded: its physics was recomputed from its "
            f"recorded config{extra}"
        )
    return f"{what}: records no physics identity and no scene config"


def regression_field(name: str | None, strategies: Sequence[str] = ()) -> str | None:
    """HDF5 field of a regression target name: ``theta``, ``projections_<strategy>`` or (a step dataset)
    ``settling_time``."""
    if name is None:
        return None
    if name in ("theta", "settling_time"):
        return name
    if name.startswith("projections_"):
        return f"projections/{name[len('projections_') :]}"
    raise ValueError(
        f"model.regression: unknown target {name!r} (theta, projections_<strategy>, e.g. "
        f"projections_initial, or settling_time of a step dataset)"
    )


@dataclass
class DataConfig:
    """The ``data`` config group (see ``conf/data/default.yaml`` for the meaning of every key)."""

    path: str
    test_path: str | None = None
    split: tuple[float, ...] = (0.8, 0.1, 0.1)
    split_seed: int = 0
    max_train_samples: int | None = None
    strategies: tuple[str, ...] | None = None
    batch_size: int = 1024
    eval_batch_size: int = 8192
    num_workers: int = 0
    in_memory: bool = True
    require_converged: bool = True
    require_stable: bool = False
    drop_ambiguous: bool = True
    min_margin: float = 0.0
    margin_strategies: tuple[str, ...] | None = None
    margin_weighting: str = "none"
    margin_scale: float = 0.01
    weight_floor: float = 0.1
    filter_val: bool = True
    inputs: str = "actuation"
    input_fields: tuple[str, ...] | None = None
    points: dict[str, Any] | None = None
    allow_mismatch: bool = False

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "data") -> DataConfig:
        """The section checked (:meth:`check`); an unknown key or a bad value is a ``ValueError`` naming
        ``where.<key>``."""
        if isinstance(data, Mapping) and data.get("path") is None:  # absent or null: check()'s hint
            data = {**data, "path": ""}
        cfg = from_mapping(cls, data, where)
        cfg.check(where)
        return cfg

    def check(self, where: str = "data") -> None:
        if self.path in ("", "???"):
            raise ValueError(f"{where}.path: missing value (the generated HDF5 file, e.g. data.path=mag3.h5)")
        n_parts = 2 if self.test_path else 3
        if len(self.split) not in (2, 3) or any(not (x >= 0) for x in self.split):
            raise ValueError(f"{where}.split: two or three non-negative fractions, got {list(self.split)}")
        if len(self.split) < n_parts and not self.test_path:
            raise ValueError(f"{where}.split: three fractions (train, val, test) without data.test_path")
        if sum(self.split[:n_parts]) <= 0 or self.split[0] <= 0:
            raise ValueError(f"{where}.split: the training fraction must be positive, got {list(self.split)}")
        for key in ("batch_size", "eval_batch_size"):
            if getattr(self, key) < 1:
                raise ValueError(f"{where}.{key} must be >= 1, got {getattr(self, key)}")
        if self.num_workers < 0:
            raise ValueError(f"{where}.num_workers must be >= 0, got {self.num_workers}")
        if self.max_train_samples is not None and self.max_train_samples < 1:
            raise ValueError(f"{where}.max_train_samples must be >= 1 or null, got {self.max_train_samples}")
        if self.margin_weighting not in MARGIN_WEIGHTING:
            raise ValueError(
                f"{where}.margin_weighting: one of {MARGIN_WEIGHTING}, got {self.margin_weighting!r}"
            )
        if not (self.margin_scale > 0) or not (0 <= self.weight_floor <= 1) or not (self.min_margin >= 0):
            raise ValueError(f"{where}: need margin_scale > 0, 0 <= weight_floor <= 1 and min_margin >= 0")
        if self.inputs not in INPUTS:
            raise ValueError(f"{where}.inputs: one of {INPUTS}, got {self.inputs!r}")
        if self.input_fields is not None and not self.input_fields:
            raise ValueError(f"{where}.input_fields: at least one field, or null (the dataset's inputs)")
        if self.inputs == "points":
            if self.input_fields is not None:
                raise ValueError(f"{where}.input_fields: must be null with {where}.inputs=points")
            self.point_inputs(where)
            if not self.in_memory:
                raise ValueError(f"{where}.inputs=points needs {where}.in_memory=true")

    def point_inputs(self, where: str = "data") -> PointInputs:
        """The measurement settings of ``inputs: points`` (``points`` mapping; defaults where absent)."""
        return PointInputs.from_mapping(self.points or {}, f"{where}.points")


class _Arrays(Dataset):
    """In-memory batches: ``__getitems__`` returns a dict of batched tensors (one gather per field)."""

    def __init__(self, tensors: Mapping[str, torch.Tensor]):
        self.tensors = dict(tensors)
        self.n = len(next(iter(self.tensors.values())))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.tensors.items()}

    def __getitems__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        idx = torch.as_tensor(indices, dtype=torch.long)
        return {k: v.index_select(0, idx) for k, v in self.tensors.items()}


class _FileBatches(Dataset):
    """Batches read from the HDF5 file per step (lazy per-process handles of :class:`MorphDataset`)."""

    def __init__(
        self,
        path: Path,
        rows: np.ndarray,
        strategies: Sequence[str],
        target: str | None,
        weights: np.ndarray,
        inputs: Sequence[str],
    ):
        self.strategies = list(strategies)
        self.target = target
        self.inputs = list(inputs)
        fields = [*inputs, *(f"labels/{s}" for s in strategies), *(f"margins/{s}" for s in strategies)]
        if target:
            fields.append(target)
        self.ds = MorphDataset(path, fields=fields, index=rows)
        self.weights = torch.from_numpy(weights)

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([i]).items()}

    def __getitems__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        raw = self.ds.read(np.asarray(indices, dtype=np.int64))
        out = _batch(raw, self.strategies, self.target, self.inputs)
        out["w"] = self.weights[torch.as_tensor(indices, dtype=torch.long)]
        return out


def _batch(
    raw: Mapping[str, np.ndarray], strategies: Sequence[str], target: str | None, inputs: Sequence[str]
) -> dict[str, torch.Tensor]:
    """The tensors of rows read from a file: ``u`` the input fields side by side (float32)."""
    u = np.concatenate([np.asarray(raw[f], dtype=np.float32) for f in inputs], axis=1)
    out = {
        "u": torch.from_numpy(np.ascontiguousarray(u)),
        "y": torch.from_numpy(np.stack([raw[f"labels/{s}"].astype(np.int64) for s in strategies], axis=1)),
        "m": torch.from_numpy(
            np.stack([np.nan_to_num(raw[f"margins/{s}"].astype(np.float32)) for s in strategies], 1)
        ),
    }
    if target:
        t = raw[target].astype(np.float32)
        out["target"] = torch.from_numpy(t.reshape(len(t), int(np.prod(t.shape[1:]))))
    return out


class MorphDataModule(pl.LightningDataModule):
    """Train/val/test loaders over a morphnet HDF5 dataset.

    Args:
        config: :class:`DataConfig` (or its mapping).
        regression: regression target name of the model (``theta``, ``projections_<s>``) or None.
        num_classes: optional ``{strategy: C}``; default ``max label in the data + 1`` per strategy.

    Batches are dicts: ``u (B, n_u)`` float32 raw actuation, ``y (B, S)`` labels, ``m (B, S)`` margins,
    ``w (B, S)`` loss weights, ``target (B, R)`` (with a regression target), ``S`` strategies in
    :attr:`strategies` order.
    """

    def __init__(
        self,
        config: DataConfig | Mapping[str, Any],
        regression: str | None = None,
        num_classes: Mapping[str, int] | None = None,
    ):
        super().__init__()
        self.config = config if isinstance(config, DataConfig) else DataConfig.from_mapping(config)
        self.regression = regression
        self.requested_classes = dict(num_classes) if num_classes else {}
        self._loaded = False
        self._meta: dict[str, Any] = {}
        self._identities: dict[str, Recorded] = {}
        self._splits: dict[str, dict[str, torch.Tensor]] = {}
        self._rows: dict[str, np.ndarray] = {}
        self._input_list: list[str] = ["actuation"]

    # ------------------------------------------------------------------ loading
    def _inputs(self, attrs: Mapping[str, Any], path: Path) -> list[str]:
        """The input fields the network reads: ``data.input_fields``, each an input of the file, or the
        file's own inputs (:func:`morphnet.data.input_fields`)."""
        declared = input_fields(attrs)
        if self.config.input_fields is None:
            return declared
        for f in self.config.input_fields:
            if f not in declared:
                raise ValueError(
                    f"data.input_fields: {f!r} is not an input of {path} (its inputs: {declared})"
                )
        return list(self.config.input_fields)

    @staticmethod
    def _baseline_fields(attrs: Mapping[str, Any], strategies: Sequence[str]) -> list[str]:
        """The baseline label fields (:data:`morphnet.data.format.BASELINES`) a file holds for every
        strategy (a step dataset's; none in a static one)."""
        return [
            f"{b}/{s}"
            for b in BASELINES
            if all(f"{b}/{s}" in attrs["fields"] for s in strategies)
            for s in strategies
        ]

    def _fields(self, attrs: Mapping[str, Any], strategies: Sequence[str]) -> list[str]:
        fields = [*self._input_list, "converged", "stable"]
        for s in strategies:
            fields += [f"labels/{s}", f"margins/{s}", f"ambiguous/{s}"]
        target = regression_field(self.regression)
        if target:
            if target not in attrs["fields"]:
                raise ValueError(
                    f"model.regression={self.regression!r}: the dataset has no field {target!r} "
                    f"(fields: {', '.join(attrs['fields'])})"
                )
            fields.append(target)
        return fields

    def _valid(self, a: Mapping[str, np.ndarray], strategies: Sequence[str], train: bool) -> np.ndarray:
        cfg = self.config
        ok = np.ones(len(a["converged"]), dtype=bool)
        for f in self._input_list:
            ok &= np.all(np.isfinite(a[f]), axis=1)
        for s in strategies:
            ok &= a[f"labels/{s}"] >= 0
        target = regression_field(self.regression)
        if target is not None and target in a:  # e.g. the settling time of a motion that never settled
            ok &= np.all(np.isfinite(a[target].reshape(len(ok), -1)), axis=1)
        if cfg.require_converged:
            ok &= a["converged"].astype(bool)
        if not train:
            return ok
        if cfg.require_stable:
            ok &= a["stable"].astype(bool)
        for s in cfg.margin_strategies or strategies:
            if cfg.drop_ambiguous:
                ok &= ~a[f"ambiguous/{s}"].astype(bool)
            if cfg.min_margin > 0:
                ok &= np.nan_to_num(a[f"margins/{s}"], nan=0.0) >= cfg.min_margin
        return ok

    def _weights(self, margins: np.ndarray) -> np.ndarray:
        cfg = self.config
        if cfg.margin_weighting == "none":
            return np.ones_like(margins, dtype=np.float32)
        x = np.clip(np.nan_to_num(margins, nan=0.0) / cfg.margin_scale, 0.0, 1.0)
        if cfg.margin_weighting == "sqrt":
            x = np.sqrt(x)
        return np.maximum(x, cfg.weight_floor).astype(np.float32)

    def load(self) -> None:
        """Read, split, filter and compute the normalisation (idempotent; called by :meth:`metadata`)."""
        if self._loaded:
            return
        cfg = self.config
        path = Path(cfg.path)
        attrs = read_attrs(path)
        identity = recorded_identity(attrs)
        data_strategies = list(attrs["strategies"])
        strategies = list(cfg.strategies) if cfg.strategies else data_strategies
        missing = [s for s in strategies if s not in data_strategies]
        if missing:
            raise ValueError(f"data.strategies: {missing[0]!r} is not labelled in {path} ({data_strategies})")
        for s in cfg.margin_strategies or ():
            if s not in strategies:
                raise ValueError(
                    f"data.margin_strategies: {s!r} is not one of the trained strategies {strategies}"
                )
        self._input_list = ["actuation"] if cfg.inputs == "points" else self._inputs(attrs, path)
        fields = self._fields(attrs, strategies)
        if cfg.inputs == "points":
            fields.append("positions" if "positions" in attrs["fields"] else "theta")
        target = regression_field(self.regression)
        stream = target is not None and not cfg.in_memory
        arrays = read_arrays(path, [f for f in fields if not (stream and f == target)])
        n = int(attrs["n_samples"])
        gen = torch.Generator().manual_seed(int(cfg.split_seed))
        perm = torch.randperm(n, generator=gen).numpy()
        fracs = np.asarray(cfg.split[: 2 if cfg.test_path else 3], dtype=float)
        fracs = fracs / fracs.sum()
        cuts = np.round(np.cumsum(fracs) * n).astype(int)
        parts = {"train": perm[: cuts[0]], "val": perm[cuts[0] : cuts[1]]}
        test_attrs: dict[str, Any] | None = None
        notes = [] if identity.how == "recorded" else [_identity_note(f"data.path {path}", identity)]
        test_identity = identity
        if cfg.test_path:
            test_attrs = read_attrs(cfg.test_path)
            test_identity = recorded_identity(test_attrs)
            note = self._check_physics(identity, test_identity)
            notes += [] if note is None else [note]
            self._check_compatible(attrs, test_attrs, strategies, names_only=identity.identity is None)
            test_fields = [*fields, *self._baseline_fields(test_attrs, strategies)]
            test_arrays = read_arrays(cfg.test_path, test_fields)  # the test split is always in memory
        else:
            parts["test"] = perm[cuts[1] :]
            baselines = self._baseline_fields(attrs, strategies)
            test_arrays = {**arrays, **read_arrays(path, baselines)} if baselines else arrays
        names = input_names([str(x) for x in attrs["actuation_names"]], self._input_list)
        if cfg.inputs == "points":
            names = self._measure(arrays, attrs, 0)
            if cfg.test_path:
                self._measure(test_arrays, attrs, 1)  # another draw of the noise
        ok_train = self._valid(arrays, strategies, train=True)
        ok_eval = self._valid(arrays, strategies, train=cfg.filter_val)
        ok_test = self._valid(test_arrays, strategies, train=False)
        rows = {
            "train": np.sort(parts["train"][ok_train[parts["train"]]]),
            "val": np.sort(parts["val"][ok_eval[parts["val"]]]),
            "test": np.flatnonzero(ok_test)
            if cfg.test_path
            else np.sort(parts["test"][ok_test[parts["test"]]]),
        }
        if cfg.max_train_samples is not None and rows["train"].size > cfg.max_train_samples:
            pick = np.random.default_rng(int(cfg.split_seed)).permutation(rows["train"].size)
            rows["train"] = np.sort(rows["train"][pick[: cfg.max_train_samples]])
        if rows["train"].size == 0:
            raise ValueError(
                f"{path}: no training sample left after the filters (require_converged="
                f"{cfg.require_converged}, min_margin={cfg.min_margin}, drop_ambiguous={cfg.drop_ambiguous})"
            )

        def take(
            src: Mapping[str, np.ndarray], r: np.ndarray, extra: np.ndarray | None = None
        ) -> dict[str, torch.Tensor]:
            sel = {k: v[r] for k, v in src.items()}
            if extra is not None:
                sel[target] = extra  # type: ignore[index]
            out = _batch(sel, strategies, target if target in sel else None, self._input_list)
            out["w"] = torch.from_numpy(
                self._weights(np.stack([sel[f"margins/{s}"] for s in strategies], axis=1))
            )
            for b in BASELINES:  # the test split of a step dataset: its labels without the dynamics
                if f"{b}/{strategies[0]}" in sel:
                    out[f"baseline/{b}"] = torch.from_numpy(
                        np.stack([sel[f"{b}/{s}"].astype(np.int64) for s in strategies], axis=1)
                    )
            return out

        test_target = None
        if stream and target and not cfg.test_path:  # the test split always lives in memory
            test_target = read_arrays(path, [target], index=rows["test"])[target]
        self._splits = {
            "train": take(arrays, rows["train"]),
            "val": take(arrays, rows["val"]),
            "test": take(test_arrays, rows["test"], test_target),
        }
        self._rows = rows
        # classes and names
        n_classes: dict[str, int] = {}
        for i, s in enumerate(strategies):
            seen = (
                max(
                    int(self._splits[k]["y"][:, i].max()) if len(self._splits[k]["y"]) else 0
                    for k in self._splits
                )
                + 1
            )
            want = self.requested_classes.get(s)
            if want is not None and int(want) < seen:
                raise ValueError(
                    f"model.num_classes.{s}={want} but the data holds class {seen - 1} "
                    f"({morse.class_name(seen - 1, s)})"
                )
            n_classes[s] = max(int(want) if want is not None else seen, 2)
        unknown = sorted(set(self.requested_classes) - set(strategies))
        if unknown:
            raise ValueError(f"model.num_classes.{unknown[0]}: not a trained strategy ({strategies})")
        table = attrs.get("class_names") or {}
        class_names = {
            s: [str((table.get(s) or {}).get(str(c), morse.class_name(c, s))) for c in range(n_classes[s])]
            for s in strategies
        }
        # normalisation (training split)
        u = self._splits["train"]["u"].double()
        mean = u.mean(0)
        std = u.std(0, unbiased=False) if len(u) > 1 else torch.ones_like(mean)
        field_idx = field_columns(names)
        field_scale = float(torch.linalg.vector_norm(u[:, field_idx], dim=1).max()) if field_idx else 1.0
        norm: dict[str, Any] = {"mean": mean.tolist(), "std": std.tolist(), "field_scale": field_scale}
        reg_shape: list[int] = []
        if target:
            if stream:  # statistics from (at most) 200 000 training rows read from the file
                sub = rows["train"][
                    np.linspace(0, rows["train"].size - 1, min(rows["train"].size, 200_000)).astype(int)
                ]
                t_np = read_arrays(path, [target], index=np.unique(sub))[target]
                t = torch.from_numpy(t_np.reshape(len(t_np), -1)).double()
            else:
                t = self._splits["train"]["target"].double()
            norm["regression_mean"] = t.mean(0).tolist()
            norm["regression_std"] = t.std(0, unbiased=False).tolist()
            shape = t_np.shape[1:] if stream else arrays[target].shape[1:]
            reg_shape = [int(x) for x in shape] or [1]  # a scalar target: one output
        config = yaml.safe_load(attrs.get("config") or "{}") or {}
        scene_cfg = config.get("scene") if isinstance(config, dict) else None
        if isinstance(scene_cfg, str):
            from morphnet.physics.config import load_scene_config

            scene_cfg = load_scene_config(scene_cfg)
        train_y = self._splits["train"]["y"]
        self._identities = {"train": identity, "test": test_identity}
        self._meta = {
            "scene": str(attrs["scene"]),
            "scene_config": scene_cfg,
            "identity": identity.identity,
            "scene_hash": identity.scene_hash,
            "physics_hash": identity.physics_hash,
            "solver": config.get("solver") or {},
            "labeller": config.get("labeller") or {},
            "dtype": config.get("dtype", "float64"),
            "actuation_names": names,
            "inputs": {
                "kind": "actuation",
                "fields": list(self._input_list),
                "scene_actuation": list(attrs["actuation_names"]),
            }
            if cfg.inputs == "actuation"
            else {
                "kind": "points",
                **dataclasses.asdict(cfg.point_inputs()),
                "scene_actuation": list(attrs["actuation_names"]),
            },
            "n_joints": int(attrs["n_joints"]),
            "dof": int(attrs["dof"]),
            "strategies": strategies,
            "num_classes": n_classes,
            "class_names": class_names,
            "normalisation": norm,
            "domain": Domain.from_actuations(u, field_idx).to_json(),
            "regression": self.regression,
            "regression_shape": reg_shape,
            "data": {
                "kind": str(attrs.get("kind", "static")),
                "path": str(path),
                "test_path": None if cfg.test_path is None else str(cfg.test_path),
                "seed": int(attrs["seed"]),
                "test_seed": None if test_attrs is None else int(test_attrs["seed"]),
                "identity": identity.how,
                "test_physics_hash": test_identity.physics_hash,
                "allow_mismatch": cfg.allow_mismatch,
                "identity_notes": notes,
                "n_file": n,
                "n_train": int(rows["train"].size),
                "n_val": int(rows["val"].size),
                "n_test": int(rows["test"].size),
                "split": list(cfg.split),
                "split_seed": int(cfg.split_seed),
                "require_converged": cfg.require_converged,
                "require_stable": cfg.require_stable,
                "drop_ambiguous": cfg.drop_ambiguous,
                "min_margin": cfg.min_margin,
                "margin_weighting": cfg.margin_weighting,
                "train_class_counts": {
                    s: torch.bincount(train_y[:, i], minlength=n_classes[s]).tolist()
                    for i, s in enumerate(strategies)
                },
            },
        }
        self._loaded = True

    def _measure(
        self, arrays: dict[str, np.ndarray], attrs: Mapping[str, Any], seed_offset: int
    ) -> list[str]:
        """Replaces ``arrays["actuation"]`` by the features of simulated measurements of every sample's
        centreline (in place; non-finite where the state is); returns the feature names."""
        from morphnet.physics.config import load_scene_config

        config = yaml.safe_load(attrs.get("config") or "{}") or {}
        scene_cfg = config.get("scene") if isinstance(config, dict) else None
        if not scene_cfg:
            raise ValueError(f"data.inputs=points: {self.config.path} does not record its scene")
        scene = Scene.from_config(load_scene_config(scene_cfg) if isinstance(scene_cfg, str) else scene_cfg)
        if "positions" in arrays:
            positions = torch.as_tensor(arrays["positions"], dtype=torch.float64)
        else:
            theta = torch.as_tensor(arrays["theta"], dtype=torch.float64)
            positions = torch.cat(
                [scene.pose(theta[i : i + 16384]).points * scene.length for i in range(0, len(theta), 16384)]
            )
        settings = self.config.point_inputs()
        arrays["actuation"] = settings.simulate(positions, scene.length, scene.planar, seed_offset).numpy()
        return settings.names(scene.planar)

    def _check_physics(self, train: Recorded, test: Recorded) -> str | None:
        """The test file holds the training file's physics (scene, solver, labeller); a note or None."""
        where = f"data.test_path {self.config.test_path}"
        if train.identity is None:
            return (
                f"{where}: data.path {self.config.path} records no physics identity, the test file's physics "
                "was not compared"
            )
        return compare(
            test,
            train.identity,
            part="physics",
            what=where,
            recorded_as="in data.test_path",
            here_as="in data.path",
            allow_mismatch=self.config.allow_mismatch,
        )

    @staticmethod
    def _check_compatible(
        a: Mapping[str, Any], b: Mapping[str, Any], strategies: Sequence[str], names_only: bool = True
    ) -> None:
        """Layout checks of a test file; ``names_only``: the scene names must agree too (when the physics
        could not be compared)."""
        if list(a["actuation_names"]) != list(b["actuation_names"]):
            raise ValueError(
                f"data.test_path: actuation names {b['actuation_names']} differ from the training "
                f"file's {a['actuation_names']}"
            )
        if input_fields(a) != input_fields(b):
            raise ValueError(
                f"data.test_path: inputs {input_fields(b)} differ from the training file's {input_fields(a)}"
            )
        for key in ("scene", "n_joints", "dof") if names_only else ("n_joints", "dof"):
            if a[key] != b[key]:
                raise ValueError(
                    f"data.test_path: {key} {b[key]!r} differs from the training file's {a[key]!r}"
                )
        missing = [s for s in strategies if s not in b["strategies"]]
        if missing:
            raise ValueError(f"data.test_path: strategy {missing[0]!r} is not labelled in the test file")
        if a["seed"] == b["seed"]:
            import warnings

            warnings.warn(
                f"data.test_path was generated with the same seed ({a['seed']}) as the training file: "
                "the test samples may repeat training samples",
                stacklevel=3,
            )

    # ------------------------------------------------------------------ public
    def metadata(self) -> dict[str, Any]:
        """Plain JSON-able description of the data (scene, layout, classes, normalisation, split sizes)."""
        self.load()
        return dict(self._meta)

    @property
    def strategies(self) -> list[str]:
        return list(self.metadata()["strategies"])

    def identity(self, name: str = "train") -> Recorded:
        """The physics identity of the file of a split (``train``/``val``: ``path``; ``test``: ``test_path``
        when given)."""
        self.load()
        return self._identities["test" if name == "test" else "train"]

    def split(self, name: str) -> dict[str, torch.Tensor]:
        """The tensors of a split (``train``, ``val``, ``test``)."""
        self.load()
        return self._splits[name]

    def setup(self, stage: str | None = None) -> None:
        self.load()

    def _dataset(self, name: str) -> Dataset:
        if self.config.in_memory or (name == "test" and self.config.test_path):
            return _Arrays(self._splits[name])
        return _FileBatches(
            Path(self.config.path),
            self._rows[name],
            self.strategies,
            regression_field(self.regression),
            self._splits[name]["w"].numpy(),
            self._input_list,
        )

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        self.load()
        cfg = self.config
        workers = cfg.num_workers
        return DataLoader(
            self._dataset(name),
            batch_size=cfg.batch_size if name == "train" else cfg.eval_batch_size,
            shuffle=shuffle,
            num_workers=workers,
            persistent_workers=workers > 0,
            collate_fn=collate,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def __repr__(self) -> str:
        if not self._loaded:
            return f"MorphDataModule({self.config.path!r}, not loaded)"
        d = self._meta["data"]
        return f"MorphDataModule({d['path']!r}, train={d['n_train']}, val={d['n_val']}, test={d['n_test']})"
