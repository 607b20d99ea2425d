# The seed set on foam: the foam models learn the dent late (the IcGAN's validation error
# breaks through after 5-7 epochs, the autoencoder's after 11-15 in the pipeline's runs), so
# 3 epochs would compare two flat boards. 16 epochs each, no time cap (~40 min on 2 cores).
#   python src/sweep.py sweep=seeds_foam
defaults:
  - seeds
  - _self_

experiment: foam
train_overrides: ["profile=cpu", "trainer.max_epochs=16", "trainer.max_time=null"]
