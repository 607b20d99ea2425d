# The pipeline's IcGAN against its autoencoder over 5 seeds, on one experiment: each trial is
# one seed of the pipeline's own two trainings (params.yaml `autoencoders` and `experiments`):
# the autoencoder alone at the experiment's schedule, then the IcGAN fine-tuned from it at
# optim=finetune (24 and 8 epochs here, the bridge's; `dvc repro sweeps/dvc.yaml` passes each
# experiment's budgets from params.yaml). The seed draws the initial weights and the batch order
# of both. One MLflow parent run for the set. The report (reports/seeds_<experiment>.{json,md,png})
# gives mean ± std over seeds, the bootstrap interval over seeds × test samples of the
# difference in max-deflection error, Welch's test over seeds on the realism measures and the
# intervals, and each method's seeds' own margins against their ensemble's:
#   python src/sweep.py sweep=seeds sweep.experiment=generalisation
# (`dvc repro sweeps/dvc.yaml` runs it for bridge, foam and generalisation.)
defaults:
  - base
  - _self_

name: seeds
experiment: bridge
sampler: grid
n_trials: null                        # null: every seed
pruner:
  kind: none                          # a chain is never pruned
test_metrics: true
train_overrides: ["profile=cpu", "trainer.max_time=null"]
chain:
  autoencoder: ["loss=autoencoder", "trainer.max_epochs=24"]
  icgan: ["loss=icgan", "optim=finetune", "trainer.max_epochs=8"]
params:
  seed:
    type: categorical
    choices: [0, 1, 2, 3, 4]
    override: seed
report:
  group_by: chain
  name: seeds_${..experiment}
  dir: reports
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou,
            test/unseen_iou, test/surface_ratio, test/chamfer_vox, test/coverage,
            test/interval_width_cm, test/verdict_accuracy, test/verdicts_uncertain,
            test/unsafe_called_safe]
  margins: true                       # each method's seeds against their ensemble (docs/calibration.md)
  history: null
