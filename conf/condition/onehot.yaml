# Each continuous field discretised into `bins` equal bins of its training range, one-hot.
kind: onehot
bins: 8
bits: {}
# per-field encodings other than `kind` (field name -> kind), e.g. a plank's modulus
# and thickness continuous beside hat loads (conf/experiment/planks.yaml)
kinds: {}
