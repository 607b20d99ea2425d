"""Generator and critic: shapes, parameter counts, skip connections, where the critic sees the
condition."""

from __future__ import annotations

import pytest
import torch

from defonet.config import compose
from defonet.errors import ConfigError
from defonet.models.critic import Critic
from defonet.models.generator import Generator, GeneratorSpec, count_parameters
from factories import critic_spec, generator_spec

K3 = 4**3  # every conv and transposed conv has a 4³ kernel but the head's (`head_kernel`)


def expected_generator_parameters(spec: GeneratorSpec) -> int:
    """Counted from the architecture's description, independently of the module."""
    ch = list(spec.channels)
    heads = 2 if spec.tsdf_head else 1
    total = 0
    for c_in, c_out in zip([1] + ch[:-1], ch):  # encoder convs
        total += c_in * c_out * K3 + c_out
    bottom = ch[-1] * spec.bottom_resolution**3
    total += bottom * spec.latent_dim + spec.latent_dim  # FC to the latent
    total += (spec.latent_dim + spec.condition_dim) * bottom + bottom  # FC back, with condition
    outs = list(reversed(ch[:-1])) + [heads]
    ins = [ch[-1]] + outs[:-1]
    coords = 3 if spec.decoder_coordinates else 0
    kernels = [K3] * (len(outs) - 1) + [spec.head_kernel**3]
    for c_in, c_skip, c_out, k3 in zip(ins, reversed(ch), outs, kernels):  # skips concatenated
        total += (c_in + c_skip + coords) * c_out * k3 + c_out
        if spec.decoder_condition and spec.condition_dim:  # FiLM: scale and shift per channel
            total += (spec.condition_dim + 1) * 2 * c_in
    return total


def model_spec(name: str, condition_dim: int = 11) -> GeneratorSpec:
    cfg = compose("train", [f"model={name}"])
    from omegaconf import OmegaConf

    return GeneratorSpec.from_config(OmegaConf.to_container(cfg.model), condition_dim)


def test_compact_model_output_shapes_and_parameter_count():
    spec = model_spec("compact")
    torch.manual_seed(0)
    generator = Generator(spec)
    out = generator(torch.zeros(2, 64, 64, 64), torch.zeros(2, 11))
    assert out["logits"].shape == (2, 64, 64, 64)
    assert out["tsdf"].shape == (2, 64, 64, 64)
    assert count_parameters(generator) == expected_generator_parameters(spec)
    # a CPU model: a few million parameters, not hundreds
    assert count_parameters(generator) < 20_000_000


def test_paper_model_size_built_on_the_meta_device():
    spec = model_spec("paper")
    assert spec.channels == (64, 128, 256, 512) and spec.latent_dim == 5000
    with torch.device("meta"):
        generator = Generator(spec)
        out = generator(torch.zeros(1, 64, 64, 64), torch.zeros(1, 11))
    assert out["logits"].shape == (1, 64, 64, 64) and "tsdf" not in out
    n = count_parameters(generator)
    assert n == expected_generator_parameters(spec)
    # the two FC layers alone: 2 · 4³·512 · 5000 ≈ 328 M (docs/architecture.md: ~330 M)
    assert 3.2e8 < n < 4.0e8


@pytest.mark.parametrize("downsampling", ["maxpool", "strided"])
def test_small_paper_style_variant_runs_forward_and_backward(downsampling):
    spec = generator_spec(resolution=16, channels=(4, 8), latent_dim=16, condition_dim=3,
                         downsampling=downsampling, tsdf_head=False)
    generator = Generator(spec)
    out = generator(torch.rand(2, 16, 16, 16), torch.rand(2, 3))
    assert out["logits"].shape == (2, 16, 16, 16)
    out["logits"].mean().backward()
    assert all(p.grad is not None for p in generator.parameters())


def test_skip_connections_carry_encoder_features_to_the_decoder():
    torch.manual_seed(0)
    generator = Generator(generator_spec(resolution=16, channels=(4, 8), latent_dim=8,
                                        condition_dim=2))
    x = (torch.rand(1, 1, 16, 16, 16) > 0.7).float()
    skips = generator.encode(x)
    h = generator.bottleneck(skips[-1], torch.zeros(1, 2))
    base = generator.decode(h, skips)
    for level in range(len(skips)):
        perturbed = [s.clone() for s in skips]
        perturbed[level] += 1.0
        changed = generator.decode(h, perturbed)  # same bottleneck: only the skip differs
        assert not torch.allclose(base, changed), f"skip of level {level} is not connected"


def test_condition_changes_the_generator_output():
    torch.manual_seed(0)
    generator = Generator(generator_spec(resolution=16, channels=(4, 8), latent_dim=8,
                                        condition_dim=2))
    x = torch.rand(1, 16, 16, 16)
    a = generator(x, torch.tensor([[0.0, 1.0]]))["logits"]
    b = generator(x, torch.tensor([[1.0, 0.0]]))["logits"]
    assert not torch.allclose(a, b)


def _small(resolution: int = 16, **options) -> Generator:
    return Generator(generator_spec(resolution=resolution, channels=(4, 8), latent_dim=8,
                                   condition_dim=2, **options))


def test_decoder_film_starts_as_identity_and_then_carries_the_condition_past_the_latent():
    torch.manual_seed(0)
    generator = _small(decoder_condition=True)
    assert count_parameters(generator) == expected_generator_parameters(generator.spec)
    x = (torch.rand(1, 1, 16, 16, 16) > 0.7).float()
    skips = generator.encode(x)
    h = generator.bottleneck(skips[-1], torch.zeros(1, 2))  # one latent for both conditions
    a, b = torch.tensor([[0.0, 1.0]]), torch.tensor([[1.0, 0.0]])
    # zero-initialised FiLM: the decoder ignores the condition, as the paper's does
    assert torch.equal(generator.decode(h, skips, a), generator.decode(h, skips, b))
    for film in generator.film:
        torch.nn.init.normal_(film.to_scale_shift.weight, std=0.5)
    assert not torch.allclose(generator.decode(h, skips, a), generator.decode(h, skips, b))


def test_decoder_coordinates_let_a_uniform_feature_map_vary_along_the_span():
    """A flat plank's features are the same at every x; convolutions alone then give an output
    that repeats along x with the period of the coarsest cell (4 voxels after two ×2 levels),
    away from the borders; the coordinate channels break that."""
    torch.manual_seed(0)
    spread = {}
    for coordinates in (False, True):
        generator = _small(resolution=32, decoder_coordinates=coordinates)
        assert count_parameters(generator) == expected_generator_parameters(generator.spec)
        skips = [torch.ones(1, 4, 16, 16, 16), torch.ones(1, 8, 8, 8, 8)]
        out = generator.decode(torch.ones(1, 8, 8, 8, 8), skips)[0, 0]
        interior = out[8:25:4, 16, 16]  # one phase of the period along x, inside the borders
        spread[coordinates] = float(interior.max() - interior.min())
    assert spread[False] < 1e-6
    assert spread[True] > 1e-3


@pytest.mark.parametrize("head_kernel", [4, 2])
def test_inference_reuses_the_coordinate_term_and_gives_the_training_output(head_kernel):
    """At inference the coordinate channels' convolution is cached (it is constant); the
    output must be the full convolution's, and follow the weights when they change."""
    torch.manual_seed(0)
    generator = _small(resolution=32, decoder_coordinates=True, decoder_condition=True,
                       head_kernel=head_kernel)
    assert count_parameters(generator) == expected_generator_parameters(generator.spec)
    for film in generator.film:
        torch.nn.init.normal_(film.to_scale_shift.weight, std=0.5)
    x = (torch.rand(3, 1, 32, 32, 32) > 0.7).float()
    c = torch.rand(3, 2)
    generator.train()
    full = generator(x, c)["logits"]  # grad enabled, training: no cache
    generator.eval()
    with torch.no_grad():
        fast = generator(x, c)["logits"]
        again = generator(x, c)["logits"]
    assert len(generator._coordinate_terms) == len(generator.decoder)
    torch.testing.assert_close(fast, full.detach(), rtol=1e-5, atol=1e-5)
    assert torch.equal(fast, again)
    with torch.no_grad():  # a changed weight must not be served a stale coordinate term
        generator.decoder[-1].weight[-3:].add_(0.5)
        changed = generator(x, c)["logits"]
    with torch.enable_grad():
        reference = generator(x, c)["logits"].detach()
    torch.testing.assert_close(changed, reference, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(changed, fast)
    # bf16 autocast (Predictor precision="bf16") stays within bf16 rounding of the fp32 result
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        low = generator(x, c)["logits"].float()
    assert float((low - reference).abs().max()) < 0.03 * float(reference.abs().max())


def test_tsdf_head_is_bounded_by_the_truncation():
    generator = Generator(generator_spec(resolution=16, channels=(4, 8), latent_dim=8,
                                        truncation_voxels=2.0))
    for p in generator.parameters():
        torch.nn.init.normal_(p, std=3.0)  # saturate
    tsdf = generator(torch.rand(1, 16, 16, 16), torch.zeros(1, 0))["tsdf"]
    assert tsdf.abs().max() <= 2.0 * 1.1 + 1e-5
    assert tsdf.abs().max() > 2.0  # the clipped targets (±2) are reachable


@pytest.mark.parametrize("layer", [0, 1, 2, 3])
def test_critic_score_depends_on_the_condition_at_every_layer(layer):
    torch.manual_seed(layer)
    critic = Critic(critic_spec(resolution=16, in_channels=2, channels=(4, 8, 8),
                               condition_dim=3, condition_layer=layer))
    pair = torch.rand(2, 2, 16, 16, 16)
    a = critic(pair, torch.tensor([[1.0, 0.0, 0.2]] * 2))
    b = critic(pair, torch.tensor([[0.0, 1.0, 0.9]] * 2))
    assert a.shape == (2,)
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("layer", [0, 1, 2])
def test_critic_condition_layer_equals_convolving_the_concatenated_masks(layer):
    # The critic adds the condition's constant masks as a kernel sum instead of convolving them;
    # it must be the same function as the paper's concatenation — scores, the gradient w.r.t. the
    # scored pair (what the gradient penalty differentiates) and the weight gradients.
    from defonet.models.critic import condition_masks

    torch.manual_seed(layer)
    critic = Critic(critic_spec(resolution=16, in_channels=2, channels=(4, 8, 8),
                               condition_dim=5, condition_layer=layer))

    def concatenated(pair, cond):
        h = pair
        for i, conv in enumerate(critic.convs):
            if i == layer:
                h = torch.cat([h, condition_masks(cond, h.shape[-1])], dim=1)
            h = critic.act(conv(h))
        return critic.score(h.flatten(1)).squeeze(1)

    pair = torch.rand(3, 2, 16, 16, 16, requires_grad=True)
    cond = torch.rand(3, 5)
    grads = []
    for score in (critic, concatenated):
        critic.zero_grad()
        s = score(pair, cond)
        (d_pair,) = torch.autograd.grad(s.sum(), pair, create_graph=True)
        (s.sum() + d_pair.square().sum()).backward()
        grads.append((s.detach(), d_pair.detach(), critic.convs[layer].weight.grad.clone()))
    for fast, reference in zip(*grads):
        torch.testing.assert_close(fast, reference, rtol=1e-4, atol=1e-5)


def test_constant_channel_response_is_the_convolution_of_ones():
    from defonet.models.critic import constant_channel_response

    torch.manual_seed(0)
    weight = torch.randn(3, 2, 4, 4, 4)
    ones = torch.ones(1, 2, 9, 9, 9)
    for stride, padding in ((2, 1), (1, 0), (1, 2)):
        expected = torch.nn.functional.conv3d(ones, weight, stride=stride, padding=padding)[0]
        response = constant_channel_response(weight, 9, expected.shape[-1], stride, padding)
        torch.testing.assert_close(response.sum(1), expected, rtol=1e-5, atol=1e-5)


def test_critic_is_unbounded_and_has_no_batch_norm():
    critic = Critic(critic_spec(resolution=16, channels=(4, 8), condition_dim=1))
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in critic.modules())
    with torch.no_grad():
        critic.score.weight.zero_()
        critic.score.bias.fill_(50.0)
    assert critic(torch.zeros(1, 2, 16, 16, 16), torch.zeros(1, 1)).item() == pytest.approx(50.0)


def test_critic_scores_are_independent_per_sample():
    # No batch statistics: a sample's score must not depend on its batch mates (the gradient
    # penalty is per sample).
    torch.manual_seed(0)
    critic = Critic(critic_spec(resolution=16, channels=(4, 8), condition_dim=1))
    pair, cond = torch.rand(3, 2, 16, 16, 16), torch.rand(3, 1)
    together = critic(pair, cond)
    alone = torch.stack([critic(pair[i:i + 1], cond[i:i + 1])[0] for i in range(3)])
    torch.testing.assert_close(together, alone)


@pytest.mark.parametrize("layer", [-1, 5])
def test_a_critic_layer_that_does_not_exist_is_refused(layer):
    with pytest.raises(ConfigError, match="condition_layer"):
        critic_spec(resolution=64, channels=(4, 8, 16, 32), condition_layer=layer)


def test_resolution_must_allow_every_halving():
    with pytest.raises(ConfigError, match="divisible"):
        generator_spec(resolution=24, channels=(4, 8, 16, 32))


def test_a_kernel_2_head_emits_one_block_per_input_voxel():
    """head_kernel=2 (no overlap): each full-resolution 2³ block depends on one voxel of the
    level below, so changing that voxel changes exactly its block; the paper's 4³ head spreads
    it over a 4³ neighbourhood."""
    torch.manual_seed(0)
    touched = {}
    for head_kernel in (4, 2):
        generator = _small(resolution=16, head_kernel=head_kernel).eval()
        skips = [torch.rand(1, 4, 8, 8, 8), torch.rand(1, 8, 4, 4, 4)]
        h = torch.rand(1, 8, 4, 4, 4)
        with torch.no_grad():
            base = generator.decode(h, skips)
            skips[0][0, :, 3, 4, 5] += 1.0  # one voxel of the 8³ level feeding the head
            moved = (generator.decode(h, skips) - base).abs().amax(dim=(0, 1)) > 1e-6
        touched[head_kernel] = moved.nonzero().tolist()
        assert generator.decoder[-1].kernel_size == (head_kernel,) * 3
    assert sorted(touched[2]) == [[i, j, k] for i in (6, 7) for j in (8, 9) for k in (10, 11)]
    assert len(touched[4]) == 4**3


def test_an_unknown_head_kernel_is_refused():
    with pytest.raises(ConfigError, match="head_kernel"):
        generator_spec(head_kernel=3)


def test_one_head_is_the_same_output_as_both():
    """A prediction reads one head; at inference the other's channel is not computed."""
    torch.manual_seed(1)
    generator = _small(resolution=32, decoder_coordinates=True, decoder_condition=True)
    x = (torch.rand(2, 1, 32, 32, 32) > 0.7).float()
    c = torch.rand(2, 2)
    for training in (True, False):
        generator.train(training)
        with torch.set_grad_enabled(training):
            both = generator(x, c)
            for head in ("logits", "tsdf"):
                alone = generator(x, c, (head,))
                assert list(alone) == [head]
                torch.testing.assert_close(alone[head], both[head], rtol=1e-5, atol=1e-5)
            swapped = generator(x, c, ("tsdf", "logits"))
            torch.testing.assert_close(swapped["logits"], both["logits"], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="not a selection"):
        generator(x, c, ("sdf",))
    occupancy_only = _small(resolution=32, tsdf_head=False)
    with pytest.raises(ValueError, match="not a selection"):
        occupancy_only(x, c, ("tsdf",))


def test_the_tsdf_bound_is_tanh():
    from defonet.models.generator import bounded

    x = torch.linspace(-30, 30, 20001)
    torch.testing.assert_close(bounded(x, 3.3), 3.3 * torch.tanh(x), rtol=0, atol=1e-6)
    assert float(bounded(torch.tensor(0.0), 3.3)) == 0.0
    # a bf16 input (autocast) is bounded in float32: no bf16 cancellation at the surface
    small = torch.tensor([1e-3, -2e-3, 5e-3], dtype=torch.bfloat16)
    got = bounded(small, 3.3)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, 3.3 * torch.tanh(small.float()), rtol=1e-4, atol=1e-6)
