# The paper's / authors' sizes (docs/architecture.md): 64/128/256/512 channels, stride-1 4^3 convs with
# 2^3 max-pool, latent 5000, occupancy output. ~360 M parameters: a GPU model.
name: paper
resolution: 64
generator:
  channels: [64, 128, 256, 512]
  latent_dim: 5000
  downsampling: maxpool
  tsdf_head: false
  truncation_voxels: 3.0
  negative_slope: 0.2
  # the paper's decoder sees the condition only through the latent, and no coordinates
  decoder_condition: false
  decoder_coordinates: false
  head_kernel: 4
critic:
  channels: [64, 128, 256, 512]
  condition_layer: 1
  negative_slope: 0.2
  input_pool: 1
