# IcGAN losses (paper §III-C; defaults from the authors' code, docs/architecture.md).
name: icgan
# Weighted BCE: weight of occupied voxels (1 - alpha for empty ones).
alpha: 0.85
# Generator total = beta * L_AE + (1 - beta) * L_gan; beta = 1 is the plain autoencoder.
beta: 0.95
# L1 on the TSDF head (voxel units), added to L_AE when model.generator.tsdf_head is on.
tsdf_weight: 1.0
# Weight of the near-surface band (|TSDF| < truncation) in that L1, relative to the far field:
# the deflection is read there, and a 64³ grid is mostly far field.
tsdf_band_weight: 10.0
# Extra weight (on top of the band's) for the voxels the deformation moved (target TSDF differs
# from the undeformed one by > 0.05 voxel); 1 = off. For local dents that are a sliver of the
# grid, like a wheel in foam (see README, foam).
tsdf_change_weight: 1.0
# WGAN-GP weight and how real/fake are mixed: one weight per sample or per voxel (authors).
gp_lambda: 10.0
gp_interpolation: sample
# Compute the penalty on every n-th critic update only, n times as heavy ("lazy regularisation",
# as StyleGAN2 does for its R1 penalty); 1 = every update, as the paper and the authors' code.
gp_every: 1
critic_steps: 1
# Divide the generator's adversarial term by sqrt(#output values), so beta balances the two
# terms the same way at every resolution (see models.icgan); false = the raw WGAN term.
gan_normalise: true
