# @package _global_
# The default profile: the compact model on CPU (`make repro` on a 2-core machine).
defaults:
  - override /model: compact
  - override /trainer: cpu
