"""Data-parallel training: `trainer=ddp` runs 2 CPU processes (gloo) and learns as well as one
process given the same effective batch (2 × 4 vs 1 × 8) and number of epochs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from factories import make_dataset, process_train_overrides, subprocess_env

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
EPOCHS = 12


def loss_curve(work: Path, metric: str = "val/loss_ae") -> list[float]:
    """The per-epoch validation loss of the one run in `work`'s MLflow store."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{work / 'mlflow.db'}")
    [run] = client.search_runs([e.experiment_id for e in client.search_experiments()])
    history = sorted(client.get_metric_history(run.info.run_id, metric), key=lambda m: m.step)
    return [m.value for m in history]


def run_training(dataset: Path, work: Path, *extra: str) -> subprocess.Popen:
    # The autoencoder loss at a higher constant learning rate: a clear learning signal within
    # a few dozen steps (the GAN term only adds noise to the comparison).
    argv = [PYTHON, str(ROOT / "src" / "train.py"),
            *process_train_overrides(dataset, work, f"trainer.max_epochs={EPOCHS}",
                                  "loss=autoencoder", "optim.lr_initial=2e-3", "optim.lr=2e-3",
                                  *extra)]
    work.mkdir(parents=True)
    return subprocess.Popen(argv, cwd=work, env=subprocess_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_ddp_on_two_cpu_processes_learns_as_well_as_one(tmp_path):
    dataset = make_dataset(tmp_path / "data", n_train=16, n_val=8)
    # Same effective batch (2 x 2 vs 4), so both take the same optimiser steps per epoch.
    ddp = run_training(dataset, tmp_path / "ddp", "trainer=ddp", "data.batch_size=2")
    single = run_training(dataset, tmp_path / "single", "data.batch_size=4")
    logs = {}
    for name, proc in (("ddp", ddp), ("single", single)):
        logs[name], _ = proc.communicate(timeout=600)
        assert proc.returncode == 0, logs[name][-3000:]
    assert "MEMBER: 2/2" in logs["ddp"]  # two ranks really joined the process group

    curves = {n: loss_curve(tmp_path / n) for n in ("ddp", "single")}
    for name, curve in curves.items():
        assert len(curve) == EPOCHS, (name, curve)
        assert curve[-1] < 0.5 * curve[0], (name, curve)  # it learns
    drop = curves["single"][0] - curves["single"][-1]
    # ... and as well as one process: the final losses agree to a fifth of what was learned.
    assert abs(curves["ddp"][-1] - curves["single"][-1]) <= 0.2 * drop, curves
    reports = {n: json.loads((tmp_path / n / "model" / "train_metrics.json").read_text())
               for n in ("ddp", "single")}
    assert all(r["epochs_run"] == EPOCHS for r in reports.values())
