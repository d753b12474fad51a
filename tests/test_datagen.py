"""morphnet.datagen: layout, determinism, samplers, resume, refusal, merge, config errors."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch
import yaml

from morphnet.data import read_arrays, read_attrs
from morphnet.datagen import (
    RNG_BLOCK,
    DatasetExistsError,
    GenerateConfig,
    MergeError,
    generate,
    make_sampler,
    merge,
    shard_path,
    work_dir,
)
from morphnet.datagen.config import FieldSampler, LHSSampler, SobolSampler, UniformSampler
from morphnet.morphology import morse
from morphnet.physics.scene import Scene
from tests.conftest import N_JOINTS, small_scene


def make_cfg(out: Path, **over: Any) -> GenerateConfig:
    data: dict[str, Any] = {
        "scene": small_scene(),
        "solver": {"method": "direct"},
        "n_samples": 256,
        "seed": 7,
        "out": str(out),
        "chunk_size": 64,
        "block_size": 64,
        "progress": False,
    }
    for key, value in over.items():
        node = data
        *head, last = key.split(".")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = value
    return GenerateConfig.from_dict(data)


def quiet(*_: Any) -> None:
    pass


def run(out: Path, **over: Any) -> dict[str, Any]:
    return generate(make_cfg(out, **over), echo=quiet)


def assert_same_arrays(a: Path, b: Path) -> None:
    x, y = read_arrays(a), read_arrays(b)
    assert list(x) == list(y)
    for k in x:
        assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape, k
        assert np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f"), k


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted run (256 samples, 4 blocks) shared by the comparisons below."""
    out = tmp_path_factory.mktemp("ref") / "ref.h5"
    run(out)
    return out


# ------------------------------------------------------------------------------------------ layout
def test_layout_and_attributes(reference: Path) -> None:
    a = read_attrs(reference)
    assert a["format"] == "morphnet-dataset" and a["format_version"] == 1
    assert a["strategies"] == ["initial", "distal", "max"]
    assert a["actuation_names"] == ["B_x", "B_z"]
    assert a["class_names"]["initial"]["0"] == "J" and a["class_names"]["initial"]["2"] == "S"
    assert (a["scene"], a["seed"], a["n_samples"], a["sample_offset"]) == ("mag3_planar", 7, 256, 0)
    assert (a["shard"], a["num_shards"], a["n_joints"], a["dof"], a["excluded_unconverged"]) == (
        0,
        1,
        8,
        1,
        0,
    )
    import morphnet

    assert a["package_version"] == morphnet.__version__
    cfg = yaml.safe_load(a["config"])
    assert cfg["scene"]["robot"]["n_joints"] == 8 and cfg["labeller"]["strategies"] == [
        "initial",
        "distal",
        "max",
    ]
    n, k = 256, N_JOINTS + 1
    expected = {
        "actuation": (np.float64, (n, 2)),
        "theta": (np.float32, (n, 8, 1)),
        "directions/max": (np.float32, (n, 3)),
        "projections/initial": (np.float32, (n, k)),
        "converged": (np.bool_, (n,)),
        "stable": (np.bool_, (n,)),
        "status": (np.uint8, (n,)),
        "min_eigenvalue": (np.float32, (n,)),
        "residual": (np.float32, (n,)),
        "iterations": (np.int32, (n,)),
        **{f"labels/{s}": (np.int16, (n,)) for s in a["strategies"]},
        **{f"margins/{s}": (np.float32, (n,)) for s in a["strategies"]},
        **{f"ambiguous/{s}": (np.bool_, (n,)) for s in a["strategies"]},
    }
    with h5py.File(reference) as f:
        for name, (dt, shape) in expected.items():
            ds = f[name]
            assert ds.dtype == dt and ds.shape == shape, name
            assert ds.chunks is not None and ds.compression == "gzip" and ds.shuffle and ds.fletcher32, name
        assert "positions" not in f and "projections/max" not in f and "directions/initial" not in f
    x = read_arrays(reference)
    assert np.array_equal(x["sample_index"], np.arange(n))
    assert np.all(np.linalg.norm(x["actuation"], axis=1) <= 0.08 + 1e-12)
    # projections are v·t_k of the stored direction; labels = sign changes of the projections
    p = x["projections/initial"]
    assert np.allclose(p[:, 0], 1.0, atol=1e-6)
    assert np.array_equal((p[:, :-1] * p[:, 1:] < 0).sum(1), x["labels/initial"])
    assert np.allclose(np.linalg.norm(x["directions/max"], axis=1), 1.0, atol=1e-6)
    assert x["converged"].all() and (x["status"] == 0).all()


def test_labels_match_the_labeller_on_the_solved_states(reference: Path) -> None:
    x = read_arrays(reference, ["actuation", "labels/max", "labels/distal", "theta"])
    scene = Scene.from_config(small_scene())
    eq = scene.solve(x["actuation"][:64], method="direct")  # block 0 exactly as generated
    assert np.array_equal(eq.theta.numpy().astype(np.float32), x["theta"][:64])
    for s in ("max", "distal"):
        assert np.array_equal(morse.describe(eq.tangents, s).count.numpy(), x[f"labels/{s}"][:64])


def test_store_options_positions_projections_directions(tmp_path: Path) -> None:
    out = tmp_path / "p.h5"
    run(
        out,
        n_samples=64,
        **{
            "store.positions": True,
            "store.projections": True,
            "store.directions": ["initial"],
            "store.compression": "lzf",
            "labeller.strategies": ["initial", "max"],
        },
    )
    with h5py.File(out) as f:
        assert f["positions"].shape == (64, N_JOINTS + 2, 3)
        assert set(f["projections"]) == {"initial", "max"} and set(f["directions"]) == {"initial"}
        assert f["theta"].compression == "lzf"
    with pytest.raises(ValueError, match=r"store.directions: 'distal' is not one of labeller.strategies"):
        make_cfg(tmp_path / "q.h5", **{"store.directions": ["distal"], "labeller.strategies": ["initial"]})


# ------------------------------------------------------------------------------------------ determinism
def test_same_file_for_any_chunk_size(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "c.h5"
    run(out, chunk_size=100)  # rounded up to 2 blocks of 64
    assert_same_arrays(out, reference)


def test_shards_and_merge_give_the_same_samples(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "m.h5"
    offsets = []
    for k in range(3):
        run(out, shard=k, num_shards=3)
        a = read_attrs(shard_path(out, k, 3))
        offsets.append((a["sample_offset"], a["n_samples"]))
    assert offsets == [(0, 64), (64, 64), (128, 128)]  # blocks 0 | 1 | 2-3
    manifest = merge(out, echo=quiet)
    assert manifest["n_samples"] == 256 and [s["shard"] for s in manifest["shards"]] == [0, 1, 2]
    with h5py.File(out) as f:
        assert f["theta"].is_virtual
    assert_same_arrays(out, reference)
    assert read_attrs(out)["excluded_unconverged"] == 0
    assert merge(out, echo=quiet)["already_merged"]


def test_pipeline_worker_processes_give_the_same_samples(tmp_path: Path, reference: Path) -> None:
    from types import SimpleNamespace

    from morphnet.pipeline.data import _generate_sharded

    out = tmp_path / "p.h5"
    lines: list[str] = []
    summary = _generate_sharded(SimpleNamespace(say=lines.append, slurm=None), make_cfg(out), workers=2)
    assert summary["workers"] == 2 and summary["computed"] == 256 and summary["samples"] == 256
    assert any("merged 2 shards" in line for line in lines)
    assert_same_arrays(out, reference)


def test_spatial_scene_is_deterministic_across_chunks_and_shards(tmp_path: Path) -> None:
    over = {"scene": small_scene("mag3_spatial", 4), "n_samples": 64, "block_size": 32}
    whole, sharded = tmp_path / "w.h5", tmp_path / "s.h5"
    run(whole, chunk_size=64, **over)
    for k in range(2):
        run(sharded, chunk_size=32, shard=k, num_shards=2, **over)
    merge(sharded, echo=quiet)
    assert_same_arrays(whole, sharded)
    assert read_arrays(whole, ["theta"])["theta"].shape == (64, 4, 3)


def test_threads_do_not_change_the_file(tmp_path: Path, restore_threads: None) -> None:
    """threads=2 computes two blocks at a time, in threads: every stored array equals the threads=1
    file's (continuation solves, labels, certificates; five blocks in two parts)."""
    over = {"n_samples": 1100, "block_size": 256, "chunk_size": 768, "solver.method": "continuation"}
    one, two = tmp_path / "one.h5", tmp_path / "two.h5"
    run(one, threads=1, **over)
    run(two, threads=2, **over)
    assert torch.get_num_threads() == 2
    assert_same_arrays(one, two)
    assert "certified/max" in read_arrays(two)


def test_solver_results_do_not_depend_on_the_batch() -> None:
    """The planar solver is per-sample deterministic in float64 (the generator does not rely on it)."""
    scene = Scene.from_config(small_scene())
    sampler = make_sampler(FieldSampler(), scene, 3)
    u = sampler.sample(0, 96)
    whole = scene.solve(u, method="direct")
    for part in (slice(0, 1), slice(5, 37), slice(40, 96)):
        sub = scene.solve(u[part], method="direct")
        for f in ("theta", "iterations", "status", "min_eigenvalue", "residual"):
            assert torch.equal(getattr(whole, f)[part], getattr(sub, f)), f


# ------------------------------------------------------------------------------------------ samplers
@pytest.mark.parametrize(
    "cfg", [UniformSampler(), SobolSampler(), LHSSampler(), FieldSampler()], ids=lambda c: c.name
)
def test_sample_i_depends_only_on_seed_and_i(cfg: Any) -> None:
    scene = Scene.from_config("mag3_spatial")
    s = make_sampler(cfg, scene, seed=11)
    n = RNG_BLOCK + 300
    whole = s.sample(0, n)
    assert whole.shape == (n, 3)
    pieces = np.concatenate([s.sample(a, b) for a, b in [(0, 17), (17, 4100), (4100, n)]])
    assert np.array_equal(whole, pieces)
    assert np.array_equal(make_sampler(cfg, scene, seed=11).sample(4000, 4200), whole[4000:4200])
    assert not np.array_equal(make_sampler(cfg, scene, seed=12).sample(0, 50), whole[:50])
    lo, hi = scene.bounds
    assert np.all(whole >= lo) and np.all(whole <= hi)


def test_field_sampler_is_uniform_in_the_ball_and_laws() -> None:
    scene = Scene.from_config("mag3_planar")
    u = make_sampler(FieldSampler(), scene, 0).sample(0, 20000)
    r = np.linalg.norm(u, axis=1) / 0.08
    assert r.max() <= 1.0
    assert abs(np.mean(r**2 <= 0.25) - 0.25) < 0.02  # P(|B| ≤ R/2) = 1/4 in a disc
    angle = np.arctan2(u[:, 0], u[:, 1])
    assert np.allclose(np.histogram(angle, 8, (-np.pi, np.pi))[0] / 20000, 1 / 8, atol=0.015)
    v = make_sampler(
        FieldSampler(magnitude="uniform", min_magnitude=0.01, max_magnitude=0.05), scene, 0
    ).sample(0, 5000)
    rv = np.linalg.norm(v, axis=1)
    assert rv.min() >= 0.01 - 1e-12 and rv.max() <= 0.05 + 1e-12 and abs(np.median(rv) - 0.03) < 0.002
    w = make_sampler(
        FieldSampler(magnitude="log_uniform", min_magnitude=1e-3, max_magnitude=0.1), scene, 0
    ).sample(0, 5000)
    assert abs(np.median(np.log10(np.linalg.norm(w, axis=1))) + 2) < 0.05
    # a scene without a uniform field: the field sampler is a uniform box sampler
    tendon = Scene.from_config("tendon_spatial")
    t = make_sampler(FieldSampler(), tendon, 0).sample(0, 100)
    assert t.shape == (100, 3) and t.min() >= 0 and t.max() <= 0.1


def test_lhs_is_stratified_per_block() -> None:
    scene = Scene.from_config("mag3_planar")
    u = make_sampler(LHSSampler(), scene, 5).sample(0, 2 * RNG_BLOCK)
    for block in (u[:RNG_BLOCK], u[RNG_BLOCK:]):
        cells = np.floor((block + 0.08) / 0.16 * RNG_BLOCK).astype(int)
        for col in cells.T:
            assert np.array_equal(np.sort(col), np.arange(RNG_BLOCK))


def test_sobol_is_one_sequence() -> None:
    from scipy.stats import qmc

    scene = Scene.from_config("mag3_planar")
    u = make_sampler(SobolSampler(), scene, 2).sample(0, 64)
    x = (u + 0.08) / 0.16
    assert qmc.discrepancy(x) < qmc.discrepancy(np.random.default_rng(0).random((64, 2)))


# ------------------------------------------------------------------------------------ resume & integrity
def test_resume_from_parts_and_torn_writes(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "r.h5"
    cfg = make_cfg(out)
    from morphnet.datagen.job import _Job, _locked

    job = _Job(cfg, quiet)
    job.workdir.mkdir()
    with _locked(job.workdir):
        job.prepare_workdir()
        parts = [p for p, _ in job.parts_in_order([], 0, ranges=[(0, 1), (2, 3)])]  # as if killed afterwards
    wd = work_dir(out)
    (wd / ".part-00000001-00000002.npz.tmp-999").write_bytes(b"PK\x03\x04 torn")  # torn temp file
    good = parts[1].path.read_bytes()
    (wd / "part-00000003-00000004.npz").write_bytes(good[: len(good) // 2])  # truncated part file
    run(out)
    assert not wd.exists()
    assert_same_arrays(out, reference)


def test_already_complete_and_refusals(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "x.h5"
    out.write_bytes(reference.read_bytes())
    before = out.stat().st_mtime_ns
    report = run(out)
    assert report["already_complete"] and out.stat().st_mtime_ns == before
    with pytest.raises(DatasetExistsError, match=r"different config \(n_samples: 256 → 320"):
        run(out, n_samples=320)
    foreign = tmp_path / "foreign.h5"
    foreign.write_text("not hdf5")
    with pytest.raises(DatasetExistsError, match=r"not a readable morphnet dataset.*overwrite=true"):
        run(foreign)
    assert foreign.read_text() == "not hdf5"
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(DatasetExistsError, match="not a morphnet dataset"):
        run(other)
    run(foreign, n_samples=64, overwrite=True)
    assert read_attrs(foreign)["n_samples"] == 64


def test_file_of_the_previous_physical_model_is_refused_not_mixed(tmp_path: Path, reference: Path) -> None:
    # a file written before the physics version existed: same config, no attribute, its own hash
    out = tmp_path / "old.h5"
    out.write_bytes(reference.read_bytes())
    with h5py.File(out, "a") as f:
        del f.attrs["physics_version"]
        f.attrs["config_hash"] = "0" * 64
    before = out.read_bytes()
    with pytest.raises(DatasetExistsError, match=r"different config \(physics_version: 1 → 2\)"):
        run(out)
    assert out.read_bytes() == before
    assert read_attrs(out)["n_samples"] == 256  # still a readable dataset


def test_work_directory_of_another_config_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "w.h5"
    from morphnet.datagen.job import _Job, _locked

    job = _Job(make_cfg(out, n_samples=128), quiet)
    job.workdir.mkdir()
    with _locked(job.workdir):
        job.prepare_workdir()
        list(job.parts_in_order([], 0, ranges=[(0, 1)]))
    with pytest.raises(DatasetExistsError, match=r"parts of a different config \(n_samples: 128 → 192"):
        run(out, n_samples=192)
    run(out, n_samples=192, overwrite=True)
    assert read_attrs(out)["n_samples"] == 192 and not work_dir(out).exists()


def test_concurrent_writer_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "l.h5"
    from morphnet.datagen.job import _locked

    wd = work_dir(out)
    wd.mkdir()
    with _locked(wd), pytest.raises(DatasetExistsError, match="another morphnet-generate process"):
        run(out)


def test_corrupted_chunk_is_detected_on_read(tmp_path: Path, reference: Path) -> None:
    bad = tmp_path / "bad.h5"
    bad.write_bytes(reference.read_bytes())
    with h5py.File(bad) as f:
        offset = f["actuation"].id.get_chunk_info(0).byte_offset
    with open(bad, "r+b") as fh:
        fh.seek(offset + 20)
        fh.write(b"\x00" * 16)
    with pytest.raises(ValueError, match="corrupt data in '/actuation'"):
        read_arrays(bad, ["actuation"])


# ------------------------------------------------------------------------------------------ filter
def test_exclude_unconverged_counts_what_it_drops(tmp_path: Path) -> None:
    kept = tmp_path / "k.h5"
    dropped = tmp_path / "d.h5"
    over = {"solver.max_iter": 6, "n_samples": 128}
    run(kept, **over)
    report = run(dropped, **over, **{"filter.exclude_unconverged": True})
    k = read_arrays(kept)
    n_bad = int((~k["converged"]).sum())
    assert 0 < n_bad < 128 and set(np.unique(k["status"])) >= {0, 2}
    a = read_attrs(dropped)
    assert a["excluded_unconverged"] == n_bad == report["excluded_unconverged"]
    assert a["n_samples"] == 128 - n_bad and a["n_requested"] == 128
    d = read_arrays(dropped)
    assert d["converged"].all()
    assert np.array_equal(d["sample_index"], np.flatnonzero(k["converged"]))
    assert np.array_equal(d["theta"], k["theta"][k["converged"]])
    empty = tmp_path / "e.h5"
    run(empty, n_samples=64, **{"solver.max_iter": 1, "filter.exclude_unconverged": True})
    a = read_attrs(empty)
    assert (a["n_samples"], a["excluded_unconverged"]) == (0, 64)
    assert read_arrays(empty)["theta"].shape == (0, N_JOINTS, 1)


# ------------------------------------------------------------------------------------------ merge
def test_merge_refuses_missing_incomplete_or_foreign_shards(tmp_path: Path) -> None:
    out = tmp_path / "s.h5"
    run(out, n_samples=192, shard=0, num_shards=3)
    run(out, n_samples=192, shard=2, num_shards=3)
    with pytest.raises(MergeError, match=r"1 of 3 shards missing: \[1\]"):
        merge(out, echo=quiet)
    work_dir(shard_path(out, 1, 3)).mkdir()
    with pytest.raises(MergeError, match=r"missing: \[1\] \(still running or interrupted: \[1\]"):
        merge(out, echo=quiet)
    run(out, n_samples=192, shard=1, num_shards=3, seed=8)  # another job's shard 1
    with pytest.raises(MergeError, match="different config"):
        merge(out, echo=quiet)
    assert not out.exists()
    run(out, n_samples=192, shard=1, num_shards=3, overwrite=True)
    merge(out, echo=quiet)
    assert read_attrs(out)["n_samples"] == 192
    # a shard removed after merging: the merged file must not be read with silent fill values
    os.rename(shard_path(out, 2, 3), tmp_path / "moved.h5")
    with pytest.raises(ValueError, match="missing or unreadable shard"):
        read_arrays(out)


# ------------------------------------------------------------------------------------------ config
def test_config_errors_name_the_key(tmp_path: Path) -> None:
    out = str(tmp_path / "e.h5")
    base = {"scene": "mag3_planar", "out": out}
    cases = [
        ({"sampler": {"name": "field", "magnitud": "ball"}}, r"sampler.magnitud: unknown key"),
        ({"sampler": {"name": "halton"}}, r"sampler.name: unknown sampler 'halton'"),
        ({"labeller": {"strategies": ["initial", "maxx"]}}, r"unknown strategy 'maxx'"),
        ({"labeller": {"tol": "small"}}, r"labeller.tol: expected a number"),
        ({"store": {"positons": True}}, r"store.positons: unknown key"),
        ({"filter": {"exclude_unconverged": "yes"}}, r"filter.exclude_unconverged: expected true/false"),
        ({"n_samples": 0}, r"n_samples must be >= 1"),
        ({"shard": 2, "num_shards": 2}, r"shard must be in \[0, num_shards=2\)"),
        ({"chunksize": 10}, r"chunksize: unknown key"),
    ]
    for over, message in cases:
        with pytest.raises(ValueError, match=message):
            GenerateConfig.from_dict({**base, **over})
    with pytest.raises(ValueError, match=r"solver.max_iters: unknown key"):
        generate(GenerateConfig.from_dict({**base, "solver": {"max_iters": 3}}), echo=quiet)
    with pytest.raises(ValueError, match=r"num_shards=5 exceeds the job's 4 solve blocks"):
        run(tmp_path / "f.h5", num_shards=5, shard=0)


def test_parts_are_self_describing(tmp_path: Path) -> None:
    out = tmp_path / "z.h5"
    from morphnet.datagen.job import _Job, _locked

    job = _Job(make_cfg(out), quiet)
    job.workdir.mkdir()
    with _locked(job.workdir):
        job.prepare_workdir()
        ((part, _),) = job.parts_in_order([], 0, ranges=[(1, 2)])
    manifest = json.loads((work_dir(out) / "manifest.json").read_text())
    assert manifest["config_hash"] == job.hash and manifest["blocks"] == [0, 4]
    with zipfile.ZipFile(part.path) as z:
        assert "theta.npy" in z.namelist() and "labels/max.npy" in z.namelist()
    # the same config with another chunk size and out-of-content keys keeps the same hash
    assert _Job(make_cfg(out, chunk_size=640, progress=True), quiet).hash == job.hash
