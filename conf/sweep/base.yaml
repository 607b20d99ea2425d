# Every sweep setting with its default; the search spaces in this folder extend it
# (`defaults: [base, _self_]`) and set only what differs. Not a sweep on its own (no params).
name: base
experiment: bridge                    # the train experiment every trial starts from (+experiment=)
study_name: ${.name}-${.experiment}
storage: sqlite:///optuna.db          # any SQLAlchemy URL (postgresql://, mysql://) for many hosts,
                                      #   or journal:<file> (Optuna journal, one host, no database)
sampler: tpe                          # tpe | random | grid
seed: 0
n_trials: 10
timeout_s: null                       # no new trial starts after this many seconds (per worker)
direction: minimize
metric: val/deflection_error_vox
pruner:
  kind: median                        # median | none
  n_startup_trials: 3
  n_warmup_steps: 1                   # epochs reported before a trial may be pruned
output_dir: outputs/sweeps            # each trial's generator.pt, and best_config.yaml per study
keep_checkpoints: false               # true: a finished trial also keeps lightning/{best,last}.ckpt
                                      #   (2 x ~46 MB for slim; no trial resumes from them)
register_models: false                # true: every trial's generator becomes a version of
                                      #   defonet-<experiment> and may take its @best alias
tracking_uri: null                    # null: the train config's logger.tracking_uri
mlflow_experiment: null               # null: the train config's MLflow experiment
test_metrics: false                   # also evaluate each trial's generator.pt on the test split
train_config: train                   # conf/<train_config>.yaml is what trials compose
train_conf_dir: null                  # null: the project's conf/ folder
train_overrides: []                   # fixed for every trial, e.g. [trainer.max_epochs=10]
train_fn: defonet.training:train      # module:function with train()'s signature
evaluate_fn: defonet.sweeps.testeval:evaluate_test_split
heartbeat_interval_s: 30              # Optuna heartbeat: a dead worker's trial fails after
grace_period_s: 120                   #   grace_period_s and is retried with the same params
max_retry: 2
resume: check                         # check: refuse to join a study whose search space,
                                      #   trial config, code or dataset differs; force: join it
                                      #   anyway; restart: delete it and begin again (DVC stages)
params: {}
# Trainings a trial runs in turn, each after the first fine-tuned from the one before
# (init_from its generator.pt), e.g. the pipeline's autoencoder then its IcGAN; each link trains
# into <trial folder>/<link>, is scored on its own, and `report.group_by: chain` compares them.
chain: {}
report: null
