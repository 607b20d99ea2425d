# The CPU default (conf/profile/cpu.yaml): `compact` at half the channels (8/16/32/64), a
# quarter of the convolution FLOPs. In a 5-minute CPU training it gets 1.5x the epochs and
# scores as well or better; it predicts a 64³ grid in 12 ms fp32, 7.2 ms with `--precision bf16`
# on CPUs with AMX/AVX-512 bf16 (reports/benchmark.md, reports/predict_check.md).
defaults:
  - compact
  - _self_

name: slim
generator:
  channels: [8, 16, 32, 64]
critic:
  # The critic scores the pair average-pooled to 32³: the IcGAN step's critic passes and its
  # gradient penalty then cost ~1/8 of the FLOPs (IcGAN step 1.4x faster on a Zen 4 core,
  # benchmarks/bench_train.py). input_pool: 1 = the full 64³ grid, as compact and paper.
  input_pool: 2
