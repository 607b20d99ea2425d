# @package _global_
# Paper scenario: bridge. python src/train.py +experiment=bridge
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# 5-minute wall-clock cap per training, so `make repro` (six trainings) takes ~40 minutes on 2
# cores. 3.5 minutes was tried (a 36-minute repro): the bridge IcGAN fell from 0.26 to 0.39 voxel
# and 4/4 to 3/4 paper verdicts, generalisation at 0.9 m from 0.12 to 0.43. The cap usually ends
# the run before max_epochs, and a capped run is not bit-reproducible (its log says so).
defaults:
  - override /optim: fast

experiment_name: bridge
scenario: bridge
data:
  path: data/datasets/bridge
trainer:
  max_epochs: 12
  max_time: "00:00:05:00"
