"""``morphnet-train``: train the surrogate (actuation → Morse class per strategy) on a generated dataset.

Examples::

    morphnet-train data.path=mag3.h5
    morphnet-train data.path=mag3.h5 data.test_path=mag3_test.h5 experiment=mag3_planar
    morphnet-train data.path=mag3.h5 trainer=ddp_sim trainer.max_epochs=1
    morphnet-train data.path=steps.h5     # a morphnet-simulate step dataset: (B before, B after) → class

Prints the best checkpoint's path; next to it (``<output_dir>/checkpoints/``) go ``surrogate.pt`` (the
weights_only-loadable export for :class:`morphnet.Surrogate`), ``test_metrics.json`` and the metric plots.
The job itself is :func:`morphnet.learning.train.train`, a plain function of the composed config.
"""

from __future__ import annotations

from morphnet.cli.common import hydra_entry
from morphnet.learning.train import train

main = hydra_entry("train", train)

if __name__ == "__main__":
    main()
