"""Training end to end on a tiny synthetic 16³ dataset: it learns, logs to MLflow, checkpoints,
resumes, is reproducible, and refuses mismatched or corrupt data in one line."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch
from lightning.pytorch.callbacks import Callback

from defonet.config import compose
from defonet.errors import UserError
from defonet.models.checkpoint import load_generator
from defonet.models.icgan import iou
from defonet.training import train
from factories import R, make_dataset, tiny_train_overrides


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data") / "tiny")


def tiny_cfg(dataset_path, tmp_path, *overrides):
    return compose("train", tiny_train_overrides(dataset_path, tmp_path, *overrides))


class UntrainedScores(Callback):
    """Scores of the untrained model, taken before the first step."""

    def on_train_start(self, trainer, pl_module):
        self.train_iou, self.train_bce, self.val_error = self.score(trainer, pl_module)

    def on_train_end(self, trainer, pl_module):
        self.final_train_iou, self.final_train_bce, self.final_val_error = self.score(trainer,
                                                                                      pl_module)

    @staticmethod
    @torch.no_grad()
    def score(trainer, pl_module):
        dm = trainer.datamodule
        ious, bces, errors = [], [], []
        for batch in dm.train_dataloader():
            out = pl_module.generator(batch["input"], batch["condition"])
            ious.append(iou(pl_module.predicted_occupancy(out), batch["target_binary"]).mean())
            bces.append(pl_module._ae_terms(out, batch)["bce"])
        for batch in dm.val_dataloader():
            out = pl_module.generator(batch["input"], batch["condition"])
            errors.append(pl_module.deflection_errors_vox(out, batch)["error"].mean())
        return (float(torch.stack(ious).mean()), float(torch.stack(bces).mean()),
                float(torch.stack(errors).mean()))


def test_learning_is_real_on_a_tiny_dataset(dataset, tmp_path):
    scores = UntrainedScores()
    cfg = tiny_cfg(dataset, tmp_path, "trainer.max_epochs=20", "image_every_n_epochs=0",
                   "logger=none")
    result = train(cfg, extra_callbacks=[scores])
    assert scores.final_train_bce < 0.5 * scores.train_bce
    assert scores.final_train_iou > scores.train_iou + 0.3
    assert scores.final_train_iou > 0.6
    # reading the deflection off the predicted TSDF beats the untrained model and doing nothing
    do_nothing = json.loads((tmp_path / "model" / "train_metrics.json").read_text())["best"][
        "val/baseline_deflection_error_vox"]
    assert result.monitor_value < scores.val_error
    assert result.monitor_value < 0.75 * do_nothing


def test_training_logs_params_metrics_and_artifacts_to_mlflow(dataset, tmp_path):
    from mlflow.tracking import MlflowClient

    result = train(tiny_cfg(dataset, tmp_path))
    assert result.checkpoint_path.is_file() and result.run_id
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = client.get_run(result.run_id)
    assert run.data.params["loss.alpha"] == "0.85"
    assert run.data.params["model.generator.channels"] == "[8, 16]"
    assert len(run.data.tags["dataset_hash"]) == 64
    # The commit is MLflow's own source tag (no duplicate of ours); the tree state is ours.
    assert len(run.data.tags["mlflow.source.git.commit"]) == 40 and "git_commit" not in run.data.tags
    assert run.data.tags["git_dirty"] in ("true", "false")
    history = client.get_metric_history(result.run_id, "val/deflection_error_vox")
    assert len(history) == 2  # one per epoch
    for name in ("val/iou", "train/gp", "train/loss_d", "train/loss_gan", "train/tsdf_l1",
                 "val/deflection_error_m", "train/samples_per_s"):
        assert name in run.data.metrics, name
    assert result.monitor_value == pytest.approx(min(m.value for m in history))
    artifacts = {a.path for folder in ("model", "config", "predictions")
                 for a in client.list_artifacts(result.run_id, folder)}
    assert {"model/generator.pt", "model/train_metrics.json", "config/train_config.yaml"} <= artifacts
    assert any(p.startswith("predictions/epoch_") and p.endswith(".png") for p in artifacts)
    # the exported generator is the best epoch's and predicts on the dataset's grid
    loaded = load_generator(result.checkpoint_path, expect_model="slim")
    assert loaded.output_kind == "tsdf" and loaded.grid.resolution == R
    # ... with its split-conformal margin, measured on the validation split only (8 samples:
    # at alpha 0.1 the rank 9 exceeds n, so the margin is honestly unbounded)
    val_names = {s["name"] for s in json.loads((dataset / "manifest.json").read_text())[
        "samples"] if s["split"] == "val"}
    assert set(loaded.calibration.samples) == val_names and loaded.calibration.n == 8
    assert loaded.calibration.alpha == 0.1 and loaded.calibration.quantile == float("inf")
    assert result.metrics["calibration/quantile"] == float("inf")
    # evaluation finds this run from what training left in the model dir (to log onto it)
    from defonet.evaluation.mlflow_io import training_run_id

    assert training_run_id(loaded, result.checkpoint_path.parent) == result.run_id
    # resuming continues the same MLflow run
    resumed = train(tiny_cfg(dataset, tmp_path, "trainer.max_epochs=3", "ckpt_path=last",
                             "image_every_n_epochs=0"))
    assert resumed.run_id == result.run_id
    assert len(client.get_metric_history(result.run_id, "val/deflection_error_vox")) == 3
    run = client.get_run(result.run_id)
    assert run.data.params["trainer.max_epochs"] == "2"  # params are immutable in MLflow ...
    assert run.data.tags["resume.trainer.max_epochs"] == "3"  # ... the resume is recorded


def test_monitor_picks_the_generator_by_the_configured_metric_and_direction(dataset, tmp_path,
                                                                            capsys):
    from mlflow.tracking import MlflowClient

    result = train(tiny_cfg(dataset, tmp_path, "monitor.metric=val/iou", "monitor.mode=max",
                            "trainer.max_epochs=3", "image_every_n_epochs=0"))
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    ious = [m.value for m in client.get_metric_history(result.run_id, "val/iou")]
    assert len(ious) == 3
    assert result.monitor_value == pytest.approx(max(ious))
    report = json.loads((result.checkpoint_path.parent / "train_metrics.json").read_text())
    assert report["monitor"] == "val/iou" and report["best_value"] == pytest.approx(max(ious))
    assert report["best_epoch"] == ious.index(max(ious))
    # progress: one line per epoch on stderr with the monitored value and the best so far
    lines = [line for line in capsys.readouterr().err.splitlines() if ": epoch " in line]
    assert [line.split(": epoch ")[1].split(" ")[0] for line in lines] == ["1/3", "2/3", "3/3"]
    best = max(ious)
    assert f"val/iou {ious[-1]:.4g} (best {best:.4g} at epoch {ious.index(best) + 1})" in lines[-1]


def test_last_checkpoint_is_the_latest_epoch_even_when_an_earlier_one_was_best(dataset, tmp_path):
    """`ckpt_path=last` must resume from where training stopped, not from the best epoch."""
    # the lowest IoU is (almost surely) the first epoch's: the best is not the last
    result = train(tiny_cfg(dataset, tmp_path, "logger=none", "monitor.metric=val/iou",
                            "monitor.mode=min", "trainer.max_epochs=3", "image_every_n_epochs=0"))
    report = json.loads((result.checkpoint_path.parent / "train_metrics.json").read_text())
    assert report["best_epoch"] < 2
    last = torch.load(result.checkpoint_path.parent / "lightning" / "last.ckpt",
                      map_location="cpu", weights_only=False)  # our own Lightning checkpoint
    assert int(last["epoch"]) in (2, 3)  # the final epoch (or the counter after it)


def test_same_seed_gives_identical_metrics_and_resume_continues(dataset, tmp_path):
    first = train(tiny_cfg(dataset, tmp_path / "a", "logger=none"))
    second = train(tiny_cfg(dataset, tmp_path / "b", "logger=none"))
    keys = [k for k in first.metrics if k.startswith(("val/", "train/loss"))]
    assert keys
    assert {k: first.metrics[k] for k in keys} == {k: second.metrics[k] for k in keys}
    # resume "b" from its last.ckpt for one more epoch, optimiser state included
    resumed = train(tiny_cfg(dataset, tmp_path / "b", "logger=none", "trainer.max_epochs=3",
                             "ckpt_path=last"))
    report = json.loads((tmp_path / "b" / "model" / "train_metrics.json").read_text())
    assert report["epochs_run"] == 3
    assert resumed.monitor_value <= second.monitor_value


class AverageAtBest(Callback):
    """Snapshots of the averaged and the raw generator whenever the export takes an epoch."""

    def __init__(self, export_of):
        self.export_of = export_of
        self.averaged = self.raw = None

    def on_validation_end(self, trainer, pl_module):
        export = self.export_of(trainer)
        if not trainer.sanity_checking and export.best_epoch == trainer.current_epoch:
            self.averaged = {k: v.clone() for k, v in pl_module.generator_ema.state_dict().items()}
            self.raw = {k: v.clone() for k, v in pl_module.generator.state_dict().items()}


def test_the_weight_average_follows_its_decay_and_is_what_gets_exported(dataset, tmp_path):
    from dataclasses import replace

    from defonet.models.settings import OptimSpec
    from defonet.training import GeneratorExport

    spec = OptimSpec.from_config(dict(compose("train", ["optim=fast"]).optim))
    assert spec.ema_decay > 0  # the CPU schedule averages
    assert spec.ema_decay_at(0) == pytest.approx(0.1)  # the start is not frozen at the init
    assert spec.ema_decay_at(10_000) == spec.ema_decay
    assert replace(spec, ema_decay=0.0).ema_decay_at(5) == 0.0

    snapshot = AverageAtBest(lambda trainer: next(c for c in trainer.callbacks
                                                  if isinstance(c, GeneratorExport)))
    result = train(tiny_cfg(dataset, tmp_path, "logger=none", "optim.ema_decay=0.9",
                            "trainer.max_epochs=3", "image_every_n_epochs=0"),
                   extra_callbacks=[snapshot])
    exported = load_generator(result.checkpoint_path).generator.state_dict()
    assert snapshot.averaged is not None
    for name, value in exported.items():
        torch.testing.assert_close(value, snapshot.averaged[name])
    assert any(not torch.equal(snapshot.averaged[k], snapshot.raw[k]) for k in exported)


def test_the_weight_average_is_one_lerp_per_generator_step():
    from defonet.models.icgan import IcGAN
    from factories import tiny_model_cfg

    cfg = compose("train", ["optim=fast", "optim.ema_decay=0.5"])
    module = IcGAN(tiny_model_cfg(), dict(cfg.loss), dict(cfg.optim), condition_dim=2)
    before = [p.clone() for p in module.generator_ema.parameters()]
    with torch.no_grad():
        for p in module.generator.parameters():
            p.add_(1.0)
    module._update_average()  # first update: decay (1 + 0) / 10 = 0.1
    for averaged, old in zip(module.generator_ema.parameters(), before):
        torch.testing.assert_close(averaged, old + 0.9)
    assert int(module.ema_updates) == 1
    assert not any(p.requires_grad for p in module.generator_ema.parameters())
    off = IcGAN(tiny_model_cfg(), dict(cfg.loss), {**dict(cfg.optim), "ema_decay": 0.0},
                condition_dim=2)
    assert off.generator_ema is None and off.inference_generator is off.generator


def test_the_lazy_gradient_penalty_comes_every_nth_update_n_times_as_heavy():
    """`loss.gp_every=3`: updates 0 and 3 of six carry the penalty, and on update 0 its term in
    the critic loss is 3× that of an every-update critic with the same weights and draws."""
    from defonet.models.icgan import IcGAN
    from factories import tiny_model_cfg

    cfg = compose("train", ["optim=fast", "loss=icgan"])
    r = tiny_model_cfg()["resolution"]
    generator = torch.Generator().manual_seed(0)
    batch = {"input": (torch.rand(2, r, r, r, generator=generator) > 0.5).float(),
             "condition": torch.rand(2, 2, generator=generator),
             "target_fraction": torch.rand(2, r, r, r, generator=generator),
             "target_tsdf": torch.rand(2, r, r, r, generator=generator) - 0.5}

    def critic_updates(gp_every: int, n: int) -> list[dict]:
        torch.manual_seed(1)
        module = IcGAN(tiny_model_cfg(), {**dict(cfg.loss), "gp_every": gp_every},
                       dict(cfg.optim), condition_dim=2)
        module.manual_backward = lambda loss: loss.backward()  # no Trainer here
        opt = torch.optim.SGD(module.critic.parameters(), lr=0.0)  # weights stay: same scores
        pair = module._critic_pair(batch, module.generator(batch["input"], batch["condition"]))
        torch.manual_seed(2)  # the penalty's interpolation draws
        logs = [module._critic_step(opt, pair) for _ in range(n)]
        assert int(module.critic_updates) == n and "critic_updates" in module.state_dict()
        return logs

    lazy, eager = critic_updates(3, 6), critic_updates(1, 1)
    assert [("gp" in log) for log in lazy] == [True, False, False, True, False, False]

    def penalty(log: dict) -> float:
        return float((log["loss_d"] + log["wasserstein"]).detach())  # loss_d = -W (+ penalty)

    assert penalty(lazy[1]) == pytest.approx(0.0, abs=1e-6)
    assert penalty(eager[0]) > 0
    assert penalty(lazy[0]) == pytest.approx(3 * penalty(eager[0]), rel=1e-5)
    assert float(lazy[0]["gp"]) == pytest.approx(float(eager[0]["gp"]), rel=1e-5)


def test_dataset_grid_other_than_the_model_is_refused(dataset, tmp_path):
    cfg = tiny_cfg(dataset, tmp_path, "model.resolution=32")
    with pytest.raises(UserError, match="16³ grid but the model is 32³"):
        train(cfg)


def test_corrupt_shard_is_refused_in_one_line(tmp_path):
    path = make_dataset(tmp_path / "bad", n_train=4, n_val=2)
    shard = sorted(path.glob("shard-*.npz"))[0]
    data = bytearray(shard.read_bytes())
    data[100] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(UserError) as info:
        train(tiny_cfg(path, tmp_path))
    assert "corrupt" in str(info.value) and "\n" not in str(info.value)


def test_missing_ckpt_to_resume_is_a_user_error(dataset, tmp_path):
    with pytest.raises(UserError, match="ckpt_path=last"):
        train(tiny_cfg(dataset, tmp_path, "ckpt_path=last"))


def test_paper_style_occupancy_model_trains_and_exports_occupancy(dataset, tmp_path):
    # max-pool encoder, no TSDF head: the readout falls back to the occupancy centroid
    cfg = tiny_cfg(dataset, tmp_path, "logger=none", "model.generator.downsampling=maxpool",
                   "model.generator.tsdf_head=false", "condition=binary", "loss=autoencoder",
                   "trainer.max_epochs=1")
    result = train(cfg)
    loaded = load_generator(result.checkpoint_path)
    assert loaded.output_kind == "occupancy" and loaded.readout_kind == "fraction"
    assert loaded.encoder.kind == "binary"
    assert np.isfinite(result.monitor_value)
    assert "train/gp" not in result.metrics  # beta = 1: the critic never ran
    grids = np.zeros((1, R, R, R), bool)
    probability = loaded.predict(grids, np.array([[0, 80.0, 0.12]]))
    assert probability.min() >= 0 and probability.max() <= 1


def test_a_local_condition_encoding_with_untrained_nodes_warns(dataset):
    from defonet.data.datamodule import DefoDataModule

    # 64 hat nodes over a few dozen training loads: some nodes get no training sample
    module = DefoDataModule(dataset, resolution=16, condition_kind="hat", condition_bins=64)
    with pytest.warns(UserWarning, match=r"no training sample reaches \d+ of its levels \(force_n at"):
        module.setup("fit")
    coarse = DefoDataModule(dataset, resolution=16, condition_kind="hat", condition_bins=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        coarse.setup("fit")


def test_a_resume_refuses_other_data_another_model_or_a_cut_checkpoint(dataset, tmp_path):
    train(tiny_cfg(dataset, tmp_path, "logger=none", "trainer.max_epochs=1",
                   "image_every_n_epochs=0"))
    model_dir = tmp_path / "model"
    exported = (model_dir / "generator.pt").read_bytes()
    other = make_dataset(tmp_path / "other", n_train=4, n_val=2, seed=1)
    with pytest.raises(UserError, match="trained on dataset .* data.path now holds"):
        train(tiny_cfg(other, tmp_path, "logger=none", "trainer.max_epochs=2", "ckpt_path=last"))
    with pytest.raises(UserError, match=r"model config differs .*model\.generator"):
        train(tiny_cfg(dataset, tmp_path, "logger=none", "trainer.max_epochs=2", "ckpt_path=last",
                       "model.generator.latent_dim=8"))
    with pytest.raises(UserError, match=r"loss config differs .*loss\.beta"):
        train(tiny_cfg(dataset, tmp_path, "logger=none", "trainer.max_epochs=2", "ckpt_path=last",
                       "loss.beta=0.5"))
    last = model_dir / "lightning" / "last.ckpt"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    with pytest.raises(UserError, match="not a readable checkpoint"):
        train(tiny_cfg(dataset, tmp_path, "logger=none", "trainer.max_epochs=2", "ckpt_path=last"))
    assert (model_dir / "generator.pt").read_bytes() == exported  # nothing was overwritten


@pytest.fixture(scope="module")
def autoencoder(dataset, tmp_path_factory):
    """A tiny autoencoder (beta = 1), trained once for the fine-tune tests."""
    work = tmp_path_factory.mktemp("autoencoder")
    train(tiny_cfg(dataset, work, "loss=autoencoder", "trainer.max_epochs=3",
                   "image_every_n_epochs=0", "logger=none"))
    return work / "model" / "generator.pt"


def test_a_fine_tune_from_the_autoencoder_starts_at_its_validation_and_cannot_end_worse(
        dataset, autoencoder, tmp_path):
    from defonet.models.checkpoint import generator_weights_sha256

    recorded = json.loads((autoencoder.parent / "train_metrics.json").read_text())
    cfg = tiny_cfg(dataset, tmp_path, f"init_from={autoencoder}", "trainer.max_epochs=2",
                   "image_every_n_epochs=0", "logger=none", "optim=finetune")
    train(cfg)
    report = json.loads((tmp_path / "model" / "train_metrics.json").read_text())
    initial, *epochs = report["history"]
    assert initial["epoch"] == -1 and [e["epoch"] for e in epochs] == [0, 1]
    # Epoch 0 (before any step) scores the autoencoder's exported weights as they are.
    monitor = "val/deflection_error_vox"
    assert initial[monitor] == pytest.approx(recorded["best_value"], rel=1e-6)
    # The export is the best of the initialisation and the fine-tuned epochs, the initial
    # weights kept unless an epoch beats them by monitor.initial_margin (5 %).
    assert report["best_value"] <= initial[monitor]
    best_trained = min(h[monitor] for h in epochs)
    if best_trained < 0.95 * initial[monitor]:
        assert report["best_value"] == best_trained
    else:
        assert report["best_epoch"] == -1 and report["best_value"] == initial[monitor]
    if report["best_epoch"] == -1:
        assert generator_weights_sha256(tmp_path / "model" / "generator.pt") == \
            generator_weights_sha256(autoencoder)


def _on_another_grid(checkpoint, out):
    """The same weights, recorded as trained on a grid of another pitch."""
    payload = torch.load(checkpoint, weights_only=True)
    meta = json.loads(payload["meta_json"])
    meta["grid"]["pitch_m"] *= 2
    payload["meta_json"] = json.dumps(meta)
    torch.save(payload, out)
    return out


@pytest.mark.parametrize("override, named", [
    ("model.generator.channels=[4,8]", "model.generator"),
    ("condition=binary", "condition encoding"),
    ("", "grid"),
])
def test_init_from_another_model_grid_or_encoding_is_refused_in_one_line(
        dataset, autoencoder, tmp_path, override, named):
    start = autoencoder if override else _on_another_grid(autoencoder, tmp_path / "other.pt")
    cfg = tiny_cfg(dataset, tmp_path, f"init_from={start}", "logger=none",
                   *([override] if override else []))
    with pytest.raises(UserError) as info:
        train(cfg)
    message = str(info.value)
    assert "init_from=" in message and named in message and "\n" not in message
    assert not (tmp_path / "model" / "generator.pt").exists()


def test_init_from_a_missing_file_is_refused(dataset, tmp_path):
    cfg = tiny_cfg(dataset, tmp_path, f"init_from={tmp_path / 'nothing.pt'}", "logger=none")
    with pytest.raises(UserError, match="init_from=.*no generator.pt"):
        train(cfg)


def test_the_initial_weights_are_replaced_only_by_a_gain_beyond_the_margin():
    from types import SimpleNamespace

    from defonet.training import INITIAL_EPOCH, GeneratorExport

    export = GeneratorExport(".", {}, SimpleNamespace(), "h", "val/x", "min", initial_margin=0.05)
    assert export._improves(1.0, initial=True)  # nothing yet: the initial weights are the best
    export.best, export.best_epoch = 1.0, INITIAL_EPOCH
    assert not export._improves(0.97, initial=False)  # 3 %: within validation noise
    assert export._improves(0.94, initial=False)
    export.best, export.best_epoch = 0.94, 2  # once a trained epoch leads, any gain counts
    assert export._improves(0.939, initial=False)
    highest = GeneratorExport(".", {}, SimpleNamespace(), "h", "val/iou", "max", 0.05)
    highest.best, highest.best_epoch = 0.80, INITIAL_EPOCH
    assert not highest._improves(0.83, initial=False) and highest._improves(0.85, initial=False)
    # a null margin scores the initial weights but never exports them: the first trained
    # epoch is the export, however it compares
    trained_only = GeneratorExport(".", {}, SimpleNamespace(), "h", "val/x", "min", None)
    assert not trained_only._improves(0.5, initial=True)
    assert trained_only._improves(9.0, initial=False)


class RatesSeen(Callback):
    """The generator's and the critic's rate in each epoch, as the optimisers hold them."""

    def __init__(self):
        self.generator, self.critic = [], []

    def on_train_epoch_end(self, trainer, pl_module):
        opt_g, opt_d = trainer.optimizers
        self.generator.append(opt_g.param_groups[0]["lr"])
        self.critic.append(opt_d.param_groups[0]["lr"])


def test_a_fine_tune_lowers_its_rate_toward_zero_over_its_budget(dataset, tmp_path):
    rates = RatesSeen()
    cfg = tiny_cfg(dataset, tmp_path, "logger=none", "optim=finetune",
                   "optim.lr_anneal_fraction=1.0", "trainer.max_epochs=3",
                   "image_every_n_epochs=0")
    train(cfg, extra_callbacks=[rates])
    assert rates.generator == pytest.approx([cfg.optim.lr * k / 4 for k in (3, 2, 1)])
    assert rates.critic == pytest.approx([cfg.optim.critic_lr] * 3)
    # the fine-tune falls to zero by default; the bridge's keeps its constant rate
    assert compose("train", ["+experiment=foam", "optim=finetune"]).optim.lr_anneal_fraction == 1.0
    assert compose("train", ["+experiment=bridge", "optim=finetune"]).optim.lr_anneal_fraction == 0.0
