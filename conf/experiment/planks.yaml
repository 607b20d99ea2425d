# @package _global_
# Beyond the paper: any plank. python src/train.py +experiment=planks
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# fixed number of epochs (the pipeline's are in params.yaml), so a training's result depends on
# its inputs only, never on how fast the CPU was.
# The condition: `hat` (the default, 16 nodes) for the load and its position, whose response is
# not monotone (a plank's sag peaks under the load), and `continuous` for the plank's modulus
# (on a log scale, the dataset's field says so) and thickness: the test split's held-out bands
# (E 12-25 GPa, t 10-12 mm) are gaps in the training values, and a hat node inside a gap gets
# no training signal (defonet.data.conditions.untrained_levels; tests/test_planks.py counts
# them), while a min-max scalar interpolates across it.
defaults:
  - override /optim: fast

experiment_name: planks
scenario: planks
data:
  path: data/datasets/planks
condition:
  kinds:
    youngs_modulus_pa: continuous
    thickness_m: continuous
# Annealed over the fixed budget (x0.85 a epoch after the first): the last epochs take small
# steps, so the exported model sits on a plateau, not on a lucky epoch of a noisy curve.
trainer:
  max_epochs: 12
