# @package _global_
# The Defo-Net authors' own COMSOL sweep (3D-PhysNet, 280 train / 120 test), imported with
#   python src/import_dataset.py source=tfrecord path=<folder with train/test.tfrecord> out=data/datasets/physnet
# then: python src/train.py +experiment=physnet
# The import keeps all four label columns as the raw condition; columns 0 and 3 are constant 1,
# and the continuous encoder maps a constant column to a constant 0, so the network is
# conditioned on the two varying columns (label_1, label_2) only. The val split is 10 % of the
# train file (seeded at import); the test file is never seen in training.
# The files hold binary occupancy only, so the task is shape: the occupancy head alone (a TSDF
# derived from binary voxels has its surface on voxel faces), the exported generator picked by
# val/iou, the fast optimiser schedule and 40 epochs. Measured on 2 CPU cores with
# `profile=cpu` (batch 2, decoder conditioning): slim model test IoU 0.970 (no deformation
# 0.762; best val 0.964 at epoch 31 of 33); compact (`model=compact`) 0.959 (23 epochs); a
# 10-minute cap stopped compact at 0.920, still rising; the first run (TSDF head, paper
# schedule, batch 8, picked by deflection error) reached 0.570.
#   python src/train.py +experiment=physnet profile=cpu
#   python src/evaluate.py +experiment=physnet profile=cpu
defaults:
  - override /condition: continuous
  - override /optim: fast

experiment_name: physnet
scenario: physnet
data:
  path: data/datasets/physnet
model:
  generator:
    tsdf_head: false
monitor:
  metric: val/iou
  mode: max
trainer:
  max_epochs: 40
