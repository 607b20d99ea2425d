# @package _global_
# The default profile: the slim model on CPU (`make repro` on a 2-core machine). Against the
# compact model in the same 5-minute trainings (fresh-clone `make repro`, both measured) slim
# got 18 epochs to compact's 12 and scored better or equal everywhere: bridge test error 0.32
# vs 0.36 voxel, foam 1.21 vs 1.23, generalisation 1.2 m 0.06 vs 0.14; and it predicts in
# 7.2 ms (bf16) against 10.7 ms. `model=compact` remains for longer trainings.
defaults:
  - override /model: slim
  - override /trainer: cpu

# Small batches: a 5-minute CPU training is short of optimiser steps, not of samples per step
# (bridge, 6 min: batch 2 reached val error 0.30 voxel where batch 8 stopped at 0.43).
# Throughput per batch size (benchmarks/bench_train.py, one Zen 4 core, bf16, 2026-12-21):
# batch 8 trains 1.2x the samples/s of batch 2 for the IcGAN and 1.03-1.1x for the autoencoder,
# a quarter of the optimiser steps: not worth it here. A batch-8 trial would pair with ~2x the
# rates (optim.lr_initial=4e-3 optim.lr=2e-3, the square-root rule for Adam).
data:
  batch_size: 2

# The gradient penalty on every 4th critic update, 4× as heavy: its double backward was ~60 % of
# a critic update, and a capped CPU run is short of steps. Measured on 2 Xeon cores: foam IcGAN
# epochs 31 → 20 s; in a 3.5-minute training it reached test error 0.42 voxel with 4/4 verdicts
# and both routes, against 0.46 for every-update penalties in 5 minutes.
loss:
  gp_every: 4

# Stated in evaluation reports and logged with the run's parameters.
profile_name: cpu
