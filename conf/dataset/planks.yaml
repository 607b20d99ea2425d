# Beyond the paper: any plank a robot meets. The bridge's 0.6 m simply supported plank and its
# loads, but every sample's plank is drawn: Young's modulus log-uniform over 2-210 GPa
# (polycarbonate to steel) and thickness 3-15 mm, and the model is conditioned on both in
# physical units instead of on a material name (docs/physics.md, "Planks").
name: planks
scene: bridge
n_samples: 400
# the named planks of the test split (below); drawn planks carry no material name
materials: [plywood, aluminium]
body:
  length_m: 0.6
  width_m: 0.3
  youngs_modulus_pa: [2.0e9, 210.0e9]
  thickness_m: [0.003, 0.015]
  # A drawn plank has no material class: 0.3, the usual ratio of wood panels, metals and the
  # middle of the polymers (0.25-0.37, defonet.physics.materials); the named planks keep theirs.
  poisson_ratio: 0.3
  # recorded with the drawn plank's material; the FEM carries the robot's load only, no self-weight
  density_kg_m3: 1000.0
load:
  force_n: [20.0, 300.0]
  load_position_m: [0.05, 0.55]
  # the robot's side-wheel axle line: 4 cm along the span, 23 cm across (defonet.physics.loads)
  patch_m: [0.04, 0.23]
# Draws outside the small-strain model's validity are rejected, counted (manifest provenance
# `rejected`) and replaced by the next draw (docs/physics.md says why these limits).
validity:
  # sag over a tenth of the span: past it the small-deflection beam (and the linear FEM) errs
  # by more than a few per cent, and the robot would be in a trough, not on a plank
  max_deflection_m: 0.06
  # peak bending strain: 1 %, the end of the linear range of the polymers and wood in the range
  max_bending_strain: 0.01
  # below a tenth of a voxel the grids cannot see the sag: such a sample teaches nothing
  min_deflection_voxels: 0.1
# A share of the draws are the paper's two planks (dataset.materials at their dataset.cases
# thickness, each with its own modulus and Poisson's ratio) under random loads: the model that
# reaches any plank then holds the boards a robot knows by name as tightly as the bridge model,
# which trains on nothing else. Drawn planks are rejected about half the time and named ones
# almost never, so 0.15 of the draws gives about a quarter of the kept training planks.
anchor_share: 0.15
# Bands of (E, t) that training never sees: every drawn plank inside one goes to test.
held_out:
  youngs_modulus_pa: [12.0e9, 25.0e9]
  thickness_m: [0.010, 0.012]
# The paper's two planks (conf/dataset/bridge.yaml) under its Table I loads, always in test,
# drawn as the bridge draws them (5 a cell, ±1 cm, own depth noise).
cases:
  split: test
  thickness_m: {plywood: 0.0055, aluminium: 0.005}
  payload_kg: [0.0, 5.0]
  load_position_m: [0.1, 0.2, 0.3]
  draws: 5
  position_jitter_m: 0.01
# With held-out bands the test split is the bands and the named planks; validation (and the
# calibrated margin) comes from the training bands.
val_fraction: 0.15
test_fraction: 0.0
# the bridge's 64³ grid of 1 cm voxels
grid:
  resolution: 64
  origin_m: [-0.0225, -0.3225, -0.3225]
  pitch_m: 0.01
truncation_voxels: 3.0
camera:
  offset_m: [0.0, -0.9, 0.45]
  target_offset_m: [0.0, 0.0, 0.0]
  width_px: 320
  height_px: 240
noise:
  enabled: true
  quantisation_m: 0.001
# off by default so the same seed gives byte-identical datasets
record_timings: false
samples_per_shard: 64
