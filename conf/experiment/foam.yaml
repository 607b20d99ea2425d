# @package _global_
# Paper scenario: foam. python src/train.py +experiment=foam
# CPU budget (docs/architecture.md): slim model (profile=cpu), the fast optimiser schedule and a
# 3.5-minute wall-clock cap (2.5 for the other scenarios: the route depends on this one). The
# foam IcGAN's validation error breaks through only after 5–7 epochs of ~20 s on a 2-core Xeon
# without AMX (it learns the dent before the far field); the cap leaves it ~4 epochs after that. The cap usually ends the run before
# max_epochs, and a capped run is not bit-reproducible (its log says so).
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
  max_time: "00:00:03:30"
