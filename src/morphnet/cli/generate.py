"""``morphnet-generate``: labelled equilibrium datasets in HDF5 (resumable, deterministic, shardable).

Examples::

    morphnet-generate scene=mag3_planar n_samples=1000000 seed=0 out=mag3.h5
    morphnet-generate -m hydra/launcher=joblib shard=0,1,2,3 num_shards=4 out=mag3.h5 threads=1
    morphnet-merge out=mag3.h5

See ``conf/generate.yaml`` and ``data_gen/README.md``.
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry
from morphnet.datagen import generate
from morphnet.datagen.config import config_from_hydra


def run(cfg: DictConfig) -> dict[str, Any]:
    """Generate (or resume, or confirm) the dataset described by ``cfg``."""
    return generate(config_from_hydra(cfg))


main = hydra_entry("generate", run)

if __name__ == "__main__":
    main()
