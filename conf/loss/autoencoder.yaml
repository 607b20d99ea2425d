# The autoencoder baseline: beta = 1 drops the critic entirely.
defaults:
  - icgan
  - _self_
name: autoencoder
beta: 1.0
