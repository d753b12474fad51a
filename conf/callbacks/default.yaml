# Callbacks by name (only these types exist; null disables one).
model_checkpoint:
  monitor: val/acc
  mode: max
  save_top_k: 1
  save_last: false
  filename: best-epoch{epoch:03d}
  auto_insert_metric_name: false
early_stopping: null
lr_monitor:
  logging_interval: epoch
progress_bar:
  refresh_rate: 20
