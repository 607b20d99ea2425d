"""The faster training step computes what the plain one did: the same batches from the in-memory
data path, the same losses and updates from channels-last inputs and fused Adam (to float
rounding), close ones under bf16 autocast, and a valid critic on a pooled grid."""

from __future__ import annotations

import contextlib

import pytest
import torch
from tests.factories import make_dataset, tiny_model_cfg

from defonet.config import compose
from defonet.data.datamodule import DefoDataModule

CONDITION_DIM = 3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("speed") / "data", n_train=6, n_val=2)


def test_the_in_memory_data_path_serves_the_same_batches_as_unpacking_on_demand(dataset):
    def batches(in_memory: bool):
        module = DefoDataModule(dataset, resolution=16, batch_size=4, condition_kind="hat",
                                condition_bins=4, need_tsdf=True, in_memory=in_memory)
        module.setup("fit")
        return list(module.train_dataloader()) + list(module.val_dataloader())

    kept, unpacked = batches(True), batches(False)
    assert len(kept) == len(unpacked) == 3
    for a, b in zip(kept, unpacked, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key].dtype == b[key].dtype
            assert torch.equal(a[key], b[key]), key
    assert kept[0]["target_tsdf"].dtype == torch.float32
    assert kept[0]["target_tsdf"].abs().max() == 3.0  # the TSDF's truncation, not a bool


def _batch(resolution: int = 16, batch: int = 2) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    shape = (batch,) + (resolution,) * 3
    target = (torch.rand(shape, generator=g) > 0.7).float()
    return {"input": (torch.rand(shape, generator=g) > 0.8).float(),
            "target_fraction": target, "target_binary": target,
            "undeformed_fraction": target, "undeformed_binary": target,
            "target_tsdf": 3.0 - 6.0 * target, "undeformed_tsdf": 3.0 - 6.0 * target,
            "condition": torch.rand(batch, CONDITION_DIM, generator=g)}


def _one_step(loss: str, trainer_overrides: dict, optim_overrides: dict,
              autocast: bool = False, model_cfg: dict | None = None):
    """One IcGAN.training_step on a fixed batch (its logged values, the generator after)."""
    from defonet.models.icgan import IcGAN

    cfg = compose("train", [f"loss={loss}"])
    trainer = {**dict(cfg.trainer), **trainer_overrides}
    torch.manual_seed(0)
    module = IcGAN(model_cfg or tiny_model_cfg(), dict(cfg.loss), {**dict(cfg.optim),
                                                                   **optim_overrides},
                   condition_dim=CONDITION_DIM, trainer_cfg=trainer)
    optimisers = module.configure_optimizers()
    logged = {}
    module.optimizers = lambda: optimisers
    module.manual_backward = lambda value: value.backward()
    module.log = lambda name, value, **_: logged.__setitem__(name, float(value))
    context = (torch.autocast("cpu", dtype=torch.bfloat16) if autocast
               else contextlib.nullcontext())
    for step in range(2):  # the second step's Adam update depends on the first's moments
        with context:
            module.training_step(_batch(), step)
    return logged, module.generator.state_dict()


OLD_TRAINER = {"memory_format": "contiguous", "fill_uninitialized_memory": True}
NEW_TRAINER = {"memory_format": "channels_last_3d", "fill_uninitialized_memory": False}


@pytest.mark.parametrize("loss", ["icgan", "autoencoder"])
def test_channels_last_and_fused_adam_give_the_plain_steps_losses_and_weights(loss):
    old, old_weights = _one_step(loss, OLD_TRAINER, {"fused": False})
    new, new_weights = _one_step(loss, NEW_TRAINER, {"fused": True})
    assert old.keys() == new.keys()
    assert ("train/wasserstein" in new) == (loss == "icgan")
    for name, value in old.items():
        assert new[name] == pytest.approx(value, rel=1e-4, abs=1e-6), name
    for name, tensor in old_weights.items():
        # two Adam steps of ~lr each: float rounding, far below one step's size
        torch.testing.assert_close(new_weights[name], tensor, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("loss", ["icgan", "autoencoder"])
def test_bf16_autocast_gives_the_fp32_losses_to_bf16_precision(loss):
    old, _ = _one_step(loss, OLD_TRAINER, {"fused": False})
    new, _ = _one_step(loss, NEW_TRAINER, {"fused": True}, autocast=True)
    for name in ("train/bce", "train/tsdf_l1", "train/loss_ae", "train/loss_g"):
        assert new[name] == pytest.approx(old[name], rel=2e-2), name


def test_a_step_is_bit_identical_when_repeated():
    first, first_weights = _one_step("icgan", NEW_TRAINER, {"fused": True})
    again, again_weights = _one_step("icgan", NEW_TRAINER, {"fused": True})
    assert first == again
    assert all(torch.equal(first_weights[k], again_weights[k]) for k in first_weights)


def test_the_products_head_trains_the_same_generator_as_onednns_transposed_convolution():
    from tests.factories import generator_spec

    from defonet.models.generator import Generator

    torch.manual_seed(0)
    spec = generator_spec(condition_dim=CONDITION_DIM, decoder_condition=True,
                          decoder_coordinates=True)
    products, onednn = Generator(spec), Generator(spec)
    onednn.load_state_dict(products.state_dict())
    onednn.subpixel_head = False
    batch = _batch()
    x = batch["input"].unsqueeze(1).contiguous(memory_format=torch.channels_last_3d)
    for network in (products, onednn):
        out = network(x, batch["condition"])
        (out["logits"].square().mean() + out["tsdf"].abs().mean()).backward()
    for (name, a), b in zip(products.named_parameters(), onednn.parameters(), strict=True):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-7, msg=name)


def test_a_critic_on_the_pooled_grid_scores_and_penalises_like_one_on_the_pooled_input():
    """input_pool=2 is the same critic applied to the 2³-averaged pair: a finite score per
    sample, and a gradient penalty whose gradient reaches every voxel of the full grid."""
    import torch.nn.functional as F
    from tests.factories import critic_spec

    from defonet.errors import ConfigError
    from defonet.models.critic import Critic
    from defonet.models.losses import gradient_penalty

    torch.manual_seed(0)
    pooled = Critic(critic_spec(resolution=16, in_channels=2, condition_dim=CONDITION_DIM,
                                input_pool=2))
    plain = Critic(critic_spec(resolution=8, in_channels=2, condition_dim=CONDITION_DIM))
    plain.load_state_dict(pooled.state_dict())
    pair, c = torch.rand(2, 2, 16, 16, 16), torch.rand(2, CONDITION_DIM)
    scores = pooled(pair, c)
    assert scores.shape == (2,) and torch.isfinite(scores).all()
    torch.testing.assert_close(scores, plain(F.avg_pool3d(pair, 2), c))
    fake = torch.rand_like(pair)
    gp, norm = gradient_penalty(lambda output: pooled(output, c), pair, fake, 10.0)
    gp.backward()
    assert torch.isfinite(gp) and gp > 0 and norm > 0
    # the penalty trains the weights (biases do not change the input gradient)
    weights = [conv.weight for conv in pooled.convs] + [pooled.score.weight]
    assert all(w.grad is not None and torch.isfinite(w.grad).all() and w.grad.abs().sum() > 0
               for w in weights)
    mixed = pair.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(pooled(mixed, c).sum(), mixed)
    # each voxel of a 2³ block gets an eighth of the pooled voxel's gradient
    blocks = grad.view(2, 2, 8, 2, 8, 2, 8, 2)
    torch.testing.assert_close(blocks, blocks[:, :, :, :1, :, :1, :, :1].expand_as(blocks))
    with pytest.raises(ConfigError, match="input_pool"):
        critic_spec(resolution=16, input_pool=3)


@pytest.mark.parametrize("mode", ["sample", "voxel"])
def test_the_penalty_on_the_pooled_pair_is_the_full_resolution_outputs_penalty(mode):
    """With the critic at 32³ of a 64³ output (here 8³ of 16³), the step mixes and penalises
    the pooled pair and scales the gradient norm by 2^(-3/2): the same penalty (to float
    rounding) as mixing the full-resolution outputs and differentiating through the pooling,
    for one weight per sample; a per-voxel mix is made at full resolution."""
    from defonet.models.icgan import IcGAN
    from defonet.models.losses import gradient_penalty

    cfg = compose("train", ["loss=icgan"])
    model_cfg = tiny_model_cfg()
    model_cfg["critic"]["input_pool"] = 2
    torch.manual_seed(0)
    module = IcGAN(model_cfg, {**dict(cfg.loss), "gp_interpolation": mode}, dict(cfg.optim),
                   condition_dim=CONDITION_DIM)
    batch = _batch()
    pair = module._critic_pair(batch, module.generator(batch["input"], batch["condition"]))
    assert pair.real.shape == pair.fake.shape == (2, 2, 8, 8, 8)
    torch.manual_seed(3)
    gp, norm = module._penalty(pair, 10.0)
    real, fake = pair.full_resolution()
    assert real.shape == (2, 2, 16, 16, 16)
    torch.manual_seed(3)
    full_gp, full_norm = gradient_penalty(
        lambda output: module._score(pair.input, module.critic.pool(output), pair.condition),
        real, fake, 10.0, mode)
    torch.testing.assert_close(norm, full_norm, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(gp, full_gp, rtol=1e-5, atol=1e-6)
    assert float(norm) > 0
    # without the norm's scale it would be 2^(3/2) times larger: the test can tell
    assert abs(float(norm) * 2**1.5 - float(full_norm)) > 0.5 * float(full_norm)
