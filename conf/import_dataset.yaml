# Import data made elsewhere into a defonet dataset (src/import_dataset.py).
#   python src/import_dataset.py source=tfrecord path=<file or folder of *.tfrecord> out=data/datasets/physnet
#   python src/import_dataset.py source=comsol path=<export.txt> source.conditions=<csv|yaml> \
#       source.undeformed_column=0 out=data/comsol
defaults:
  - source: tfrecord
  - _self_

path: ???       # input file or folder
out: ???        # dataset folder to write
overwrite: false
