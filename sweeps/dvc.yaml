# The ablations: the critic's condition layer (every valid layer × 3 seeds), the loss weight
# beta (4 values × 3 seeds), the first levels' width (2 × 5 seeds) and the narrower network
# distilled from the pipeline's model (2 × 5 seeds), all on the bridge dataset. Fifteen, twelve,
# ten and ten trainings do not fit the default CPU budget, so they live outside the default
# target:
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

  # How much the critic is worth: beta in {0.9, 0.95, 0.99, 1.0} × 3 seeds on the bridge, 3
  # epochs each (equal epochs, not equal time: the critic-free beta = 1 runs ~3x faster).
  ablation_beta:
    wdir: ..
    cmd: python src/sweep.py sweep=beta_ablation
    deps:
      - src/sweep.py
      - src/defonet/sweeps
      - src/defonet/evaluation/significance.py
      - src/defonet/evaluation/metrics.py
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
      - reports/ablation_beta.md:
          cache: false
      - reports/ablation_beta.png
    metrics:
      - reports/ablation_beta.json:
          cache: false

  # How narrow the full-resolution levels may be: the slim widths against a first level of 4
  # channels (and 8 at 16³) × 5 seeds on the bridge, 6 epochs each (equal epochs).
  ablation_width:
    wdir: ..
    cmd: python src/sweep.py sweep=width_ablation
    deps:
      - src/sweep.py
      - src/defonet/sweeps
      - src/defonet/evaluation/significance.py
      - src/defonet/evaluation/metrics.py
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
      - reports/ablation_width.md:
          cache: false
      - reports/ablation_width.png
    metrics:
      - reports/ablation_width.json:
          cache: false

  # The narrower network again, now distilled from the pipeline's bridge IcGAN (the teacher,
  # a dependency) at two weights × the same 5 seeds and 6 epochs.
  ablation_distill:
    wdir: ..
    cmd: python src/sweep.py sweep=distill_ablation
    deps:
      - src/sweep.py
      - src/defonet/sweeps
      - src/defonet/evaluation/significance.py
      - src/defonet/evaluation/metrics.py
      - src/defonet/training.py
      - src/defonet/models
      - src/defonet/data
      - conf/sweep.yaml
      - conf/sweep
      - conf/train.yaml
      - conf/model
      - conf/loss
      - conf/distill
      - data/datasets/bridge
      - models/bridge
    outs:
      - reports/ablation_distill.md:
          cache: false
      - reports/ablation_distill.png
    metrics:
      - reports/ablation_distill.json:
          cache: false

  # IcGAN (beta 0.95) against the autoencoder alone (beta 1.0) over 3 seeds, per experiment
  # (3 epochs each; foam, which needs more, is its own stage below).
  seeds:
    foreach: [bridge, generalisation]
    do:
      wdir: ..
      cmd: python src/sweep.py sweep=seeds sweep.experiment=${item}
      deps:
        - src/sweep.py
        - src/defonet/sweeps
        - src/defonet/evaluation/significance.py
        - src/defonet/training.py
        - src/defonet/models
        - src/defonet/data
        - conf/sweep.yaml
        - conf/sweep
        - conf/train.yaml
        - conf/model
        - conf/loss
        - conf/experiment/${item}.yaml
        - data/datasets/${item}
      outs:
        - reports/seeds_${item}.md:
            cache: false
        - reports/seeds_${item}.png
      metrics:
        - reports/seeds_${item}.json:
            cache: false

  # The same on foam, at 16 epochs (conf/sweep/seeds_foam.yaml says why).
  seeds_foam:
    wdir: ..
    cmd: python src/sweep.py sweep=seeds_foam
    deps:
      - src/sweep.py
      - src/defonet/sweeps
      - src/defonet/evaluation/significance.py
      - src/defonet/training.py
      - src/defonet/models
      - src/defonet/data
      - conf/sweep.yaml
      - conf/sweep
      - conf/train.yaml
      - conf/model
      - conf/loss
      - conf/experiment/foam.yaml
      - data/datasets/foam
    outs:
      - reports/seeds_foam.md:
          cache: false
      - reports/seeds_foam.png
    metrics:
      - reports/seeds_foam.json:
          cache: false
