"""Datasets with certified labels (``store.certify``, on by default): layout, consistency with the library
and the solver's flags, the content hash, and files without the fields (written before them)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from morphnet.data import MorphDataset, read_arrays, read_attrs
from morphnet.datagen.blocks import BlockSolver
from morphnet.datagen.config import config_hash, content_config
from morphnet.morphology import morse
from morphnet.morphology.certify import certify
from tests.test_datagen import make_cfg, run


def test_certified_fields_are_stored_and_agree_with_the_library(tmp_path: Path) -> None:
    out = tmp_path / "c.h5"
    summary = run(out, n_samples=128)
    a = read_arrays(out)
    strategies = read_attrs(out)["strategies"]
    for s in strategies:
        flag = a[f"certified/{s}"]
        assert flag.dtype == np.bool_ and flag.shape == (128,)
        assert not (flag & ~(a["converged"] & a["stable"])).any()
        assert not (flag & a[f"ambiguous/{s}"]).any()
        assert summary[f"certified_{s}"] == flag.mean()
    for name in ("error/tangent", "error/tip", "error/min_eigenvalue"):
        assert a[name].dtype == np.float32 and a[name].shape == (128,)
    assert np.isfinite(a["error/tangent"][a["converged"]]).all()
    assert a["certified/initial"].mean() > 0.9  # planar point magnets: exact arcs, round-off errors only
    # the same block solved, labelled and certified through the library gives the same flags
    cfg = make_cfg(tmp_path / "unused.h5", n_samples=128)
    pipe = BlockSolver.build(cfg)
    u = pipe.sampler.sample(0, 64)
    eq = pipe.scene.solve(u, options=pipe.options)
    labels = {s: morse.describe(eq.tangents, s) for s in strategies}
    flags, error = certify(pipe.scene, eq, labels, options=pipe.options)
    for s in strategies:
        np.testing.assert_array_equal(a[f"certified/{s}"][:64], flags[s].numpy())
    np.testing.assert_allclose(a["error/tangent"][:64], error.max_tangent.numpy().astype(np.float32))


def test_store_certify_false_writes_the_old_layout_and_another_hash(tmp_path: Path) -> None:
    on, off = make_cfg(tmp_path / "on.h5"), make_cfg(tmp_path / "off.h5", **{"store.certify": False})
    assert config_hash(content_config(on)) != config_hash(content_config(off))
    out = tmp_path / "off.h5"
    run(out, n_samples=64, **{"store.certify": False})
    attrs = read_attrs(out)
    assert not any(f.startswith(("certified/", "error/")) for f in attrs["fields"])
    ds = MorphDataset(out, fields=["actuation", "labels/initial"])  # files without the fields read as before
    batch = ds.read(np.arange(8))
    assert batch["labels/initial"].shape == (8,)
    ds.close()


def test_certifiable_tau_labels_the_spatial_max_robustly_and_certifies_it(tmp_path: Path) -> None:
    """``labeller.tau=certifiable``: the robust max at the τ of the discretisation error estimate (the
    library's certifiable_tau), certified where it is not ambiguous — on mag3_spatial where the default-τ
    max label is almost never certifiable; recorded in the identity; the default keeps earlier hashes."""
    import pytest
    import torch

    from morphnet.morphology.certify import certifiable_tau, estimate_error
    from morphnet.morphology.identity import labels_identity
    from morphnet.physics.config import load_scene_config

    scene = dict(load_scene_config("mag3_spatial"))
    scene["robot"] = {**scene["robot"], "n_joints": 10}
    over = {"scene": scene, "solver": {}}
    default, robust = tmp_path / "d.h5", tmp_path / "r.h5"
    run(default, n_samples=64, **over)
    run(robust, n_samples=64, **over, **{"labeller.tau": "certifiable"})
    a, b = read_arrays(default), read_arrays(robust)
    assert b["certified/max"].mean() >= 0.8 > 0.2 >= a["certified/max"].mean(), (
        b["certified/max"].mean(),
        a["certified/max"].mean(),
    )
    assert not (b["certified/max"] & b["ambiguous/max"]).any()
    np.testing.assert_array_equal(a["labels/initial"], b["labels/initial"])
    # the stored labels are the library's at certifiable_tau
    pipe = BlockSolver.build(make_cfg(tmp_path / "x.h5", n_samples=64, **over))
    eq = pipe.scene.solve(pipe.sampler.sample(0, 64), options=pipe.options)
    tau = certifiable_tau(eq.tangents, estimate_error(pipe.scene, eq, options=pipe.options))
    np.testing.assert_array_equal(b["labels/max"], morse.describe(eq.tangents, "max", tau=tau).count.numpy())
    assert torch.equal(
        torch.as_tensor(a["labels/max"]), morse.describe(eq.tangents, "max").count.to(torch.int16)
    )
    assert read_attrs(robust)["identity"]["labels"]["tau"] == "certifiable"
    assert "tau" not in read_attrs(default)["identity"]["labels"]
    assert "tau" not in content_config(make_cfg(default))["labeller"] and "tau" not in labels_identity()
    with pytest.raises(ValueError, match=r"labeller\.tau=certifiable needs store\.certify=true"):
        make_cfg(tmp_path / "y.h5", **{"labeller.tau": "certifiable", "store.certify": False})
    with pytest.raises(ValueError, match=r"labeller\.tau must be"):
        make_cfg(tmp_path / "y.h5", **{"labeller.tau": "loose"})
