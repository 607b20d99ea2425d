# Root config of `python src/sweep.py sweep=NAME [overrides]` (an Optuna study driven directly).
# Pick a search space from conf/sweep/ and override any of its settings on the command line:
#   python src/sweep.py sweep=hparams sweep.n_trials=40 sweep.storage=postgresql://host/optuna
# Several workers share a study: start the same command with worker=0, worker=1, ... (each gets
# its own sampler seed) against one RDB storage; together they run sweep.n_trials trials.
defaults:
  - sweep: hparams
  - _self_

worker: 0
