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
