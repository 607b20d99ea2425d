# python src/simulate.py dataset=bridge out=data/bridge seed=0 n_jobs=2 [n_samples=N] [overwrite=true]
defaults:
  - dataset: bridge
  - _self_

# where training reads it (conf/data/default.yaml: data/datasets/${scenario})
out: data/datasets/${dataset.name}
seed: 0
n_jobs: 1
# joblib backend for the FEM processes: null = local processes (loky); "dask" or "ray" run
# them on a cluster once that package's joblib backend is registered (see README).
joblib_backend: null
# null keeps dataset.n_samples; a number overrides it (quick runs).
n_samples: null
overwrite: false
progress: true
