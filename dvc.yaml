# simulate → train → evaluate → report. Values come from params.yaml; every stage is a thin
# Hydra entry script, so `dvc repro` runs exactly what a user can run by hand.
vars:
  - params.yaml

stages:
  simulate:
    foreach: ${datasets}
    do:
      cmd: >-
        python src/simulate.py dataset=${key} out=data/datasets/${key} seed=${seed}
        n_jobs=${n_jobs} n_samples=${item.n_samples} overwrite=true ${item.overrides}
      deps:
        - src/simulate.py
        - src/defonet/physics
        - src/defonet/geometry
        - src/defonet/data/dataset.py
        - src/defonet/data/simulate.py
        - src/defonet/data/foam_paths.py
        - conf/simulate.yaml
        - conf/dataset/${key}.yaml
      params:
        - seed
        - datasets.${key}
      outs:
        - data/datasets/${key}

  # Data made elsewhere (params.yaml `imports`, empty by default): the authors' TFRecords or a
  # COMSOL grid export, written in our dataset format where training looks for it.
  import:
    foreach: ${imports}
    do:
      cmd: >-
        python src/import_dataset.py source=${item.source} path=${item.path}
        out=data/datasets/${key} overwrite=true ${item.overrides}
      deps:
        - src/import_dataset.py
        - src/defonet/data/importers
        - src/defonet/data/dataset.py
        - conf/import_dataset.yaml
        - conf/source
        - ${item.path}
      params:
        - imports.${key}
      outs:
        - data/datasets/${key}

  # Each scenario's autoencoder (beta = 1): the evaluation's baseline and the IcGAN's start.
  train_autoencoder:
    foreach: ${autoencoders}
    do:
      cmd: >-
        python src/train.py +experiment=${item.experiment} profile=${profile}
        experiment_name=${key} loss=autoencoder seed=${seed}
        trainer.max_epochs=${item.max_epochs} trainer.max_time=null
        paths.model_dir=models/${key} logger.move_best_alias=true ${item.overrides}
      deps:
        - src/train.py
        - src/defonet/data
        - src/defonet/models
        - src/defonet/geometry
        - src/defonet/training.py
        - src/defonet/tracking
        - conf/train.yaml
        - conf/data
        - conf/model
        - conf/loss
        - conf/condition
        - conf/optim
        - conf/trainer
        - conf/profile
        - conf/experiment/${item.experiment}.yaml
        - data/datasets/${item.experiment}
      params:
        - profile
        - seed
        - autoencoders.${key}
      outs:
        - models/${key}

  # The IcGAN: an adversarial fine-tune of the scenario's autoencoder (init_from).
  train:
    foreach: ${experiments}
    do:
      cmd: >-
        python src/train.py +experiment=${item.experiment} profile=${profile}
        experiment_name=${key} loss=${item.loss} seed=${seed}
        init_from=models/${item.init_from}/generator.pt
        trainer.max_epochs=${item.max_epochs} trainer.max_time=null
        paths.model_dir=models/${key} logger.move_best_alias=true ${item.overrides}
      deps:
        - src/train.py
        - src/defonet/data
        - src/defonet/models
        - src/defonet/geometry
        - src/defonet/training.py
        - src/defonet/tracking
        - conf/train.yaml
        - conf/data
        - conf/model
        - conf/loss
        - conf/condition
        - conf/optim
        - conf/trainer
        - conf/profile
        - conf/experiment/${item.experiment}.yaml
        - data/datasets/${item.experiment}
        - models/${item.init_from}
      params:
        - profile
        - seed
        - experiments.${key}
      outs:
        - models/${key}

  evaluate:
    foreach: ${evaluations}
    do:
      cmd: >-
        python src/evaluate.py +experiment=${key} profile=${profile}
        evaluate.training_report_dir=reports/training
        paths.model_dir=models/${key} evaluate.out_dir=reports/eval/${key} ${item.overrides}
      deps:
        - src/evaluate.py
        - src/defonet/evaluation
        - src/defonet/geometry
        - src/defonet/physics
        - conf/evaluate.yaml
        - data/datasets/${key}
        - models/${key}
        - models/${key}_ae
      params:
        - profile
        - evaluations.${key}
      outs:
        - reports/eval/${key}/plots
        - reports/eval/${key}/per_sample.json
        - reports/eval/${key}/summary.md:
            cache: false
      metrics:
        - reports/eval/${key}/metrics.json:
            cache: false
        # Each model's identity and figures, committed: a rerun is checked against them.
        - reports/training/${key}.json:
            cache: false
        - reports/training/${key}_ae.json:
            cache: false

  report:
    # README.md's results table is rewritten from reports/results.json by this stage, but is
    # not an output: DVC deletes an output before its stage runs and would mark the stage
    # changed at every hand edit of the README. tests/test_docs.py checks the two agree.
    cmd: >-
      python src/report.py --out reports/summary.md --profile ${profile}
      --results reports/results.json --readme README.md
    deps:
      - src/report.py
      - src/defonet/evaluation/report.py
      - src/defonet/evaluation/markdown.py
      - src/defonet/evaluation/results.py
      - reports/eval/bridge/metrics.json
      - reports/eval/foam/metrics.json
      - reports/eval/generalisation/metrics.json
      - reports/eval/planks/metrics.json
    params:
      - profile
    outs:
      - reports/summary.md:
          cache: false
      - reports/results.json:
          cache: false

plots:
  - reports/eval/bridge/plots/profiles.csv:
      x: x_m
      y: [predicted_m, fem_m]
  - reports/eval/foam/plots/profiles.csv:
      x: x_m
      y: [predicted_m, fem_m]
  - reports/eval/generalisation/plots/profiles.csv:
      x: x_m
      y: [predicted_m, fem_m]
  - reports/eval/planks/plots/profiles.csv:
      x: x_m
      y: [predicted_m, fem_m]
  # The rendered figures too, so `dvc plots show` (and `dvc plots diff` across commits or
  # `dvc exp` runs) puts them beside the curves.
  - reports/eval/bridge/plots/profiles.png
  - reports/eval/foam/plots/profiles.png
  - reports/eval/generalisation/plots/profiles.png
  - reports/eval/planks/plots/profiles.png
  - reports/eval/bridge/plots/training_curves.png
  - reports/eval/foam/plots/training_curves.png
  - reports/eval/generalisation/plots/training_curves.png
  - reports/eval/planks/plots/training_curves.png
