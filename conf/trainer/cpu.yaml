accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
max_epochs: 30
# Optional wall-clock cap, e.g. "00:00:05:00" (a capped run is no longer bit-reproducible).
max_time: null
deterministic: true
precision: 32
threads: null
log_every_n_steps: 10
check_val_every_n_epoch: 1
limit_train_batches: null
limit_val_batches: null
# Lightning's progress bar: auto = when stderr is a terminal (logs keep the per-epoch line only).
enable_progress_bar: auto
enable_model_summary: false
