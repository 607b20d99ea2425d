# Train the IcGAN (Defo-Net). Usage: python src/train.py +experiment=bridge|foam|generalisation
# Any group option or value composes on top, e.g. `profile=gpu`, `model=compact`, `loss.beta=1`;
# `--help` lists the groups, `--cfg job` prints the composed config, `-m seed=0,1,2` runs each.
# `profile` picks the hardware profile (cpu: the slim model, batch 2 — what `make repro` trains;
# gpu: the paper-size model), so a hand run and the pipeline train the same model.
# A hand run trains into a folder of its own, outputs/<experiment>/<date>/<time> (`run_dir`,
# below); resume one by naming it: `paths.model_dir=outputs/bridge/<date>/<time> ckpt_path=last`.
# The condition encoding defaults to `hat` (conf/condition/hat.yaml says why); the paper's is
# `condition=binary`, the authors' code's `condition=continuous`.
defaults:
  - data: default
  - model: slim
  - loss: icgan
  - condition: hat
  - optim: adam
  - trainer: cpu
  - logger: mlflow
  - profile: cpu
  - _self_

# Names the run and its model folder; an experiment sets it (`experiment_name=bridge_ae` for a
# baseline variant keeps the scenario and its MLflow experiment).
experiment_name: default
scenario: ${experiment_name}
seed: 0
# null = fresh start; "last" = resume <model_dir>/lightning/last.ckpt (optimiser state included;
# a hand run's model_dir is a new folder, so name the run's: paths.model_dir=outputs/…); or a path
# to a Lightning .ckpt.
ckpt_path: null
# null = random initial weights; a path to a generator.pt (same model, grid and condition
# encoding) = start from those weights, e.g. the scenario's autoencoder for the adversarial
# fine-tune the pipeline trains (params.yaml). The first validation scores them unchanged.
init_from: null
# A fresh training (ckpt_path null) refuses a model_dir that already holds a generator.pt
# unless this is true: a forgotten ckpt_path=last must not overwrite a trained model.
overwrite: false
# The validation metric that picks the exported generator.pt (and Lightning's best.ckpt):
# the max-deflection error by default; physnet, whose task is shape, picks by val/iou.
monitor:
  metric: val/deflection_error_vox
  mode: min
  # With init_from, a trained epoch replaces the initial weights as the export only when it
  # beats them on validation by this fraction: a small validation split cannot tell a 3 %
  # gain from noise (measured: the foam fine-tune scored 2.9 % better than its autoencoder on
  # validation and 20 % worse on the test split). 0 = any gain; null = never export the initial
  # weights (an ablation that measures the fine-tune itself, not whether it beat its start).
  initial_margin: 0.05
# After training, the exported generator's max-deflection error on the held-out validation
# split gives a split-conformal margin stored in generator.pt: predictions then carry a
# (1 - alpha) interval and a safe / unsafe / uncertain verdict (docs/calibration.md).
# alpha null = no margin. score relative: the half-width grows with the predicted sag,
# q * (sag + scale_floor_voxels voxels), as the readout's error does (measured: a constant
# margin sized by the largest loads is 1.5x wider at the bridge's clearance); absolute: q.
# group_by (e.g. material) = a margin per value of that condition.
calibration:
  alpha: 0.1
  split: ${data.val_split}
  score: relative
  scale_floor_voxels: 1.0
  group_by: null
# An input / prediction / target image goes to MLflow every N epochs (0 = never).
image_every_n_epochs: 5

# Where a run started by hand writes: a folder of its own per run (Hydra's run-dir convention,
# the experiment in front so outputs/bridge/ lists bridge's runs; the entry script makes it, and
# <time>-1 when a run of the same second holds it). A -m multirun puts each job in
# <sweep_dir>/<its overrides>. The pipeline names its DVC-tracked folders instead
# (paths.model_dir=models/<name>), so only DVC stages write there.
run_dir: outputs/${experiment_name}/${now:%Y-%m-%d}/${now:%H-%M-%S}
sweep_dir: multirun/${experiment_name}/${now:%Y-%m-%d}/${now:%H-%M-%S}

paths:
  model_dir: ${run_dir}
