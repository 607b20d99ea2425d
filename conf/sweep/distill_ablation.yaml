# Can a narrower student keep the default model's accuracy when it learns from it? The width
# ablation's 4/8/32/64 network (21 % faster on a 2-core AVX2 EPYC, not as accurate trained
# alone) distilled from the pipeline's bridge IcGAN (`+distill=student`, conf/distill)
# at two weights of the teacher's term × the same 5 seeds and epochs (equal epochs, no cap,
# no pruning), so its groups sit beside reports/ablation_width.md's. The aggregate goes to
# reports/ablation_distill.{json,md,png} and onto the study's parent MLflow run.
defaults:
  - base
  - _self_

name: distill_ablation
experiment: bridge
sampler: grid
n_trials: null                        # null: the whole grid (weights × seeds)
pruner:
  kind: none
test_metrics: true                    # evaluate each trial's generator.pt on the test split
# The narrow student of sweep=width_ablation at its budget (the bridge autoencoder's, 24
# epochs), so its [4,8,32,64] group, the same seeds without a teacher, is the baseline.
train_overrides: ["profile=cpu", "loss=autoencoder", "trainer.max_epochs=24",
                  "trainer.max_time=null",
                  "model.generator.channels=[4,8,32,64]", "+distill=student",
                  "distill.teacher=models/bridge/generator.pt"]
params:
  distill_weight:
    type: categorical
    choices: [1.0, 4.0]
    override: distill.weight
  seed:
    type: categorical
    choices: [0, 1, 2, 3, 4]
    override: seed
report:
  group_by: distill_weight
  name: ablation_distill
  dir: reports
  metrics: [val/deflection_error_vox, val/iou, test/deflection_error_vox, test/iou,
            test/unseen_iou, test/surface_ratio]
  margins: false
  history: null                       # a markdown file appended as an earlier run
