# A handful of 16³ samples for tests and smoke runs (seconds, not minutes).
name: tiny
scene: bridge
n_samples: 6
materials: [plywood, aluminium]
body:
  length_m: 0.6
  width_m: 0.3
  thickness_m: {plywood: 0.006, aluminium: 0.005}
load:
  force_n: [100.0, 400.0]
  load_position_m: [0.1, 0.5]
  patch_m: [0.04, 0.23]
cases:
  split: test
  materials: [plywood]
  payload_kg: [5.0]
  load_position_m: [0.3]
val_fraction: 0.2
test_fraction: 0.2
grid:
  resolution: 16
  origin_m: [-0.0575, -0.3525, -0.3525]
  pitch_m: 0.045
truncation_voxels: 3.0
camera:
  offset_m: [0.0, -0.9, 0.45]
  target_offset_m: [0.0, 0.0, 0.0]
  width_px: 160
  height_px: 120
noise:
  enabled: true
  quantisation_m: 0.001
# off, so two runs give byte-identical folders
record_timings: false
samples_per_shard: 4
