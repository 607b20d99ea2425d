accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
max_epochs: 30
# Optional wall-clock cap, e.g. "00:00:05:00" (a capped run is no longer bit-reproducible).
max_time: null
deterministic: true
# 32 (the default), bf16-mixed, or auto: bf16 autocast (fp32 master weights) on a CPU with
# native bf16 (AMX or AVX512-BF16), 32 elsewhere (emulated bf16 is ~20x slower) and on GPUs.
# fp32 by measurement: on a Zen 4 (AVX512-BF16) bf16 made the step 1.26x (autoencoder) and
# 1.82x (IcGAN) faster, but a 20-epoch bridge autoencoder ended at 0.14 voxel of validation
# error in bf16 against 0.07-0.09 in fp32, the same seed and data: the sub-voxel readout needs
# fp32 outputs.
precision: 32
threads: null
# The convolutions' input layout: channels_last_3d (oneDNN's blocked kernels, no reorder per
# call; benchmarks/bench_train.py) or contiguous. The weights keep their layout either way.
memory_format: channels_last_3d
# `deterministic` makes torch fill every new tensor with NaN (a guard against reading
# uninitialised memory); no kernel here reads it, and the fill cost ~17 % of a CPU autoencoder
# step (benchmarks/bench_train.py). Weights stay bit-identical run to run without it.
fill_uninitialized_memory: false
log_every_n_steps: 10
check_val_every_n_epoch: 1
limit_train_batches: null
limit_val_batches: null
# Lightning's progress bar: auto = when stderr is a terminal (logs keep the per-epoch line only).
enable_progress_bar: auto
enable_model_summary: false
