"""Hysteresis flags per sample (the dataset option) and maps over box grids, checked against the
unique-equilibrium bound and independent solves of the other stable state."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from morphnet.datagen import GenerateConfig, generate
from morphnet.morphology import morse
from morphnet.physics.config import load_scene_config
from morphnet.physics.scene import Scene
from morphnet.tracing.hysteresis import hysteresis_flags, hysteresis_map
from morphnet.tracing.paths import rotated
from morphnet.tracing.trace import trace


def _scene_cfg(name: str, n: int) -> dict[str, Any]:
    cfg = load_scene_config(name)
    cfg["robot"]["n_joints"] = n
    return cfg


def test_generate_stores_where_another_stable_class_exists(tmp_path: Path) -> None:
    cfg = GenerateConfig.from_dict(
        {
            "scene": _scene_cfg("mag3_planar", 8),
            "n_samples": 16,
            "seed": 3,
            "out": str(tmp_path / "h.h5"),
            "block_size": 16,
            "chunk_size": 16,
            "progress": False,
            "labeller": {"strategies": ["initial"]},
            "store": {"hysteresis": True, "hysteresis_steps": 24},
        }
    )
    generate(cfg)
    with h5py.File(tmp_path / "h.h5") as f:
        flags = f["hysteresis/initial"][:]
        u = f["actuation"][:]
        labels = f["labels/initial"][:]
    assert flags.dtype == bool and flags.shape == (16,) and 0 < flags.sum() < 16
    scene = Scene.from_config(_scene_cfg("mag3_planar", 8))
    # below the sufficient bound Σ|m||B|s/EI < 1 the equilibrium is unique: never flagged
    level = scene.intensity(torch.as_tensor(u)).numpy()
    assert not flags[level < 1].any()
    # every flagged actuation has a stable equilibrium of another class, confirmed by a direct solve there
    k = np.flatnonzero(flags)
    angles = torch.linspace(0, 2 * np.pi, 25, dtype=torch.float64)
    tr = trace(scene, rotated(scene, u[k], torch.cat([angles, angles.flip(0)[1:]])))
    counts = tr.labels("initial").count
    for r, i in enumerate(k):
        t = 24 if int(counts[r, 24]) != labels[i] else 48
        eq = scene.solve(u[i], theta0=tr.theta[r, t][None])
        assert bool(eq.converged[0]) and bool(eq.stable[0])
        assert int(morse.describe(eq.tangents, "initial").count[0]) != labels[i]


def test_box_scene_sweeps_rows_and_corner_paths() -> None:
    scene = Scene.from_config(_scene_cfg("epm_planar", 8))
    lower, upper = scene.bounds
    x = np.linspace(lower[0], upper[0], 7)
    y = np.linspace(lower[1], upper[1], 3)
    grid = np.zeros((3, 7, 4))
    grid[..., 0], grid[..., 1] = np.meshgrid(x, y)
    grid[..., 3] = upper[3]
    hm = hysteresis_map(scene, grid, ("initial",))
    assert not hm.closed and hm.theta_up.shape == (3, 7, 8, 1)
    # the last up pass ends where the down pass starts: the same state at the row's far end
    assert torch.allclose(hm.theta_up[:, -1], hm.theta_down[:, -1])
    flags = hysteresis_flags(scene, grid.reshape(-1, 4)[::5], ("initial",), steps=8)
    assert flags["initial"].shape == (5,) and flags["initial"].dtype == torch.bool
