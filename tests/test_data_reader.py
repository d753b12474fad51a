"""morphnet.data: validation, whole-array and batch reads, DataLoader workers (fork, spawn), merged files."""

from __future__ import annotations

import multiprocessing as mp
import pickle
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import BatchSampler, DataLoader, SequentialSampler

from morphnet.data import MorphDataset, collate, read_arrays, read_attrs
from morphnet.datagen import GenerateConfig, generate, merge
from morphnet.physics.config import load_scene_config

N = 192


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A plain file and a merged (virtual) file of the same 192 samples."""
    d = tmp_path_factory.mktemp("reader")
    scene = load_scene_config("mag3_planar")
    scene["robot"]["n_joints"] = 6
    base = {
        "scene": scene,
        "solver": {"method": "direct"},
        "n_samples": N,
        "block_size": 64,
        "seed": 1,
        "progress": False,
        "store": {"positions": True},
    }
    generate(GenerateConfig.from_dict({**base, "out": str(d / "plain.h5")}), echo=lambda *_: None)
    for k in range(2):
        generate(
            GenerateConfig.from_dict({**base, "out": str(d / "merged.h5"), "shard": k, "num_shards": 2}),
            echo=lambda *_: None,
        )
    merge(d / "merged.h5", echo=lambda *_: None)
    return d / "plain.h5", d / "merged.h5"


def test_attrs_and_items(files: tuple[Path, Path]) -> None:
    plain, _ = files
    ds = MorphDataset(plain)
    assert len(ds) == N and ds.fields == ("actuation", "labels/initial", "labels/distal", "labels/max")
    a = ds.attrs
    assert a["actuation_names"] == ["B_x", "B_z"] and a["strategies"] == ["initial", "distal", "max"]
    assert (a["scene"], a["n_samples"], a["n_joints"], a["dof"]) == ("mag3_planar", N, 6, 1)
    assert a["class_names"]["initial"]["1"] == "C" and "n_joints: 6" in a["config"]
    x = read_arrays(plain)
    item = ds[5]
    assert item["actuation"].dtype == torch.float64 and item["actuation"].shape == (2,)
    assert (
        item["labels/initial"].dtype == torch.int16 and int(item["labels/initial"]) == x["labels/initial"][5]
    )
    assert torch.equal(ds[-1]["actuation"], torch.from_numpy(x["actuation"][-1]))


@pytest.mark.parametrize("which", [0, 1], ids=["plain", "merged"])
def test_batch_reads_any_order(files: tuple[Path, Path], which: int) -> None:
    path = files[which]
    fields = ("actuation", "theta", "positions", "converged", "labels/max")
    x = read_arrays(files[0], fields)
    ds = MorphDataset(path, fields=fields)
    for idx in ([3, 1, 2, 2, 190], np.arange(0, N, 7), np.random.default_rng(0).permutation(N)[:50], []):
        batch = ds.__getitems__(list(idx))
        for k in fields:
            assert np.array_equal(batch[k].numpy(), x[k][np.asarray(idx, dtype=int)]), k
    assert np.array_equal(read_arrays(path, ["theta"], index=[9, 4])["theta"], x["theta"][[9, 4]])
    sub = MorphDataset(path, fields=("actuation",), index=np.arange(10, 40))
    assert len(sub) == 30 and torch.equal(sub[0]["actuation"], torch.from_numpy(x["actuation"][10]))
    mem = MorphDataset(path, fields=fields, in_memory=True)
    idx = [5, 0, 5, 191]
    for k, v in mem.__getitems__(idx).items():
        assert np.array_equal(v.numpy(), x[k][idx]), k
    assert mem._h5 is None and pickle.loads(pickle.dumps(mem))._arrays is None
    mask = np.zeros(N, bool)
    mask[[4, 8]] = True
    assert np.array_equal(read_arrays(path, ["actuation"], index=mask)["actuation"], x["actuation"][[4, 8]])
    with pytest.raises(IndexError):
        ds.__getitems__([N])


def _loader_labels(path: Path, context: str) -> tuple[np.ndarray, np.ndarray]:
    ds = MorphDataset(path, fields=("sample_index", "labels/max"))
    ds[0]  # a handle open in the parent before the workers start
    loader = DataLoader(
        ds,
        batch_size=32,
        shuffle=True,
        num_workers=2,
        collate_fn=collate,
        multiprocessing_context=mp.get_context(context),
        generator=torch.Generator().manual_seed(0),
    )
    idx, lab = [], []
    for batch in loader:
        assert batch["labels/max"].shape == (32,)
        idx.append(batch["sample_index"].numpy())
        lab.append(batch["labels/max"].numpy())
    return np.concatenate(idx), np.concatenate(lab)


@pytest.mark.parametrize("context", ["fork", "spawn"])
def test_dataloader_workers(files: tuple[Path, Path], context: str) -> None:
    plain, merged = files
    x = read_arrays(plain, ["labels/max"])["labels/max"]
    idx, lab = _loader_labels(merged if context == "spawn" else plain, context)
    assert sorted(idx) == list(range(N))
    assert np.array_equal(lab, x[idx])


def test_batch_sampler_without_collation(files: tuple[Path, Path]) -> None:
    ds = MorphDataset(files[0], fields=("actuation",))
    loader = DataLoader(ds, batch_size=None, sampler=BatchSampler(SequentialSampler(ds), 50, drop_last=False))
    sizes = [b["actuation"].shape[0] for b in loader]
    assert sizes == [50, 50, 50, 42]
    assert pickle.loads(pickle.dumps(ds))._h5 is None


def test_refuses_what_is_not_a_complete_dataset(files: tuple[Path, Path], tmp_path: Path) -> None:
    plain, _ = files
    text = tmp_path / "t.h5"
    text.write_text("hello")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        MorphDataset(text)
    truncated = tmp_path / "trunc.h5"
    truncated.write_bytes(plain.read_bytes()[:5000])
    with pytest.raises(ValueError, match=r"not a readable HDF5 file|missing|corrupt"):
        read_arrays(truncated)
    with pytest.raises(ValueError, match="no such file"):
        read_attrs(tmp_path / "none.h5")

    def variant(name: str, edit) -> Path:
        p = tmp_path / name
        p.write_bytes(plain.read_bytes())
        with h5py.File(p, "r+") as f:
            edit(f)
        return p

    with pytest.raises(ValueError, match="not a morphnet dataset"):
        read_attrs(variant("fmt.h5", lambda f: f.attrs.__setitem__("format", "other")))
    with pytest.raises(ValueError, match="unsupported format_version 2"):
        read_attrs(variant("ver.h5", lambda f: f.attrs.__setitem__("format_version", 2)))
    with pytest.raises(ValueError, match="missing attributes"):
        read_attrs(variant("attr.h5", lambda f: f.attrs.__delitem__("strategies")))
    with pytest.raises(ValueError, match="missing dataset 'labels/max'"):
        read_attrs(variant("ds.h5", lambda f: f.__delitem__("labels/max")))
    with pytest.raises(ValueError, match="has 192 rows, n_samples attribute says 191"):
        read_attrs(variant("rows.h5", lambda f: f.attrs.__setitem__("n_samples", 191)))
    with pytest.raises(ValueError, match="no field 'labels/sampled'"):
        MorphDataset(plain, fields=("labels/sampled",))
