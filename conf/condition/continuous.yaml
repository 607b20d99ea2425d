# Min-max scaled physical values in [0, 1] + a one-hot per categorical field (authors' code).
kind: continuous
bins: null
bits: {}
# per-field encodings other than `kind` (field name -> kind), e.g. a plank's modulus
# and thickness continuous beside hat loads (conf/experiment/planks.yaml)
kinds: {}
