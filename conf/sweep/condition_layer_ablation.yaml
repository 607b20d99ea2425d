# Ablation of where the critic takes the condition (paper §III-B found the second layer best):
# every valid layer × 3 seeds on a grid, everything else fixed, no pruning (every seed counts).
# Each trial trains as the pipeline trains the bridge IcGAN (params.yaml `experiments.bridge`):
# an adversarial fine-tune of the pipeline's bridge autoencoder (models/bridge_ae, so run
# `dvc repro` first), 8 epochs at optim=finetune, no wall-clock cap. Only the critic, which
# starts afresh in every trial, sees the layer; the seed draws its initial weights and the batch
# order. The aggregate (mean ± std over seeds of the val and test metrics per layer, bootstrap
# intervals over seeds × test samples) goes to reports/ablation_condition_layer.{json,md,png}
# and onto the study's parent MLflow run. On a GPU, the paper-size model from scratch:
#   python src/sweep.py sweep=condition_layer_ablation 'sweep.train_overrides=[profile=gpu]'
defaults:
  - base
  - _self_

name: condition_layer_ablation
experiment: bridge
sampler: grid
n_trials: null                        # null: the whole grid (layers × seeds)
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
  condition_layer:
    type: categorical
    choices: critic_layers            # 0 .. len(model.critic.channels), from the composed config
    override: model.critic.condition_layer
  seed:
    type: categorical
    choices: [0, 1, 2]
    override: seed
report:
  group_by: condition_layer
  name: ablation_condition_layer
  dir: reports
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou,
            test/unseen_iou, test/surface_ratio]
  margins: false                      # true: each group's seeds' margins against their ensemble's
  history: reports/history/ablation_condition_layer_short.md
