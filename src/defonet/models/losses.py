"""Losses of the IcGAN (paper §III-C, docs/architecture.md).

- `weighted_bce`: L_AE = −α t log o − (1−α)(1−t) log(1−o), averaged over voxels; α > 0.5 weighs
  the few occupied voxels up (a 64³ grid is mostly empty). Computed from logits for stability.
- `tsdf_l1`: mean |TSDF_pred − TSDF_target| in voxel units (the sub-voxel surface term),
  optionally weighting the near-surface band up.
- `gradient_penalty`: WGAN-GP, λ · E[(‖∇ D(x̂)‖₂ − 1)²] on x̂ interpolated between real and fake
  outputs, with one mixing weight per sample (Gulrajani et al.) or per voxel (the authors' code).
- `generator_total`: β L_AE + (1−β) L_gan with L_gan = −E[D(fake)].
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

INTERPOLATION = ("sample", "voxel")


def weighted_bce(logits: torch.Tensor, target: torch.Tensor, alpha: float) -> torch.Tensor:
    """Mean weighted BCE of occupancy logits against (fractional) targets in [0, 1]."""
    log_o = F.logsigmoid(logits)
    log_not_o = F.logsigmoid(-logits)
    return -(alpha * target * log_o + (1.0 - alpha) * (1.0 - target) * log_not_o).mean()


#: A voxel whose target TSDF differs from the undeformed one by more than this (voxels) moved.
CHANGED_VOXELS = 0.05


def tsdf_l1(predicted: torch.Tensor, target: torch.Tensor, band_weight: float = 1.0,
            truncation: float | None = None, undeformed: torch.Tensor | None = None,
            change_weight: float = 1.0) -> torch.Tensor:
    """Weighted mean |TSDF_pred − TSDF_target|. Voxels inside the truncation band (|t| < the
    truncation: the few near the surface, where the deflection is read) weigh `band_weight`
    times the far field, the TSDF analogue of α in the weighted BCE. With `undeformed`, the
    voxels the deformation moved weigh `change_weight` times more again: a wheel's dent in foam
    moves ~1,500 of 262,144 voxels, and without that weight the foam models learnt no dent."""
    error = (predicted - target).abs()
    if (band_weight == 1.0 or truncation is None) and (change_weight == 1.0 or undeformed is None):
        return error.mean()
    weights = torch.ones_like(error)
    if band_weight != 1.0 and truncation is not None:
        near = target.abs() < truncation * (1.0 - 1e-3)
        weights = torch.where(near, torch.full_like(error, band_weight), weights)
    if change_weight != 1.0 and undeformed is not None:
        moved = (target - undeformed).abs() > CHANGED_VOXELS
        weights = torch.where(moved, weights * change_weight, weights)
    return (weights * error).sum() / weights.sum()


def interpolate(real: torch.Tensor, fake: torch.Tensor, mode: str,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """x̂ = ε real + (1 − ε) fake, ε ~ U[0, 1] per sample or per voxel."""
    if mode not in INTERPOLATION:
        raise ValueError(f"interpolation must be one of {INTERPOLATION}, got {mode!r}")
    shape = real.shape if mode == "voxel" else (real.shape[0],) + (1,) * (real.dim() - 1)
    eps = torch.rand(shape, generator=generator, device=real.device, dtype=real.dtype)
    return eps * real + (1.0 - eps) * fake


def gradient_penalty(
    critic: Callable[[torch.Tensor], torch.Tensor],
    real: torch.Tensor,
    fake: torch.Tensor,
    lam: float,
    mode: str = "sample",
    generator: torch.Generator | None = None,
    norm_scale: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """λ · mean((‖∂D/∂x̂‖₂ − 1)²) and the mean gradient norm, for a critic D of the output.

    `critic` maps outputs (B, ...) to scores (B,); the partial input and the condition it also
    sees are held fixed by the caller, so the gradient is taken w.r.t. the output only.
    `norm_scale` turns the norm w.r.t. the `real`/`fake` given into the norm the penalty is
    about: k^(-3/2) when they are the full-resolution outputs average-pooled by k.
    """
    mixed = interpolate(real.detach(), fake.detach(), mode, generator).requires_grad_(True)
    scores = critic(mixed)
    (grad,) = torch.autograd.grad(scores.sum(), mixed, create_graph=True)
    norm = grad.flatten(1).norm(2, dim=1) * norm_scale
    return lam * ((norm - 1.0) ** 2).mean(), norm.mean().detach()


def critic_loss(real_scores: torch.Tensor, fake_scores: torch.Tensor) -> torch.Tensor:
    """Wasserstein critic loss E[D(fake)] − E[D(real)] (minimised)."""
    return fake_scores.mean() - real_scores.mean()


def generator_total(ae_loss: torch.Tensor, fake_scores: torch.Tensor | None, beta: float) -> torch.Tensor:
    """β L_AE + (1 − β) L_gan. With β = 1 the critic's term is dropped, not multiplied by 0, so
    no adversarial gradient (or NaN from it) can reach the generator."""
    if beta >= 1.0 or fake_scores is None:
        return ae_loss
    return beta * ae_loss + (1.0 - beta) * (-fake_scores.mean())
