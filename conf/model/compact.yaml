# The wider CPU model (the default until slim, conf/model/slim.yaml, did as well in 5-minute
# trainings at a quarter of the FLOPs): strided encoder convs (2.6x faster than max-pool on CPU, docs/architecture.md), small
# channels and latent, TSDF head on so sub-voxel deflections are resolvable, and the condition
# and the voxel coordinates fed to every decoder level (models.generator: in a 6-minute CPU
# training they cut the bridge validation error from 0.43 to 0.30 voxel at batch 2).
name: compact
resolution: 64
generator:
  channels: [16, 32, 64, 128]
  latent_dim: 256
  downsampling: strided
  tsdf_head: true
  truncation_voxels: 3.0
  negative_slope: 0.2
  decoder_condition: true
  decoder_coordinates: true
  # The 64³ level's transposed-conv kernel: 4 as in the paper (overlapping, ~half of a CPU
  # forward: oneDNN runs a 2-channel output poorly), or 2 (no overlap, 8x fewer FLOPs there).
  head_kernel: 4
critic:
  # Half the generator's widths: the critic's step (3 passes + the gradient penalty's double
  # backward) otherwise costs 2.5x the generator's on CPU; as a regulariser it needs less.
  channels: [8, 16, 32, 64]
  # 0 = with the input, k = after the k-th conv; the paper's choice is the second layer (1).
  condition_layer: 1
  negative_slope: 0.2
  # Average-pool the (input, output) pair by this factor before scoring: 2 = a 32³ critic,
  # 1/8 of its FLOPs (benchmarks/bench_train.py); 1 = the full 64³ grid, the paper's.
  input_pool: 1
