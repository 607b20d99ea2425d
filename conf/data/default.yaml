# What training reads: a dataset folder in defonet's format (see defonet.data.dataset).
path: data/datasets/${scenario}
batch_size: 8
num_workers: 0
train_split: train
val_split: val
# Cap the training split (null = all): for quick checks.
max_train_samples: null
