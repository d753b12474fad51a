"""``morphnet-merge``: one HDF5 file of virtual datasets over the shards of a generation job.

Example: ``morphnet-merge out=mag3.h5`` after ``morphnet-generate ... out=mag3.h5 shard=i num_shards=n``
(finds ``mag3-shard-<i>-of-<n>.h5`` next to ``out``, checks that all are present, complete and of one
job, then writes ``mag3.h5``). See ``conf/merge.yaml``.
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry
from morphnet.datagen import merge
from morphnet.util.hydra import plain_config

_KEYS = {"out", "shards", "overwrite"}


def run(cfg: DictConfig) -> dict[str, Any]:
    """Check the shards' manifest and write the merged file."""
    data = plain_config(cfg, "out=FILE.h5")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(_KEYS))})")
    if not isinstance(data.get("overwrite", False), bool):
        raise ValueError(f"overwrite: expected true/false, got {data['overwrite']!r}")
    return merge(str(data["out"]), shards=data.get("shards"), overwrite=bool(data.get("overwrite", False)))


main = hydra_entry("merge", run)

if __name__ == "__main__":
    main()
