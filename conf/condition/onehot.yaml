# Each continuous field discretised into `bins` equal bins of its training range, one-hot.
kind: onehot
bins: 8
bits: {}
