# The adversarial fine-tune of a trained autoencoder (`init_from`, what the pipeline's IcGANs
# train): the generator starts converged on L_AE, so it starts at a small rate (the fast
# schedule's 2e-3 first epoch throws a converged network off its minimum) and lowers it to
# zero over the run, while the critic, trained from scratch, keeps the WGAN-GP rate. Measured
# (seed 0): at a constant 2e-4 the generalisation fine-tune's validation error drifted from its
# autoencoder's 0.054 to 0.090 voxel by epoch 8 and the foam IcGAN's test error ended 0.14 voxel
# above its autoencoder's; falling, 0.079 and 0.04. The average tracks the fine-tuned weights
# over ~50 steps.
defaults:
  - fast
  - _self_

lr_initial: 2.0e-4
lr_initial_epochs: 0
lr: 2.0e-4
lr_anneal_fraction: 1.0
critic_lr: 1.0e-4
