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
# The adversarial fine-tune (optim=finetune) keeps a constant rate here: measured on
# validation (seed 0), the bridge IcGAN kept improving at it (0.093 -> 0.060 voxel in 8 epochs),
# while the rate falling to zero gave 0.078 after 8 epochs and 0.071 after 12. (The schedule
# the autoencoder trains, optim=fast, is constant anyway.)
optim:
  lr_anneal_fraction: 0.0
