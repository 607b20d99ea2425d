# ZLIB-compressed TFRecords of tf.train.Example in the 3D-PhysNet layout (Defo-Net authors'
# released COMSOL sweep): pcl1/pcl2 voxel indices, shape1/shape2, label, labelOrigin, label_name.
name: tfrecord
compression: auto          # auto | none | zlib | gzip
split: null                # null: from each file's name (train/val/test); or force one split
val_fraction: 0.1          # share of the train file moved to "val" (seeded), test stays test
seed: 0
resolution: 64             # the files store indices only; indices outside this grid are an error
pitch_m: 0.015625          # nominal metres per voxel (the files carry no units): 1 m / 64
origin_m: [0.0, 0.0, 0.0]
truncation_voxels: 3.0     # for the TSDF derived from the binary grids
condition_feature: label   # label ([0, 1]) | labelOrigin (sweep levels 1..20)
condition_columns: null    # null: all 4 label columns; e.g. [1,2]: only the two the sweep varies
allow_unknown_keys: false
