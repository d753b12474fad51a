"""Dataset generation: sampling → batched solve → Morse labels → resumable HDF5 shards → merge.

Python API (the ``morphnet-generate`` / ``morphnet-merge`` console scripts are thin Hydra wrappers)::

    from morphnet.datagen import GenerateConfig, generate, merge
    cfg = GenerateConfig.from_dict({"scene": "mag3_planar", "n_samples": 10_000, "out": "mag3.h5"})
    summary = generate(cfg)

File layout: :mod:`morphnet.data.format`; reading: :class:`morphnet.data.MorphDataset`.
"""

from morphnet.datagen.blocks import BlockSolver
from morphnet.datagen.config import (
    FieldSampler,
    FilterConfig,
    GenerateConfig,
    LabellerConfig,
    LHSSampler,
    SobolSampler,
    StoreConfig,
    UniformSampler,
)
from morphnet.datagen.job import DatasetExistsError, generate, shard_path, work_dir
from morphnet.datagen.merge import MergeError, find_shards, merge
from morphnet.datagen.sampling import RNG_BLOCK, Sampler, make_sampler

__all__ = [
    "RNG_BLOCK",
    "BlockSolver",
    "DatasetExistsError",
    "FieldSampler",
    "FilterConfig",
    "GenerateConfig",
    "LHSSampler",
    "LabellerConfig",
    "MergeError",
    "Sampler",
    "SobolSampler",
    "StoreConfig",
    "UniformSampler",
    "find_shards",
    "generate",
    "make_sampler",
    "merge",
    "shard_path",
    "work_dir",
]
