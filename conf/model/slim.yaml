# The latency model: `compact` at half the channels (8/16/32/64), a quarter of the convolution
# FLOPs. For robots that predict often on a small CPU: `model=slim`, and `--precision bf16` at
# prediction time on CPUs with AMX/AVX-512 bf16 (reports/benchmark.md has its latency and
# reports/predict_check_slim.md its verdicts on unseen bridge scenes).
defaults:
  - compact
  - _self_

name: slim
generator:
  channels: [8, 16, 32, 64]
