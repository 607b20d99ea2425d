# @package _global_
# Paper scenario: bridge. python src/train.py +experiment=bridge
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# 3.5-minute wall-clock cap per training (foam: 4.5), so `make repro` (six trainings) takes about
# half an hour on 2 cores. The cap usually ends the run before max_epochs, and a capped run is
# not bit-reproducible (its log says so).
defaults:
  - override /optim: fast

experiment_name: bridge
scenario: bridge
data:
  path: data/datasets/bridge
trainer:
  max_epochs: 12
  max_time: "00:00:03:30"
