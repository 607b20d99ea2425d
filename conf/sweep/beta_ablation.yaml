# How much the critic is worth: the weight beta of the autoencoder term in the generator's loss
# (beta = 1: the autoencoder alone, no critic) × 3 seeds on the bridge, today's defaults
# otherwise, no pruning. Every training runs the same number of epochs (no wall-clock cap):
# under a time cap the critic-free beta = 1 would get ~3x the epochs and the comparison would
# measure speed, not the adversarial term. The aggregate (mean ± std over seeds, and a
# bootstrap interval over seeds × test samples for each comparison with the winner) goes to
# reports/ablation_beta.{json,md,png} and onto the study's parent MLflow run.
defaults:
  - base
  - _self_

name: beta_ablation
experiment: bridge
sampler: grid
n_trials: null                        # null: the whole grid (betas × seeds)
pruner:
  kind: none
test_metrics: true                    # evaluate each trial's generator.pt on the test split
# The CPU profile, 3 epochs each: 12 trainings in ~45 min on 2 cores. On a GPU:
#   python src/sweep.py sweep=beta_ablation 'sweep.train_overrides=[profile=gpu,trainer.max_epochs=30]'
train_overrides: ["profile=cpu", "trainer.max_epochs=3", "trainer.max_time=null"]
params:
  beta:
    type: categorical
    choices: [0.9, 0.95, 0.99, 1.0]
    override: loss.beta
  seed:
    type: categorical
    choices: [0, 1, 2]
    override: seed
report:
  group_by: beta
  name: ablation_beta
  dir: reports
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou,
            test/unseen_iou, test/surface_ratio]
  margins: false                      # true: each group's seeds' margins against their ensemble's
