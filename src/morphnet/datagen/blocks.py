"""One solve block: sample → solve (``Scene.solve``) → label (``morse.describe``) → arrays of the file layout.

A block is ``block_size`` consecutive global samples, always solved and labelled as one batch: the batched
solver's results can depend on the batch composition at round-off level (see the report in
``data_gen/README.md``), so fixing the blocks by the global index makes every sample independent of the
chunk size and the sharding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from morphnet.data.format import field_specs
from morphnet.datagen.config import GenerateConfig
from morphnet.datagen.sampling import Sampler, make_sampler
from morphnet.morphology.certify import certify, label_equilibria
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.scene import Scene
from morphnet.physics.so3 import dot

__all__ = ["BlockSolver"]


@dataclass
class BlockSolver:
    """Everything needed to compute blocks of a job."""

    config: GenerateConfig
    scene: Scene
    sampler: Sampler
    options: SolverOptions

    @classmethod
    def build(cls, config: GenerateConfig) -> BlockSolver:

        scene = Scene.from_config(config.scene)
        options = SolverOptions.from_mapping(config.solver, config.torch_dtype, config.device)
        sampler = make_sampler(config.sampler, scene, config.seed)
        sampler.check_range(config.n_samples)
        return cls(config, scene, sampler, options)

    # ------------------------------------------------------------------ layout
    @property
    def n_blocks(self) -> int:
        """Blocks of the whole job."""
        return -(-self.config.n_samples // self.config.block_size)

    def block_range(self, block: int) -> tuple[int, int]:
        """Global samples ``[start, stop)`` of a block."""
        bs = self.config.block_size
        return block * bs, min((block + 1) * bs, self.config.n_samples)

    def shard_blocks(self) -> tuple[int, int]:
        """Blocks ``[b0, b1)`` of this shard (contiguous, balanced to within one block)."""
        n, k = self.config.num_shards, self.config.shard
        if n > self.n_blocks:
            raise ValueError(
                f"num_shards={n} exceeds the job's {self.n_blocks} solve blocks of block_size="
                f"{self.config.block_size}; use fewer shards or a smaller block_size"
            )
        return k * self.n_blocks // n, (k + 1) * self.n_blocks // n

    def specs(self) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
        cfg = self.config
        return field_specs(
            cfg.labeller.strategies,
            self.scene.actuation_dim,
            self.scene.n_joints,
            self.scene.dof,
            directions=cfg.stored_strategies("directions"),
            projections=cfg.stored_strategies("projections"),
            positions=cfg.store.positions,
            hysteresis=cfg.labeller.strategies if cfg.store.hysteresis else (),
            certified=cfg.labeller.strategies if cfg.store.certify else (),
        )

    # ------------------------------------------------------------------ compute
    def compute(self, block: int) -> tuple[dict[str, np.ndarray], int]:
        """Arrays of one block (after the optional filter) and the number of samples it excluded."""
        cfg = self.config
        start, stop = self.block_range(block)
        u = self.sampler.sample(start, stop)
        eq = self.scene.solve(u, options=self.options)
        tangents = eq.tangents.detach().cpu().to(torch.float64)
        finite = torch.isfinite(tangents).all(-1).all(-1)
        bad = ~finite
        if bool(bad.any()):  # FAILED states: labelled −1 / NaN, the rest of the block as usual
            straight = torch.zeros_like(tangents)
            straight[..., 2] = 1.0
            tangents = torch.where(finite[:, None, None], tangents, straight)
        out: dict[str, np.ndarray] = {
            "sample_index": np.arange(start, stop, dtype=np.int64),
            "actuation": np.ascontiguousarray(u, dtype=np.float64),
        }
        directions = set(cfg.stored_strategies("directions"))
        projections = set(cfg.stored_strategies("projections"))
        lab = cfg.labeller
        bad_np = bad.numpy()
        results, error = label_equilibria(
            self.scene,
            eq,
            lab.strategies,
            tol=lab.tol,
            n_directions=lab.n_directions,
            tau=lab.tau,
            options=self.options,
            tangents=tangents,
        )
        for s, r in results.items():
            count = r.count.numpy().astype(np.int16)
            count[bad_np] = -1
            margin = r.margin.numpy().astype(np.float32)
            margin[bad_np] = np.nan
            out[f"labels/{s}"] = count
            out[f"margins/{s}"] = margin
            out[f"ambiguous/{s}"] = r.ambiguous.numpy() | bad_np
            v = r.direction.to(torch.float64)
            if s in directions:
                d = v.numpy().astype(np.float32)
                d[bad_np] = np.nan
                out[f"directions/{s}"] = d
            if s in projections:
                p = dot(tangents, v[:, None, :]).numpy().astype(np.float32)
                p[bad_np] = np.nan
                out[f"projections/{s}"] = p
        if cfg.store.certify:
            flags, error = certify(
                self.scene, eq, results, n_directions=lab.n_directions, options=self.options, error=error
            )
            for s in lab.strategies:
                out[f"certified/{s}"] = flags[s].cpu().numpy() & ~bad_np
            for name, value in (
                ("tangent", error.max_tangent),
                ("tip", error.tip),
                ("min_eigenvalue", error.min_eigenvalue),
            ):
                out[f"error/{name}"] = value.cpu().numpy().astype(np.float32)
        if cfg.store.hysteresis:
            from morphnet.tracing.hysteresis import hysteresis_flags

            flags = hysteresis_flags(
                self.scene,
                u,
                lab.strategies,
                steps=cfg.store.hysteresis_steps,
                labels={"tol": lab.tol, "n_directions": lab.n_directions},
                solver_options=self.options,
                dtype=self.options.dtype,
                device=self.options.device,
            )
            for s in lab.strategies:
                out[f"hysteresis/{s}"] = flags[s].cpu().numpy() & ~bad_np
        out["theta"] = eq.theta.detach().cpu().numpy().astype(np.float32)
        if cfg.store.positions:
            out["positions"] = eq.positions.detach().cpu().numpy().astype(np.float32)
        out["converged"] = eq.converged.cpu().numpy().astype(bool)
        out["stable"] = eq.stable.cpu().numpy().astype(bool)
        out["status"] = eq.status.cpu().numpy().astype(np.uint8)
        out["min_eigenvalue"] = eq.min_eigenvalue.cpu().numpy().astype(np.float32)
        out["residual"] = eq.residual.cpu().numpy().astype(np.float32)
        out["iterations"] = eq.iterations.cpu().numpy().astype(np.int32)
        excluded = 0
        if cfg.filter.exclude_unconverged:
            keep = out["converged"]
            excluded = int((~keep).sum())
            if excluded:
                out = {k: v[keep] for k, v in out.items()}
        specs = self.specs()
        if set(out) != set(specs):  # pragma: no cover - a layout bug
            raise RuntimeError(f"block fields {sorted(out)} differ from the layout {sorted(specs)}")
        return {k: out[k] for k in specs}, excluded
