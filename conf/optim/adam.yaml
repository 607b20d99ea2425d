# Adam with the paper's schedule (5e-4 for the first epoch, then 1e-4) and the authors' beta1.
lr_initial: 5.0e-4
lr_initial_epochs: 1
# per-epoch factor on `lr` after the initial epochs (1 = constant)
lr_gamma: 1.0
# The share of the budget's epochs (trainer.max_epochs), at its end, over which the rate falls
# linearly toward zero: with K = round(share × max_epochs), epoch max_epochs - k runs at
# k / (K + 1) of it. 0 = a constant rate to the end, 1 = falling over the whole run.
lr_anneal_fraction: 0.0
lr: 1.0e-4
beta1: 0.5
beta2: 0.999
# null = the critic follows the generator's schedule (the authors' code); a number fixes it.
critic_lr: null
# Exponential moving average of the generator's weights (0 = off; not in the paper): validation,
# the exported generator and the calibration use the average. Horizon ~1/(1 - decay) steps.
ema_decay: 0.999
# Adam's fused CPU/GPU kernel: one pass over all parameters instead of a few per tensor
# (~8 % of a CPU autoencoder step, benchmarks/bench_train.py); false = the per-tensor one.
fused: true
