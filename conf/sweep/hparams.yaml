# Hyper-parameter search (seeded TPE, median pruning on the validation deflection error).
# Each entry of `params` names the Optuna parameter; `override` is the train-config key (or config
# group) it sets. Kinds: float/int (low, high, optional log, step) or categorical (choices).
defaults:
  - base
  - _self_

name: hparams
experiment: bridge                    # the train experiment every trial starts from (+experiment=)
sampler: tpe                          # tpe | random | grid
n_trials: 20
pruner:
  kind: median                        # median | none
  n_startup_trials: 3
  n_warmup_steps: 1                   # epochs reported before a trial may be pruned
test_metrics: false
train_overrides: []                   # fixed for every trial, e.g. [trainer.max_epochs=10]
params:
  alpha:
    type: float
    low: 0.5
    high: 0.97
    override: loss.alpha
  beta:
    type: float
    low: 0.5
    high: 1.0
    override: loss.beta
  gp_lambda:
    type: float
    low: 1.0
    high: 30.0
    log: true
    override: loss.gp_lambda
  lr_initial:                         # the first epochs' rate (paper: 5e-4) ...
    type: float
    low: 1.0e-4
    high: 3.0e-3
    log: true
    override: optim.lr_initial
  lr:                                 # ... and the rate after them (paper: 1e-4)
    type: float
    low: 1.0e-5
    high: 1.0e-3
    log: true
    override: optim.lr
  latent_dim:
    type: categorical
    choices: [64, 128, 256, 512]
    override: model.generator.latent_dim
  condition:
    type: categorical
    choices: [onehot, binary, continuous, hat]
    override: condition
