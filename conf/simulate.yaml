# python src/simulate.py dataset=bridge out=data/bridge seed=0 n_jobs=2 [n_samples=N] [overwrite=true]
defaults:
  - dataset: bridge
  - _self_

# where training reads it (conf/data/default.yaml: data/datasets/${scenario})
out: data/datasets/${dataset.name}
seed: 0
n_jobs: 1
# joblib backend for the FEM processes: null = local processes (loky); dask or ray run them on
# a cluster (`pip install 'defonet[cluster]'`, docs/scaling.md) with n_jobs=-1 (all workers).
joblib_backend: null
# the cluster to use: tcp://host:8786 (Dask scheduler), ray://host:10001 or auto (Ray);
# null with dask/ray starts a local cluster of n_jobs processes for this run
cluster_address: null
cluster_connect_timeout_s: 30
# null keeps dataset.n_samples; a number overrides it (quick runs).
n_samples: null
overwrite: false
progress: true
