# @package _global_
# The default profile: the slim model on CPU (`make repro` on a 2-core machine).
defaults:
  - override /model: slim
  - override /trainer: cpu

# Small batches: a 5-minute CPU training is short of optimiser steps, not of samples per step
# (bridge, 6 min: batch 2 reached val error 0.30 voxel where batch 8 stopped at 0.43).
data:
  batch_size: 2
