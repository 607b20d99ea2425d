# COMSOL regular-grid text export of a parametric sweep: header lines, then rows
# "x y z v1 v2 ...", one value column per sweep value, NaN outside the body.
name: comsol
conditions: ???            # CSV (header row) or YAML: one row per sample column; optional name, split
undeformed_column: null    # 0-based value column holding the undeformed body, or
undeformed_path: null      # a separate export of the undeformed body (its column undeformed_column or 0)
header_lines: 9            # null: skip every leading line starting with %
expect_resolution: 64      # null accepts any cubic grid
truncation_voxels: 3.0
val_fraction: 0.1          # splits by seed when the conditions have no split column
test_fraction: 0.2
seed: 0
