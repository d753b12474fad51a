# pytorch_lightning.Trainer keyword arguments (checked against its signature; unknown keys are errors).
accelerator: auto
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true
max_epochs: 30
min_epochs: null
max_time: null            # "DD:HH:MM:SS"
gradient_clip_val: null
deterministic: false
benchmark: false
log_every_n_steps: 50
check_val_every_n_epoch: 1
limit_train_batches: null
limit_val_batches: null
fast_dev_run: false
enable_model_summary: true
enable_progress_bar: true
