# @package _global_
# Paper scenario: generalisation. python src/train.py +experiment=generalisation
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# fixed number of epochs (the pipeline's are in params.yaml), so a training's result depends on
# its inputs only, never on how fast the CPU was.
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
