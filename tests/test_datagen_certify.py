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
