# Min-max scaled physical values in [0, 1] + a one-hot per categorical field (authors' code).
kind: continuous
bins: null
bits: {}
