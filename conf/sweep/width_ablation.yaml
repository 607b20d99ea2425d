# How narrow the full-resolution levels may be (for the ≤ 10 ms fp32 goal on AVX2 CPUs). The first
# encoder level's width is also the 32³ decoder level's and the 64³ head's input, the levels
# that take most of a CPU prediction (docs/architecture.md). The slim widths against narrower
# first levels × 5 seeds on the bridge, each an autoencoder at equal epochs (no wall-clock
# cap: a narrower model would get more epochs and the comparison would measure speed), no
# pruning. The aggregate (mean ± std over seeds, and a bootstrap interval over
# seeds × test samples for each comparison with the winner) goes to
# reports/ablation_width.{json,md,png} and onto the study's parent MLflow run.
defaults:
  - base
  - _self_

name: width_ablation
experiment: bridge
sampler: grid
n_trials: null                        # null: the whole grid (widths × seeds)
pruner:
  kind: none
test_metrics: true                    # evaluate each trial's generator.pt on the test split
# Each width trained to the bridge autoencoder's budget (params.yaml: 24 epochs, where it
# reaches its plateau), so the comparison is between converged models, not early curves.
train_overrides: ["profile=cpu", "loss=autoencoder", "trainer.max_epochs=24",
                  "trainer.max_time=null"]
params:
  channels:
    type: categorical
    choices: ["[8,16,32,64]", "[4,8,32,64]"]
    override: model.generator.channels
  seed:
    type: categorical
    choices: [0, 1, 2, 3, 4]
    override: seed
report:
  group_by: channels
  name: ablation_width
  dir: reports
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou,
            test/unseen_iou, test/surface_ratio]
  margins: false
  history: null                       # a markdown file appended as an earlier run
