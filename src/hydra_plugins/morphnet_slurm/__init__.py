"""morphnet's Hydra launcher plugin (``hydra/launcher=slurm``): see :mod:`.launcher`."""
