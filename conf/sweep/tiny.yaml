# A few-trial TPE sweep on a tiny train profile (16³ grid, small nets, 2 epochs): a smoke test
# of the whole sweep path in a minute. It reads data/datasets/tiny, which
#   python src/simulate.py dataset=tiny out=data/datasets/tiny
# writes; point it elsewhere with sweep.train_overrides (the list replaces this one).
defaults:
  - base
  - _self_

name: tiny
experiment: bridge
study_name: tiny
n_trials: 3
timeout_s: 600
pruner:
  kind: median
  n_startup_trials: 1
  n_warmup_steps: 0
test_metrics: false
train_overrides:
  - data.path=data/datasets/tiny
  - model.resolution=16
  - model.generator.channels=[8,16]
  - model.generator.latent_dim=32
  - model.critic.channels=[8,16]
  - trainer=cpu
  - trainer.max_epochs=2
  - trainer.threads=1
  - data.batch_size=4
  - image_every_n_epochs=0
params:
  alpha:
    type: float
    low: 0.5
    high: 0.95
    override: loss.alpha
  lr:
    type: float
    low: 1.0e-4
    high: 1.0e-3
    log: true
    override: optim.lr
