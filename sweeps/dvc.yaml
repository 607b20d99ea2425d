# The ablations: the critic's condition layer (every valid layer × 3 seeds) and the loss weight
# beta (4 values × 3 seeds), each trial a fine-tune of the pipeline's bridge autoencoder at the
# pipeline's budget; the first levels' width (2 × 5 seeds) and the narrower network distilled
# from the pipeline's model (2 × 5 seeds), on the bridge dataset; and the seed sets, 5 seeds of
# the pipeline's autoencoder-then-IcGAN per paper experiment. They train for hours on 2 cores,
# so they live outside the default target (run `dvc repro` first: they read its models):
#   dvc repro sweeps/dvc.yaml
# The seed sets train each experiment at the pipeline's budgets, read from its params.yaml.
# Every stage runs its study with sweep.resume=restart: a study its trials trained with other
# code or data is begun again (a stage rerun never reports stale trials); a killed stage resumes.
vars:
  - ../params.yaml:autoencoders,experiments
stages:
  ablation_condition_layer:
    wdir: ..
    cmd: python src/sweep.py sweep=condition_layer_ablation sweep.resume=restart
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
      - models/bridge_ae
      - reports/history
    outs:
      - reports/ablation_condition_layer.md:
          cache: false
      - reports/ablation_condition_layer.png
    metrics:
      - reports/ablation_condition_layer.json:
          cache: false

  # How much the critic is worth: beta in {0.9, 0.95, 0.99, 1.0} × 3 seeds on the bridge, each
  # the pipeline's 8-epoch fine-tune (equal epochs, not equal time: beta = 1 has no critic).
  ablation_beta:
    wdir: ..
    cmd: python src/sweep.py sweep=beta_ablation sweep.resume=restart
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
      - models/bridge_ae
      - reports/history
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
    cmd: python src/sweep.py sweep=width_ablation sweep.resume=restart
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
    cmd: python src/sweep.py sweep=distill_ablation sweep.resume=restart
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

  # The pipeline's IcGAN against its autoencoder over 5 seeds, per paper experiment: each seed
  # trains the autoencoder and fine-tunes the IcGAN from it for the epochs dvc.yaml gives them.
  seeds:
    foreach:
      bridge:
        autoencoder_epochs: ${autoencoders.bridge_ae.max_epochs}
        icgan_epochs: ${experiments.bridge.max_epochs}
      foam:
        autoencoder_epochs: ${autoencoders.foam_ae.max_epochs}
        icgan_epochs: ${experiments.foam.max_epochs}
      generalisation:
        autoencoder_epochs: ${autoencoders.generalisation_ae.max_epochs}
        icgan_epochs: ${experiments.generalisation.max_epochs}
    do:
      wdir: ..
      cmd: >-
        python src/sweep.py sweep=seeds sweep.experiment=${key} sweep.resume=restart
        "sweep.chain.autoencoder=['loss=autoencoder','trainer.max_epochs=${item.autoencoder_epochs}']"
        "sweep.chain.icgan=['loss=icgan','optim=finetune','trainer.max_epochs=${item.icgan_epochs}']"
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
        - conf/experiment/${key}.yaml
        - data/datasets/${key}
      outs:
        - reports/seeds_${key}.md:
            cache: false
        - reports/seeds_${key}.png
      metrics:
        - reports/seeds_${key}.json:
            cache: false

  # The paper's claims beside what the reports above found: reports/claims.json and the
  # README's claims table (rewritten, not an output, as the report stage does with its results).
  claims:
    wdir: ..
    cmd: python src/claims.py --readme README.md
    deps:
      - src/claims.py
      - src/defonet/sweeps/claims.py
      - src/defonet/evaluation/results.py
      - reports/ablation_condition_layer.json
      - reports/ablation_beta.json
      - reports/seeds_bridge.json
      - reports/seeds_foam.json
      - reports/seeds_generalisation.json
    metrics:
      - reports/claims.json:
          cache: false
