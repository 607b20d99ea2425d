# The adversarial fine-tune of a trained autoencoder (`init_from`, what the pipeline's IcGANs
# train): the generator starts converged on L_AE, so it keeps a small constant rate (the fast
# schedule's 2e-3 first epoch throws a converged network off its minimum) while the critic,
# trained from scratch, keeps the WGAN-GP rate. The average tracks the fine-tuned weights over
# ~50 steps.
defaults:
  - fast
  - _self_

lr_initial: 2.0e-4
lr_initial_epochs: 0
lr: 2.0e-4
critic_lr: 1.0e-4
