# Scenario 3 (paper §IV-C): plywood bridges of nine lengths, load at mid-span. Train/val on the
# seven lengths 0.8, 0.85, 0.95, 1.0, 1.1, 1.25, 1.3 m; test on the unseen 0.9 and 1.2 m.
# 8 mm plywood: the robot with payload sags 1.5 cm at 0.8 m .. 6.4 cm at 1.3 m (0.7-2.9 voxels
# of the paper's 2.2 cm grid).
name: generalisation
scene: bridge
n_samples: 160
materials: [plywood]
body:
  length_m: [0.8, 0.85, 0.9, 0.95, 1.0, 1.1, 1.2, 1.25, 1.3]
  width_m: 0.3
  thickness_m: 0.008
load:
  force_n: [40.0, 130.0]
  load_position_m: midspan
  patch_m: [0.04, 0.23]
test_length_m: [0.9, 1.2]
# the paper's test cases: robot without and with payload on the held-out lengths
cases:
  split: test
  length_m: [0.9, 1.2]
  payload_kg: [0.0, 5.0]
  load_position_m: [midspan]
val_fraction: 0.15
test_fraction: 0.0
grid:
  resolution: 64
  origin_m: [-0.05, -0.7095, -0.7095]
  pitch_m: 0.022
truncation_voxels: 3.0
camera:
  offset_m: [0.0, -1.5, 0.7]
  target_offset_m: [0.0, 0.0, 0.0]
  width_px: 320
  height_px: 240
noise:
  enabled: true
  quantisation_m: 0.001
# off by default so the same seed gives byte-identical datasets; benchmarks/bench_fem.py times the FEM
record_timings: false
samples_per_shard: 64
