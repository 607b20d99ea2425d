# How much the critic is worth: the weight beta of the autoencoder term in the generator's loss
# (beta = 1: the autoencoder term alone, no critic) × 3 seeds on the bridge, today's defaults
# otherwise, no pruning. Each trial trains as the pipeline trains the bridge IcGAN (params.yaml
# `experiments.bridge`): a fine-tune of the pipeline's bridge autoencoder (models/bridge_ae, so
# run `dvc repro` first), 8 epochs at optim=finetune. Equal epochs, never a wall-clock cap:
# under a cap the critic-free beta = 1 would get ~2x the steps and the comparison would measure
# speed, not the adversarial term. The aggregate (mean ± std over seeds, and a bootstrap
# interval over seeds × test samples for each comparison with the winner) goes to
# reports/ablation_beta.{json,md,png} and onto the study's parent MLflow run. On a GPU:
#   python src/sweep.py sweep=beta_ablation 'sweep.train_overrides=[profile=gpu,trainer.max_epochs=30]'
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
# monitor.initial_margin=null: the export is the fine-tune's best trained epoch, never the
# autoencoder it started from (the pipeline keeps the autoencoder unless an epoch beats it by
# 5 %, which would hide the difference this ablation measures behind that rule).
train_overrides: ["profile=cpu", "trainer.max_epochs=8", "trainer.max_time=null",
                  "init_from=models/bridge_ae/generator.pt", "optim=finetune",
                  "monitor.initial_margin=null"]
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
  history: reports/history/ablation_beta_short.md
