# @package _global_
# The paper-size generator and critic (64/128/256/512 channels, latent 5000, max-pool) on a GPU.
# Select it with `profile: gpu` in params.yaml, or `profile=gpu` on the command line.
defaults:
  - override /model: paper
  - override /trainer: gpu

# Stated in evaluation reports and logged with the run's parameters.
profile_name: gpu
