"""Losses: weighted BCE equals the paper's formula, WGAN-GP equals a hand computation on a
linear critic, β = 1 removes the adversarial gradient."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from defonet.models.losses import (
    critic_loss,
    generator_total,
    gradient_penalty,
    interpolate,
    tsdf_l1,
    weighted_bce,
)


def test_weighted_bce_equals_the_formula_on_a_small_tensor():
    logits = torch.tensor([[-2.0, 0.5], [3.0, -0.1]])
    target = torch.tensor([[0.0, 1.0], [0.3, 1.0]])  # fractional targets allowed
    alpha = 0.85
    total = 0.0
    for z, t in zip(logits.flatten().tolist(), target.flatten().tolist()):
        o = 1 / (1 + math.exp(-z))
        total += -alpha * t * math.log(o) - (1 - alpha) * (1 - t) * math.log(1 - o)
    assert weighted_bce(logits, target, alpha).item() == pytest.approx(total / 4, rel=1e-6)


def test_alpha_weighs_missed_occupied_voxels_more_than_false_alarms():
    miss = weighted_bce(torch.tensor([-3.0]), torch.tensor([1.0]), 0.85)
    false_alarm = weighted_bce(torch.tensor([3.0]), torch.tensor([0.0]), 0.85)
    assert miss.item() == pytest.approx(false_alarm.item() * 0.85 / 0.15, rel=1e-6)


def test_weighted_bce_is_stable_for_saturated_logits():
    loss = weighted_bce(torch.tensor([-200.0, 200.0]), torch.tensor([1.0, 0.0]), 0.5)
    assert torch.isfinite(loss) and loss.item() == pytest.approx(100.0, rel=1e-4)


@pytest.mark.parametrize("mode", ["sample", "voxel"])
def test_gradient_penalty_of_a_linear_critic_is_hand_computable(mode):
    # D(x) = <w, x>: its gradient is w everywhere, so GP = λ (‖w‖ − 1)² whatever x̂ is.
    torch.manual_seed(0)
    w = torch.randn(1, 2, 3, 3, 3)
    lam = 10.0
    real, fake = torch.rand(4, 2, 3, 3, 3), torch.rand(4, 2, 3, 3, 3)
    gp, norm = gradient_penalty(lambda x: (x * w).flatten(1).sum(1), real, fake, lam, mode)
    expected = lam * (w.norm().item() - 1.0) ** 2
    assert gp.item() == pytest.approx(expected, rel=1e-5)
    assert norm.item() == pytest.approx(w.norm().item(), rel=1e-5)


def test_gradient_penalty_of_a_quadratic_critic_uses_the_interpolates():
    # D(x) = ½ Σ x²: ∇D(x̂) = x̂ and x̂ = ε real + (1 − ε) fake with one ε per sample.
    real = torch.ones(1, 1, 2, 2, 2)
    fake = torch.zeros(1, 1, 2, 2, 2)
    g = torch.Generator().manual_seed(3)
    eps = torch.rand((1, 1, 1, 1, 1), generator=torch.Generator().manual_seed(3)).item()
    gp, norm = gradient_penalty(lambda x: 0.5 * (x**2).flatten(1).sum(1), real, fake, 1.0,
                                "sample", generator=g)
    grad_norm = eps * math.sqrt(8)
    assert norm.item() == pytest.approx(grad_norm, rel=1e-5)
    assert gp.item() == pytest.approx((grad_norm - 1) ** 2, rel=1e-5)


def test_voxel_interpolation_mixes_each_voxel_independently():
    real, fake = torch.ones(2, 1, 4, 4, 4), torch.zeros(2, 1, 4, 4, 4)
    per_sample = interpolate(real, fake, "sample", torch.Generator().manual_seed(0))
    per_voxel = interpolate(real, fake, "voxel", torch.Generator().manual_seed(0))
    assert per_sample[0].unique().numel() == 1
    assert per_voxel[0].unique().numel() > 1


def test_gradient_penalty_trains_the_critic_not_the_samples():
    w = torch.full((1, 1, 2, 2, 2), 0.1, requires_grad=True)
    fake = torch.rand(2, 1, 2, 2, 2, requires_grad=True)
    gp, _ = gradient_penalty(lambda x: (x * w).flatten(1).sum(1), torch.rand(2, 1, 2, 2, 2),
                             fake, 10.0)
    gp.backward()
    assert w.grad is not None and w.grad.abs().sum() > 0
    assert fake.grad is None


def test_critic_loss_is_the_negative_wasserstein_estimate():
    assert critic_loss(torch.tensor([2.0, 4.0]), torch.tensor([1.0])).item() == pytest.approx(-2.0)


def test_beta_one_removes_the_adversarial_gradient():
    ae = torch.tensor(0.7, requires_grad=True)
    scores = torch.tensor([0.3, -1.2], requires_grad=True)
    generator_total(ae, scores, beta=1.0).backward()
    assert ae.grad.item() == pytest.approx(1.0)
    assert scores.grad is None or torch.all(scores.grad == 0)
    # while β < 1 mixes both: ∂/∂L_AE = β, ∂/∂D(fake) = −(1 − β)/B
    ae.grad = None
    total = generator_total(ae, scores, beta=0.95)
    total.backward()
    assert total.item() == pytest.approx(0.95 * 0.7 + 0.05 * 0.45, rel=1e-6)
    assert ae.grad.item() == pytest.approx(0.95)
    torch.testing.assert_close(scores.grad, torch.full((2,), -0.05 / 2))


def test_tsdf_band_weight_weighs_near_surface_voxels_up():
    target = torch.tensor([-0.5, 0.5, 3.0, 3.0])  # two near the surface, two truncated
    predicted = torch.tensor([0.5, 0.5, 2.0, 3.0])  # one near miss, one far miss
    assert tsdf_l1(predicted, target).item() == pytest.approx(2.0 / 4)
    # weighted mean: (4·1 + 4·0 + 1·1 + 1·0) / (4 + 4 + 1 + 1)
    assert tsdf_l1(predicted, target, 4.0, 3.0).item() == pytest.approx(5.0 / 10)
    near_only = tsdf_l1(torch.tensor([0.5, 0.5, 3.0, 3.0]), target, 4.0, 3.0)
    far_only = tsdf_l1(torch.tensor([-0.5, 0.5, 2.0, 3.0]), target, 4.0, 3.0)
    assert near_only.item() == pytest.approx(4 * far_only.item())


def test_tsdf_change_weight_weighs_the_voxels_the_deformation_moved():
    undeformed = torch.tensor([-0.5, 0.5, 1.5, 3.0])
    target = torch.tensor([-0.5, 0.5, 0.5, 3.0])  # only the third voxel moved (a dent)
    copy_of_input = undeformed.clone()  # the prediction that ignores the load
    plain = tsdf_l1(copy_of_input, target)
    assert plain.item() == pytest.approx(1.0 / 4)
    # weighted mean: (10·1) / (1 + 1 + 10 + 1); the unmoved voxels keep weight 1
    weighted = tsdf_l1(copy_of_input, target, undeformed=undeformed, change_weight=10.0)
    assert weighted.item() == pytest.approx(10.0 / 13)
    # it composes with the band weight: every voxel here but the last is in the band
    both = tsdf_l1(copy_of_input, target, 4.0, 3.0, undeformed, 10.0)
    assert both.item() == pytest.approx(40.0 / (4 + 4 + 40 + 1))
    # without the undeformed grid the weight has nothing to act on
    assert tsdf_l1(copy_of_input, target, change_weight=10.0).item() == pytest.approx(0.25)


def test_learning_rate_schedule_is_the_papers_then_an_optional_exponential_decay():
    from defonet.models.settings import OptimSpec

    paper = OptimSpec(lr_initial=5e-4, lr_initial_epochs=1, lr_gamma=1.0, lr=1e-4, beta1=0.5,
                      beta2=0.999, critic_lr=None, ema_decay=0.0, fused=True,
                      lr_anneal_fraction=0.0)
    assert [paper.generator_lr(e) for e in range(3)] == [5e-4, 1e-4, 1e-4]
    decayed = replace(paper, lr_gamma=0.5)
    assert decayed.generator_lr(0) == 5e-4  # the initial epochs are not decayed
    assert [decayed.generator_lr(e) for e in (1, 2, 4)] == pytest.approx([1e-4, 5e-5, 1.25e-5])
    assert paper.critic_lr_for(1e-3) == 1e-3 and replace(paper, critic_lr=1e-4).critic_lr_for(1e-3) == 1e-4


def test_the_annealing_tail_lowers_the_rate_linearly_toward_zero_over_the_budgets_end():
    from defonet.models.settings import OptimSpec

    constant = OptimSpec(lr_initial=2e-4, lr_initial_epochs=0, lr_gamma=1.0, lr=2e-4, beta1=0.5,
                         beta2=0.999, critic_lr=1e-4, ema_decay=0.0, fused=True,
                         lr_anneal_fraction=0.0)
    whole = replace(constant, lr_anneal_fraction=1.0)
    # over the whole run of 4 epochs: 4/5, 3/5, 2/5, 1/5 of the rate, never zero
    assert [whole.generator_lr(e, 4) for e in range(4)] == pytest.approx([1.6e-4, 1.2e-4, 8e-5, 4e-5])
    half = replace(constant, lr_anneal_fraction=0.5)
    assert [half.generator_lr(e, 8) for e in range(8)] == pytest.approx(
        [2e-4] * 4 + [2e-4 * k / 5 for k in (4, 3, 2, 1)])
    # the tail needs a budget: a clock-capped run (max_epochs -1) keeps the rate; 0 = no tail
    assert whole.generator_lr(3, -1) == whole.generator_lr(3) == 2e-4
    assert [constant.generator_lr(e, 4) for e in range(4)] == [2e-4] * 4
    # the critic keeps its own fixed rate
    assert whole.critic_lr_for(whole.generator_lr(3, 4)) == 1e-4
