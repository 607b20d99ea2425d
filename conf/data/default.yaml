# What training reads: a dataset folder in defonet's format (see defonet.data.dataset).
path: data/datasets/${scenario}
batch_size: 8
num_workers: 0
# Unpack every sample once and keep it in memory (bool / float16 tensors, ~2.8 MB a 64³ sample)
# instead of unpacking the bit-packed shards at every epoch (4.4 ms a sample on CPU, against
# 1 ms to widen the kept tensors); false = unpack on demand, memory at the shards' size.
in_memory: true
train_split: train
val_split: val
# Cap the training split (null = all): for quick checks.
max_train_samples: null
