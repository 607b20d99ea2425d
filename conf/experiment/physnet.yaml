# @package _global_
# The Defo-Net authors' own COMSOL sweep (3D-PhysNet, 280 train / 120 test), imported with
#   python src/import_dataset.py source=tfrecord path=<folder with train/test.tfrecord> out=data/physnet
# then: python src/train.py +experiment=physnet
# The import keeps all four label columns as the raw condition; columns 0 and 3 are constant 1,
# and the continuous encoder maps a constant column to a constant 0, so the network is
# conditioned on the two varying columns (label_1, label_2) only. The val split is 10 % of the
# train file (seeded at import); the test file is never seen in training.
# The files hold binary occupancy only: the TSDF the compact model's head learns is derived from
# it at import (signed distance transform), so its surface sits on voxel faces.
defaults:
  - override /condition: continuous

experiment_name: physnet
scenario: physnet
data:
  path: data/physnet
trainer:
  max_epochs: 30
