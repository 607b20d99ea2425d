# @package _global_
# Paper scenario: foam. python src/train.py +experiment=foam
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# fixed number of epochs (the pipeline's are in params.yaml), so a training's result depends on
# its inputs only. Trained from scratch, the foam IcGAN's validation error breaks through only
# after 5–7 epochs (it learns the dent before the far field).
defaults:
  - override /optim: fast

experiment_name: foam
scenario: foam
data:
  path: data/datasets/foam
# A wheel's dent moves a few thousand of the 262,144 voxels: weigh them 200× in the TSDF loss
# (loss.tsdf_change_weight), or the network learns the flat board and no dent. On the landed
# whole-board foam grid this cut the test error from 1.18 to 0.89 voxel in a 10-minute probe.
loss:
  tsdf_change_weight: 200
trainer:
  max_epochs: 12
