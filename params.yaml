# The pipeline's dial board. DVC tracks these values and passes them to the Hydra entry scripts
# (`dvc repro` reruns exactly the stages whose values changed).
#
# profile: cpu = slim model on CPU (the default; `make repro` on 2 cores);
#          gpu = the paper-size model on a GPU (conf/profile/gpu.yaml) — raise n_samples and
#          max_epochs below too for the full-data run.
profile: cpu
seed: 0
# FEM processes (joblib); a cluster backend is described in the README.
n_jobs: 2

# What `simulate` builds: one dataset per scenario (conf/dataset/<name>.yaml). `overrides` are
# extra Hydra overrides for src/simulate.py (e.g. a small grid for a smoke run).
datasets:
  bridge:
    n_samples: 248
    overrides: ""
  foam:
    n_samples: 136
    overrides: ""
  generalisation:
    n_samples: 200
    overrides: ""
  # beyond the paper: any plank (E 2-210 GPa, t 3-15 mm; held-out bands in test)
  planks:
    n_samples: 400
    overrides: ""

# What `import` brings in from elsewhere (none by default): name -> source (tfrecord | comsol),
# path (file or folder, a DVC dependency) and extra overrides for src/import_dataset.py. The
# dataset lands in data/datasets/<name>; to train and evaluate it, add <name> and <name>_ae to
# `experiments` (with experiment: <name>, e.g. the authors' sweep as `physnet`) and <name> to
# `evaluations`:
#   imports:
#     physnet: {source: tfrecord, path: /data/3d-physnet, overrides: ""}
imports: {}

# What `train_autoencoder` fits first: each scenario's autoencoder alone (loss=autoencoder,
# beta = 1), the evaluation's baseline and the IcGAN's starting point. `max_epochs` is the
# budget: a fixed count, never a wall-clock cap, so a model is a function of its inputs.
# `overrides` go to src/train.py. 24 epochs at the fast schedule's constant rate: measured on
# the bridge (seed 0), validation fell 0.88 -> 0.12 voxel by epoch 14 and 0.07-0.09 over epochs
# 16-19; the same budget annealed x0.92 or x0.85 a epoch ended at 0.14 and 0.25. The foam
# autoencoder leaves its all-flat start only at epoch ~14 and was still falling at 24 (best
# 0.54 voxel at epoch 21): 40 epochs reach 0.31-0.37 over epochs 28-39.
autoencoders:
  bridge_ae:
    experiment: bridge
    max_epochs: 24
    overrides: ""
  foam_ae:
    experiment: foam
    max_epochs: 40
    overrides: ""
  generalisation_ae:
    experiment: generalisation
    max_epochs: 24
    overrides: ""
  planks_ae:
    experiment: planks
    max_epochs: 24
    overrides: ""

# What `train` fits: the three paper experiments' IcGANs and the planks one, each an adversarial
# fine-tune of its scenario's autoencoder (`init_from`, a DVC dependency; its first validation
# scores the autoencoder unchanged, so the exported IcGAN is never worse on validation) at a
# rate falling to zero over `max_epochs` (conf/optim/finetune.yaml). Measured on validation
# (seed 0): the generalisation fine-tune drifts up from its autoencoder's 0.054 voxel the longer
# it trains (0.061 at the end of 4 epochs, 0.079 of 8), so it gets 4; the bridge's keeps a
# constant rate (conf/experiment/bridge.yaml). From scratch instead:
# `overrides: "init_from=null optim=fast"` (and more epochs).
experiments:
  bridge:
    experiment: bridge
    loss: icgan
    init_from: bridge_ae
    max_epochs: 8
    overrides: "optim=finetune"
  foam:
    experiment: foam
    loss: icgan
    init_from: foam_ae
    max_epochs: 8
    overrides: "optim=finetune"
  generalisation:
    experiment: generalisation
    loss: icgan
    init_from: generalisation_ae
    max_epochs: 4
    overrides: "optim=finetune"
  planks:
    experiment: planks
    loss: icgan
    init_from: planks_ae
    max_epochs: 8
    overrides: "optim=finetune"

# What `evaluate` scores (each against its `_ae` baseline). `overrides` go to src/evaluate.py.
evaluations:
  bridge:
    overrides: ""
  foam:
    overrides: ""
  generalisation:
    overrides: ""
  planks:
    overrides: ""
