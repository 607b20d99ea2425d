# The CPU-budget schedule: a few hundred steps, so a larger generator rate than the paper's.
# Measured on the bridge set (132 training samples, autoencoder): the paper's 5e-4 -> 1e-4 leaves
# the TSDF head near its all-empty start after 2 epochs; this reaches val IoU 0.55 in 2 epochs.
# The critic keeps a WGAN-GP rate: at 1e-3 it diverged (Wasserstein estimate ~190, GP ~68).
lr_initial: 2.0e-3
lr_initial_epochs: 1
# per-epoch factor on `lr` after the initial epochs (1 = constant)
lr_gamma: 1.0
# The share of the budget's epochs (trainer.max_epochs), at its end, over which the rate falls
# linearly toward zero: with K = round(share × max_epochs), epoch max_epochs - k runs at
# k / (K + 1) of it. 0 = a constant rate to the end, 1 = falling over the whole run.
lr_anneal_fraction: 0.0
lr: 1.0e-3
critic_lr: 1.0e-4
beta1: 0.5
beta2: 0.999
# Exponential moving average of the generator's weights (0 = off; not in the paper): validation,
# the exported generator and the calibration use the average. A horizon of ~50 steps (about one
# foam epoch) fits a capped run of a few hundred steps; the foam IcGAN's weights oscillated by
# 0.6–1.4 voxel of validation error between consecutive epochs without it.
ema_decay: 0.98
# Adam's fused CPU/GPU kernel: one pass over all parameters instead of a few per tensor
# (~8 % of a CPU autoencoder step, benchmarks/bench_train.py); false = the per-tensor one.
fused: true
