# The critic-condition-layer ablation (every valid layer × 3 seeds on the bridge dataset).
# Fifteen trainings do not fit the default CPU budget, so it lives outside the default target:
#   dvc repro sweeps/dvc.yaml
stages:
  ablation_condition_layer:
    wdir: ..
    cmd: python src/sweep.py sweep=condition_layer_ablation
    deps:
      - src/sweep.py
      - src/defonet/sweeps
      - src/defonet/training.py
      - src/defonet/models
      - src/defonet/data
      - conf/sweep.yaml
      - conf/sweep
      - conf/train.yaml
      - conf/model
      - conf/loss
      - data/datasets/bridge
    outs:
      - reports/ablation_condition_layer.md:
          cache: false
      - reports/ablation_condition_layer.png
    metrics:
      - reports/ablation_condition_layer.json:
          cache: false
