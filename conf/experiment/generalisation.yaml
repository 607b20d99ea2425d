# @package _global_
# Paper scenario: generalisation. python src/train.py +experiment=generalisation
# CPU budget (DESIGN §7): compact model, the fast optimiser schedule, ~12 epochs; the wall-clock
# cap only bites on a slower machine (a capped run is not bit-reproducible; it says so in its log).
defaults:
  - override /optim: fast

experiment_name: generalisation
scenario: generalisation
data:
  path: data/datasets/generalisation
trainer:
  max_epochs: 12
  max_time: "00:00:06:00"
