"""Helpers for the sweep tests (no tests here): a fake train config tree and a tiny but real
Lightning `train` with the contract's signature, so the sweep machinery (pruning callback,
MLflow child runs, kill and resume, parallel workers) is exercised in a second per trial.

The fake's validation error is a known bowl over the searched values, falling per epoch:
    err(epoch) = 1 + 4 (alpha − 0.7)² + 0.3·|condition_layer − 1| + 0.01·seed, × (1 + 1/(epoch+1))
so the best alpha and the best layer are known to the tests.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

FAKE_TRAIN_FN = "sweep_support:fake_train"
TESTS_DIR = Path(__file__).resolve().parent


@functools.cache
def _template_store(folder: Path) -> Path:
    """An empty, initialised MLflow sqlite store in `folder` (creating its tables takes seconds)."""
    from mlflow.tracking import MlflowClient

    path = folder / "mlflow-template.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


def fresh_tracking_uri(folder: Path) -> str:
    """A new MLflow sqlite store in `folder`: a copy of the initialised template, kept once per
    pytest session folder (the parent of every tmp_path), so pytest removes it with the rest; a
    folder of its own under /tmp was left behind by every test process."""
    target = Path(folder) / "mlflow.db"
    shutil.copyfile(_template_store(Path(folder).resolve().parent), target)
    return f"sqlite:///{target}"


def fake_error(alpha: float, condition_layer: int, seed: int, epoch: int) -> float:
    bowl = 1.0 + 4.0 * (alpha - 0.7) ** 2 + 0.3 * abs(condition_layer - 1) + 0.01 * seed
    return bowl * (1.0 + 1.0 / (epoch + 1))


def write_fake_conf(root: Path, tracking_uri: str, **fake) -> Path:
    """A train config tree with the keys the sweep YAMLs override (and a `condition` group)."""
    conf = root / "conf"
    (conf / "condition").mkdir(parents=True, exist_ok=True)
    (conf / "experiment").mkdir(exist_ok=True)
    for kind in ("onehot", "binary", "continuous", "hat"):
        (conf / "condition" / f"{kind}.yaml").write_text(yaml.safe_dump({"kind": kind}))
    (conf / "experiment" / "fake.yaml").write_text(
        "# @package _global_\nexperiment_name: fake\n")
    train = {
        "defaults": [{"condition": "onehot"}, "_self_"],
        "seed": 0,
        "experiment_name": "base",
        "logger": {"tracking_uri": tracking_uri, "experiment_name": "fake-sweeps"},
        "loss": {"alpha": 0.5, "beta": 0.9},
        "optim": {"lr": 1e-3},
        "model": {"critic": {"channels": [4, 8], "condition_layer": 1}},
        "trainer": {"max_epochs": 3},
        "paths": {"model_dir": str(root / "models" / "default")},
        "fake": {"fail_below_alpha": 0.2, "sleep_s": 0.0, **fake},
    }
    (conf / "train.yaml").write_text(yaml.safe_dump(train, sort_keys=False))
    return conf


@dataclass
class FakeTrainResult:
    monitor_value: float
    checkpoint_path: Path
    run_id: str
    metrics: dict = field(default_factory=dict)


def fake_train(cfg, extra_callbacks=(), mlflow_parent_run_id=None) -> FakeTrainResult:
    """A real Lightning fit of one scalar, logging the known error curve to an MLflow run."""
    import lightning.pytorch as pl
    import torch
    from lightning.pytorch.loggers import MLFlowLogger

    alpha = float(cfg.loss.alpha)
    layer = int(cfg.model.critic.condition_layer)
    seed = int(cfg.seed)
    fail = float(cfg.fake.fail_below_alpha)
    sleep_s = float(cfg.fake.sleep_s)

    class Bowl(pl.LightningModule):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))

        def training_step(self, batch, batch_idx):
            if alpha < fail:
                raise RuntimeError(f"fake divergence at alpha={alpha}")
            if sleep_s:
                time.sleep(sleep_s)
            return (self.w - 1.0).pow(2).sum()

        def validation_step(self, batch, batch_idx):
            self.log("val/deflection_error_vox", fake_error(alpha, layer, seed, self.current_epoch))
            self.log("val/iou", 1.0 / fake_error(alpha, layer, seed, self.current_epoch))

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=float(cfg.optim.lr))

    from defonet.training import lightning_checkpoints

    model_dir = Path(str(cfg.paths.model_dir))
    for path in lightning_checkpoints(model_dir):  # as a real training leaves beside its model
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"a Lightning checkpoint")
    data = torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.zeros(2, 1)), batch_size=1)
    tags = {"mlflow.parentRunId": mlflow_parent_run_id} if mlflow_parent_run_id else {}
    logger = MLFlowLogger(experiment_name=str(cfg.logger.experiment_name),
                          tracking_uri=str(cfg.logger.tracking_uri), tags=tags)
    trainer = pl.Trainer(max_epochs=int(cfg.trainer.max_epochs), logger=logger,
                         callbacks=list(extra_callbacks), enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False,
                         num_sanity_val_steps=0, accelerator="cpu", devices=1)
    trainer.fit(Bowl(), data, data)
    value = float(trainer.callback_metrics["val/deflection_error_vox"])
    checkpoint = model_dir / "generator.pt"
    checkpoint.write_text(json.dumps({"alpha": alpha, "layer": layer, "seed": seed}))
    return FakeTrainResult(value, checkpoint, logger.run_id, {"val/deflection_error_vox": value})


def fake_test_metrics(cfg, result) -> dict:
    """Test metrics a little worse than validation, from the trial's own 'checkpoint'."""
    saved = json.loads(Path(result.checkpoint_path).read_text())
    error = fake_error(saved["alpha"], saved["layer"], saved["seed"], 10) + 0.05
    return {"test/deflection_error_vox": error, "test/iou": 1.0 / error}


def subprocess_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS_DIR), env.get("PYTHONPATH", "")])
    return env
