# Data-parallel training on one machine's CPUs (gloo backend), or `num_nodes` of them.
# Unused-parameter detection: with loss.beta = 1 the critic takes no part in the step.
defaults:
  - cpu
  - _self_
devices: 2
strategy: ddp_find_unused_parameters_true
threads: 1
