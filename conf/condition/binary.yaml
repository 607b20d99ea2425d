# The paper's layout: binary representation of the discretised values (2**bits levels each).
kind: binary
bins: null
bits:
  force_n: 2
  load_position_m: 7
  material: 2
# per-field encodings other than `kind` (field name -> kind), e.g. a plank's modulus
# and thickness continuous beside hat loads (conf/experiment/planks.yaml)
kinds: {}
