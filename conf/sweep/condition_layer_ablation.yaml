# Ablation of where the critic takes the condition (paper §III-B found the second layer best):
# every valid layer × 3 seeds on a grid, everything else fixed, no pruning (every seed counts).
# The aggregate (mean ± std over seeds of the val and test metrics per layer) goes to
# reports/ablation_condition_layer.{json,md,png} and onto the study's parent MLflow run.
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
# The CPU profile at the experiment's fixed epoch budget (never a wall-clock cap: equal steps for
# every layer). On a GPU:
#   python src/sweep.py sweep=condition_layer_ablation 'sweep.train_overrides=[profile=gpu]'
train_overrides: ["profile=cpu", "trainer.max_epochs=12", "trainer.max_time=null"]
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
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou]
  margins: false                      # true: each group's seeds' margins against their ensemble's
