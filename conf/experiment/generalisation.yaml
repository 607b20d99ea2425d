# @package _global_
# Paper scenario: generalisation. python src/train.py +experiment=generalisation
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# 2.5-minute wall-clock cap per training (3.5 for foam, the scenario the route depends on), so
# `make repro` (six trainings) fits 30 minutes on 2 cores. With 5-minute caps (a 41-minute repro,
# commit 5ac2dc2, before the lazy gradient penalty) this scenario's figures were better: see the
# README's CPU results. The cap usually ends the run before max_epochs, and a capped run is not
# bit-reproducible (its log says so).
# The condition is `continuous` here, not the default `hat`: the test lengths (0.9, 1.2 m) are
# gaps in the training lengths, and a local encoding's nodes at a gap get no training signal
# (defonet.data.conditions.untrained_levels); a min-max scalar interpolates across them.
defaults:
  - override /optim: fast
  - override /condition: continuous

experiment_name: generalisation
scenario: generalisation
data:
  path: data/datasets/generalisation
trainer:
  max_epochs: 12
  max_time: "00:00:02:30"
