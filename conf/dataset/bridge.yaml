# Scenario 1 (paper §IV-A): a 0.6 m simply supported plank bridge, plywood or aluminium.
# Dimensions chosen so the paper's outcome holds under a Turtlebot 2 (6.3 kg) ± 5 kg payload,
# with margin on both sides of the 1.5 cm clearance: plywood 5.5 mm sags 1.15 cm unloaded and
# 2.07 cm loaded at 30 cm (FEM), aluminium 5 mm 0.13 / 0.23 cm. (6 mm plywood put the loaded
# case at 1.59 cm, 0.09 voxel over the clearance: a coin toss for any learned model.)
# Random training loads 20-300 N spread deflections over 0-4 voxels of the 1 cm grid.
name: bridge
scene: bridge
n_samples: 248
materials: [plywood, aluminium]
body:
  length_m: 0.6
  width_m: 0.3
  thickness_m: {plywood: 0.0055, aluminium: 0.005}
load:
  force_n: [20.0, 300.0]
  load_position_m: [0.05, 0.55]
  # the robot's side-wheel axle line: 4 cm along the span, 23 cm across (defonet.physics.loads)
  patch_m: [0.04, 0.23]
# Table I: both materials × payload 0/5 kg × positions 10/20/30 cm, always in the test split,
# 5 draws of each (a cell's RMSE is over 5 samples): the robot stops within ±1 cm of its mark,
# and every draw has its own depth noise.
cases:
  split: test
  payload_kg: [0.0, 5.0]
  load_position_m: [0.1, 0.2, 0.3]
  draws: 5
  position_jitter_m: 0.01
val_fraction: 0.15
test_fraction: 0.15
# 64³ voxels of 1 cm; origin offset by a quarter voxel so no face lies on a voxel plane.
grid:
  resolution: 64
  origin_m: [-0.0225, -0.3225, -0.3225]
  pitch_m: 0.01
truncation_voxels: 3.0
# side view, as in the paper: relative to the centre of the top face, looking at it
camera:
  offset_m: [0.0, -0.9, 0.45]
  target_offset_m: [0.0, 0.0, 0.0]
  width_px: 320
  height_px: 240
noise:
  enabled: true
  quantisation_m: 0.001
# off by default so the same seed gives byte-identical datasets; benchmarks/bench_fem.py times the FEM
record_timings: false
samples_per_shard: 64
