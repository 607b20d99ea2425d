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
trainer:
  max_epochs: 12
