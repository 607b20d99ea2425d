# A one-hot without the binning: `bins` hat functions (piecewise-linear interpolation between
# evenly spaced nodes over the training range) per continuous field, one-hot per categorical.
kind: hat
bins: 16
bits: {}
# per-field encodings other than `kind` (field name -> kind), e.g. a plank's modulus
# and thickness continuous beside hat loads (conf/experiment/planks.yaml)
kinds: {}
