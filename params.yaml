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
    n_samples: 200
    overrides: ""
  foam:
    n_samples: 120
    overrides: ""
  generalisation:
    n_samples: 200
    overrides: ""

# What `import` brings in from elsewhere (none by default): name -> source (tfrecord | comsol),
# path (file or folder, a DVC dependency) and extra overrides for src/import_dataset.py. The
# dataset lands in data/datasets/<name>; to train and evaluate it, add <name> and <name>_ae to
# `experiments` (with experiment: <name>, e.g. the authors' sweep as `physnet`) and <name> to
# `evaluations`:
#   imports:
#     physnet: {source: tfrecord, path: /data/3d-physnet, overrides: ""}
imports: {}

# What `train` fits: the three paper experiments and, as a baseline, each one's autoencoder
# alone (loss=autoencoder, i.e. beta = 1). `overrides` go to src/train.py.
experiments:
  bridge:
    experiment: bridge
    loss: icgan
    max_epochs: 30
    overrides: ""
  bridge_ae:
    experiment: bridge
    loss: autoencoder
    max_epochs: 20
    overrides: ""
  foam:
    experiment: foam
    loss: icgan
    max_epochs: 30
    overrides: ""
  foam_ae:
    experiment: foam
    loss: autoencoder
    max_epochs: 20
    overrides: ""
  # The 2.5-minute cap gave this IcGAN 6 epochs (its critic doubles an epoch's cost), the
  # plateau before the drop its autoencoder makes from epoch 7: its best was epoch 0 and its
  # 90 % interval covered 84.8 % of the test split. 12 epochs, its autoencoder's count, in
  # at most 6 minutes.
  generalisation:
    experiment: generalisation
    loss: icgan
    max_epochs: 12
    overrides: "trainer.max_time=00:00:06:00"
  generalisation_ae:
    experiment: generalisation
    loss: autoencoder
    max_epochs: 20
    overrides: ""

# What `evaluate` scores (each against its `_ae` baseline). `overrides` go to src/evaluate.py.
evaluations:
  bridge:
    overrides: ""
  foam:
    overrides: ""
  generalisation:
    overrides: ""
