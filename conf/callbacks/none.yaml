# No callbacks: no checkpoint files (surrogate.pt is still exported from the final weights).
model_checkpoint: null
early_stopping: null
lr_monitor: null
progress_bar: null
