# Scenario 2 (paper §IV-B): one wheel of a Turtlebot 2 pressed into a foam board on a rigid
# floor, "the deformation around the point of contact of each wheel separately": the grid, the
# depth view and the FEM block are centred on the wheel's contact point (docs/physics.md).
# Physics: a rigid wheel (physics.wheels: 76 mm × 20 mm tyre, 50 mm castor ball) in
# frictionless contact with hyperelastic foam (Ogden–Storåkers hyperfoam, finite strain),
# Newton with load stepping: each load path gives `forces_per_path` samples.
# The paper's cases, soft foam 8 cm thick, board centre (FEM): side wheel 1.25 / 1.94 cm
# unloaded / with 5 kg (the loaded side wheel is past the 1.5 cm clearance → obstacle), castor
# 0.73 / 1.07 cm.
name: foam
scene: foam
n_samples: 166
materials: [pu_foam_soft, pu_foam_firm]
wheels: [castor, side]
physics:
  # hyperelastic (finite-strain hyperfoam) | linear (small-strain Hooke, same contact)
  model: hyperelastic
board:
  length_m: 0.4
  width_m: 0.4
  thickness_m: [0.04, 0.10]
load:
  payload_kg: [0.0, 5.0]
  forces_per_path: 6
  # share of paths whose wheel stands near a board end (that edge then lies inside the grid)
  near_edge_fraction: 0.3
  edge_distance_m: [0.04, 0.065]
# The paper's cases (both wheels × payload 0 / 5 kg, soft foam, board centre): test split,
# 5 draws of each (a cell's sink RMSE is over 5 samples): the wheel stands within ±1 cm of the
# centre, and every draw has its own depth noise.
cases:
  split: test
  materials: [pu_foam_soft]
  thickness_m: 0.08
  payload_kg: [0.0, 5.0]
  draws: 5
  contact_jitter_m: 0.01
val_fraction: 0.15
test_fraction: 0.15
# FEM mesh: Hex1 bricks of 5 mm under the wheel (sink within ~1 % of a 4 mm mesh for the castor,
# ~3 % for the tyre), growing ×1.4 to 2 cm; a 9 cm half-window around the contact.
fem:
  window_m: 0.09
  fine_step_m: 0.005
  coarse_step_m: 0.02
  growth: 1.4
  fine_depth_m: 0.025
# 64³ voxels of 2.25 mm: a 14.4 cm cube around the contact, the contact column centred in x and
# y, the board's top 8.25 voxels below the grid's top (not on a voxel plane). The loaded
# castor's dent is ~5 voxels deep and ~20 across; the side wheel's ~9 deep.
grid:
  resolution: 64
  origin_m: [-0.070875, -0.070875, -0.1254375]
  pitch_m: 0.00225
truncation_voxels: 3.0
# The robot's Kinect looks down at where its wheel is about to stand, from behind and above.
camera:
  offset_m: [-0.45, -0.05, 0.45]
  target_offset_m: [0.0, 0.0, 0.0]
  width_px: 640
  height_px: 480
noise:
  enabled: true
  quantisation_m: 0.001
# off by default so the same seed gives byte-identical datasets; benchmarks/bench_fem.py times the FEM
record_timings: false
samples_per_shard: 64
