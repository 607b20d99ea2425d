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

  train:
    foreach: ${experiments}
    do:
      cmd: >-
        python src/train.py +experiment=${item.experiment} profile=${profile}
        experiment_name=${key} loss=${item.loss} seed=${seed}
        trainer.max_epochs=${item.max_epochs} ${item.overrides}
        paths.model_dir=models/${key} logger.move_best_alias=true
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
        - experiments.${key}
      outs:
        - models/${key}

  evaluate:
    foreach: ${evaluations}
    do:
      cmd: >-
        python src/evaluate.py +experiment=${key} profile=${profile}
        ${item.overrides}
        paths.model_dir=models/${key} evaluate.out_dir=reports/eval/${key}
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

  report:
    cmd: python src/report.py --out reports/summary.md --profile ${profile}
    deps:
      - src/report.py
      - src/defonet/evaluation/report.py
      - src/defonet/evaluation/markdown.py
      - reports/eval/bridge/metrics.json
      - reports/eval/foam/metrics.json
      - reports/eval/generalisation/metrics.json
    params:
      - profile
    outs:
      - reports/summary.md:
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
  # The rendered figures too, so `dvc plots show` (and `dvc plots diff` across commits or
  # `dvc exp` runs) puts them beside the curves.
  - reports/eval/bridge/plots/profiles.png
  - reports/eval/foam/plots/profiles.png
  - reports/eval/generalisation/plots/profiles.png
  - reports/eval/bridge/plots/training_curves.png
  - reports/eval/foam/plots/training_curves.png
  - reports/eval/generalisation/plots/training_curves.png
