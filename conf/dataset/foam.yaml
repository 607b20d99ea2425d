# Scenario 2 (paper §IV-B): a soft foam board on a rigid floor under one wheel of a Turtlebot 2.
# Soft PU foam (60 kPa) 8 cm thick: loaded (5 kg payload) the castor sinks 2.3 cm and the side
# wheel 1.6 cm (> 1.5 cm clearance → obstacle); unloaded 1.3 / 0.9 cm (crossable).
# Caveat: local strains under the wheel exceed the ~20 % linear-elastic range (FEM max |strain|
# 0.66 / 1.18 under the castor unloaded / loaded, 0.28 / 0.50 under the side wheel); sinks are
# linear-elastic estimates. Each sample's meta records max_strain; the summary counts them.
name: foam
scene: foam
n_samples: 100
materials: [pu_foam_soft, pu_foam_firm]
wheels: [castor, side]
body:
  length_m: 0.4
  width_m: 0.4
  thickness_m: 0.08
load:
  force_n: [5.0, 30.0]
  load_position_m: [0.12, 0.28]
cases:
  split: test
  materials: [pu_foam_soft]
  payload_kg: [0.0, 5.0]
  load_position_m: [0.2]
val_fraction: 0.15
test_fraction: 0.15
grid:
  resolution: 64
  origin_m: [-0.008, -0.208, -0.2096]
  pitch_m: 0.0065
truncation_voxels: 3.0
# (almost) top-down view of the board
camera:
  offset_m: [0.0, -0.35, 0.6]
  target_offset_m: [0.0, 0.0, 0.0]
  width_px: 320
  height_px: 240
noise:
  enabled: true
  quantisation_m: 0.001
# off by default so the same seed gives byte-identical datasets; benchmarks/bench_fem.py times the FEM
record_timings: false
samples_per_shard: 64
