# Loggers by name (csv, tensorboard); save_dir defaults to the run's output directory.
csv:
  name: csv
  version: null
