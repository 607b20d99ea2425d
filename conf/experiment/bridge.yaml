# @package _global_
# Paper scenario: bridge. python src/train.py +experiment=bridge
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# fixed number of epochs (the pipeline's are in params.yaml), so a training's result depends on
# its inputs only, never on how fast the CPU was.
defaults:
  - override /optim: fast

experiment_name: bridge
scenario: bridge
data:
  path: data/datasets/bridge
# Annealed over the fixed budget (x0.85 a epoch after the first): the last epochs take small
# steps, so the exported model sits on a plateau, not on a lucky epoch of a noisy curve.
optim:
  lr_gamma: 0.85
trainer:
  max_epochs: 12
