# Evaluation of one experiment: `python src/evaluate.py +experiment=bridge`.
# It composes the training tree (conf/train.yaml) first, so the data path and the grid are the
# ones the experiment was trained with; the model folder and the `evaluate` block are set here.
defaults:
  - train
  - _self_

paths:
  # The pipeline's model of the experiment (dvc.yaml's train stage writes it); a hand run's with
  # paths.model_dir=outputs/<experiment>/<date>/<time>. Under -m, a `train.py -m` sweep folder
  # (multirun/<experiment>/<date>/<time>) gives each job the model of the same overrides.
  model_dir: models/${experiment_name}

evaluate:
  split: test
  checkpoint: ${paths.model_dir}/generator.pt
  # The autoencoder-alone baseline (trained with loss.beta=1); skipped when the file is absent.
  autoencoder_checkpoint: models/${scenario}_ae/generator.pt
  # The report's folder: by hand, the run's own (run_dir: outputs/<experiment>/<date>/<time>);
  # the pipeline names its DVC-tracked reports/eval/<name>.
  out_dir: ${run_dir}
  # bridge | foam | generalisation; anything else is inferred from the samples' scene.
  scenario: ${scenario}
  # Robot ground clearance in m; null = the Turtlebot 2's (paper §IV-A, 15 mm; its one home is
  # defonet.physics.loads, which the CLI and the route planner read too).
  clearance_m: null
  batch_size: 8
  profile_cases: 12
  render_cases: 3
  # The profile name the report states: the composed profile's, unless $DEFONET_PROFILE names
  # another (a custom tree); null states the model and accelerator instead.
  profile: ${oc.env:DEFONET_PROFILE,${profile_name}}
  # The training run's store (null with logger=none: then $MLFLOW_TRACKING_URI or sqlite:///mlflow.db).
  tracking_uri: ${logger.tracking_uri}
