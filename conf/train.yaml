# Train the IcGAN (Defo-Net). Usage: python src/train.py +experiment=bridge|foam|generalisation
# Any group option or value composes on top, e.g. `profile=gpu`, `model=compact`, `loss.beta=1`;
# `--help` lists the groups, `--cfg job` prints the composed config, `-m seed=0,1,2` runs each.
# `profile` picks the hardware profile (cpu: the slim model, batch 2 — what `make repro` trains;
# gpu: the paper-size model), so a hand run and the pipeline train the same model.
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
# null = fresh start; "last" = resume <model_dir>/lightning/last.ckpt (optimiser state included);
# or a path to a Lightning .ckpt.
ckpt_path: null
# A fresh training (ckpt_path null) refuses a model_dir that already holds a generator.pt
# unless this is true: a forgotten ckpt_path=last must not overwrite a trained model.
overwrite: false
# The validation metric that picks the exported generator.pt (and Lightning's best.ckpt):
# the max-deflection error by default; physnet, whose task is shape, picks by val/iou.
monitor:
  metric: val/deflection_error_vox
  mode: min
# An input / prediction / target image goes to MLflow every N epochs (0 = never).
image_every_n_epochs: 5

paths:
  model_dir: models/${experiment_name}
