"""Kill -9 and resume: a killed `simulate` leaves no dataset behind and a rerun completes it; a
killed `train` resumes with `ckpt_path=last` at the saved step with the saved optimiser state and
its MLflow run is not left RUNNING; a killed sweep worker's real training trial is failed and
the study still ends with exactly the requested number of complete trials.

Every victim is a real entry script in its own process group, killed with SIGKILL (no handler
runs: what a power cut or the OOM killer does)."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from factories import make_dataset, process_train_overrides, subprocess_env
from process_support import kill_group, start_process

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


# -- processes ---------------------------------------------------------------------------
def start(argv: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    return start_process(argv, cwd, log, env=subprocess_env())


kill9 = kill_group


def wait_for(condition, proc: subprocess.Popen, log: Path, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        if proc.poll() is not None:
            raise AssertionError(f"finished (rc {proc.returncode}) before {what}: "
                                 f"{log.read_text()[-2000:]}")
        time.sleep(0.05)
    kill9(proc)
    raise AssertionError(f"timed out waiting for {what}: {log.read_text()[-2000:]}")


# -- simulate ---------------------------------------------------------------------------------
def test_killed_simulate_leaves_no_dataset_and_a_rerun_completes_it(tmp_path):
    from defonet.data.dataset import open_dataset
    from defonet.errors import DataError

    out = tmp_path / "ds"
    argv = [PYTHON, str(ROOT / "src" / "simulate.py"), "dataset=tiny", "n_samples=10",
            "dataset.samples_per_shard=2", f"out={out}", "progress=false"]
    victim = start(argv, tmp_path, tmp_path / "victim.log")

    def some_shards_written() -> bool:
        return any(p.name.startswith("shard-") for p in tmp_path.glob("ds.partial-*/*"))

    wait_for(some_shards_written, victim, tmp_path / "victim.log", 180, "the first shard")
    kill9(victim)
    # Shards were on disk when it died, yet no dataset is visible under its name.
    assert not out.exists()
    with pytest.raises(DataError, match="not found"):
        open_dataset(out)

    rerun = subprocess.run(argv, cwd=tmp_path, env=subprocess_env(), capture_output=True,
                           text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    dataset = open_dataset(out)
    assert len(dataset) == 10
    assert sorted(p.name for p in out.iterdir()) == [
        ".defonet-output.json", "manifest.json", *[f"shard-{k:05d}.npz" for k in range(5)]]
    assert all(np.isfinite(m["meta"]["max_deflection_m"]) for m in dataset.samples_meta)
    # The dead writer's staging folder must not linger beside the dataset either.
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("ds."))
    assert leftovers == [], f"stale staging folders of a killed run: {leftovers}"


def all_runs(client) -> list:
    return client.search_runs([e.experiment_id for e in client.search_experiments()])


# -- train ------------------------------------------------------------------------------------
def _checkpoint_state(path: Path) -> dict:
    import torch

    # Lightning's own checkpoint (our file, written by this test's victim), not a user input.
    return torch.load(path, map_location="cpu", weights_only=False)


def test_the_next_training_closes_runs_left_running_by_dead_processes(tmp_path):
    # What a kill -9 leaves behind, made by hand: RUNNING runs tagged with their process. Only
    # the one whose process is gone on this host is closed; a live one, another host's and an
    # untagged one stay as they are.
    from mlflow.tracking import MlflowClient

    from defonet.config import compose
    from defonet.tracking import HOST_TAG, PID_TAG, close_dead_runs, worker_identity
    from defonet.training import train
    from factories import tiny_train_overrides

    work = tmp_path / "run"
    uri = f"sqlite:///{work / 'mlflow.db'}"
    work.mkdir()
    client = MlflowClient(uri)
    experiment = client.create_experiment("defonet-bridge",
                                          artifact_location=(work / "mlartifacts").as_uri())
    gone = subprocess.Popen([PYTHON, "-c", "pass"])
    gone.wait()
    host = worker_identity()[HOST_TAG]

    def running_run(tags=None) -> str:
        return client.create_run(experiment, tags=tags or {}).info.run_id

    dead = running_run({HOST_TAG: host, PID_TAG: str(gone.pid)})
    alive = running_run({HOST_TAG: host, PID_TAG: str(os.getpid())})
    elsewhere = running_run({HOST_TAG: "another-host", PID_TAG: str(gone.pid)})
    untagged = running_run()
    assert close_dead_runs(uri, "no-such-experiment") == []

    result = train(compose("train", tiny_train_overrides(
        make_dataset(tmp_path / "data", n_train=8, n_val=4), work, "trainer.max_epochs=1",
        "image_every_n_epochs=0")))

    status = {run_id: client.get_run(run_id).info.status
              for run_id in (dead, alive, elsewhere, untagged, result.run_id)}
    assert status == {dead: "KILLED", alive: "RUNNING", elsewhere: "RUNNING",
                      untagged: "RUNNING", result.run_id: "FINISHED"}
    assert "ended without closing" in client.get_run(dead).data.tags["defonet.closed_because"]
    # the new run names its own process, so a later training can tell whether it died
    assert client.get_run(result.run_id).data.tags[PID_TAG] == str(os.getpid())


def test_killed_training_resumes_at_the_saved_step_with_its_optimiser_state(tmp_path):
    import torch
    from lightning.pytorch.callbacks import Callback
    from mlflow.tracking import MlflowClient

    from defonet.config import compose
    from defonet.training import train

    dataset = make_dataset(tmp_path / "data", n_train=16, n_val=8)
    work = tmp_path / "run"
    last = work / "model" / "lightning" / "last.ckpt"
    argv = [PYTHON, str(ROOT / "src" / "train.py"),
            *process_train_overrides(dataset, work, "trainer.max_epochs=200")]
    victim = start(argv, tmp_path, tmp_path / "victim.log")
    wait_for(last.is_file, victim, tmp_path / "victim.log", 240, "the first last.ckpt")
    time.sleep(0.5)  # let it get into the next epoch: the kill lands mid-epoch
    kill9(victim)
    killed_at_ms = time.time() * 1000

    saved = _checkpoint_state(last)
    saved_step, saved_epoch = int(saved["global_step"]), int(saved["epoch"])
    assert saved_step > 0
    client = MlflowClient(f"sqlite:///{work / 'mlflow.db'}")
    [killed_run] = all_runs(client)
    run_id = killed_run.info.run_id
    assert killed_run.info.status == "RUNNING"  # what a kill -9 leaves behind

    class FirstStep(Callback):
        """What the resumed trainer holds before its first step."""

        def on_train_start(self, trainer, pl_module):
            self.global_step = trainer.global_step
            self.epoch = trainer.current_epoch
            # a copy: state_dict() hands out the live tensors, which training then updates
            self.optimisers = [copy.deepcopy(o.state_dict()) for o in trainer.optimizers]

    probe = FirstStep()
    resumed = train(compose("train", process_train_overrides(
        dataset, work, f"trainer.max_epochs={saved_epoch + 3}", "ckpt_path=last")),
        extra_callbacks=[probe])

    assert probe.global_step == saved_step
    assert probe.epoch == saved_epoch + 1  # the checkpoint is written at an epoch's end
    assert len(probe.optimisers) == len(saved["optimizer_states"]) >= 1
    for live, stored in zip(probe.optimisers, saved["optimizer_states"], strict=True):
        assert live["state"].keys() == stored["state"].keys() and live["state"]
        for key, slot in stored["state"].items():
            assert torch.equal(live["state"][key]["exp_avg"], slot["exp_avg"])
            assert torch.equal(live["state"][key]["exp_avg_sq"], slot["exp_avg_sq"])
    final = _checkpoint_state(last)
    # Lightning stores the finished epoch or, when its end-of-fit save comes after the epoch
    # counter advanced, the next one; either way the resumed run trained on to max_epochs.
    assert int(final["epoch"]) in (saved_epoch + 2, saved_epoch + 3)
    assert int(final["global_step"]) > saved_step

    # One MLflow run, continued (not a second one), and no run left RUNNING.
    assert resumed.run_id == run_id
    [run] = all_runs(client)
    assert run.info.run_id == run_id and run.info.status == "FINISHED"
    history = client.get_metric_history(run_id, "val/deflection_error_vox")
    # One curve across the kill: a value per epoch, logged before and after it.
    assert len({int(m.step) for m in history}) == saved_epoch + 3
    stamps_ms = sorted(m.timestamp for m in history)
    assert stamps_ms[0] < killed_at_ms < stamps_ms[-1]


# -- sweep ------------------------------------------------------------------------------------
def test_killed_sweep_with_real_training_fails_the_trial_and_finishes_the_study(tmp_path):
    """tests/test_sweep_workers.py kills a worker running a fake trainer; here each trial is
    the real `defonet.training.train` (Lightning + its MLflow child run)."""
    import optuna
    from mlflow.tracking import MlflowClient
    from optuna.trial import TrialState

    from defonet.sweeps import run_sweep, sweep_from_overrides

    dataset = make_dataset(tmp_path / "data", n_train=8, n_val=4)
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    train_overrides = [o for o in process_train_overrides(dataset, tmp_path)[1:]
                       if not o.startswith(("paths.model_dir", "logger.tracking_uri"))]

    def overrides(max_epochs: int) -> list[str]:
        items = ",".join(f"'{o}'" for o in [*train_overrides, f"trainer.max_epochs={max_epochs}"])
        return ["sweep=tiny", f"sweep.storage={storage}", f"sweep.tracking_uri={uri}",
                f"sweep.output_dir={tmp_path / 'out'}", "sweep.n_trials=2",
                "sweep.heartbeat_interval_s=5", "sweep.grace_period_s=10",
                f"sweep.train_overrides=[{items}]"]

    victim = start([PYTHON, str(ROOT / "src" / "sweep.py"), *overrides(500)], tmp_path,
                   tmp_path / "victim.log")

    def first_trial_training() -> bool:
        try:
            trials = optuna.load_study(study_name="tiny", storage=storage).trials
        except Exception:
            return False
        return bool(trials) and "mlflow_run_id" in trials[0].user_attrs and any(
            (tmp_path / "out").rglob("last.ckpt"))

    wait_for(first_trial_training, victim, tmp_path / "victim.log", 240, "trial 0 training")
    kill9(victim)
    killed = optuna.load_study(study_name="tiny", storage=storage).trials[0]
    assert killed.state == TrialState.RUNNING

    # The rerun trains 1 epoch instead of 500, another trial config: it must say so to join.
    spec, _ = sweep_from_overrides([*overrides(1), "sweep.resume=force"])
    result = run_sweep(spec)
    trials = optuna.load_study(study_name="tiny", storage=storage).trials
    assert trials[0].state == TrialState.FAIL
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert len(complete) == 2 == result.n_complete
    assert all(np.isfinite(t.value) for t in complete)
    assert not [t for t in trials if t.state == TrialState.RUNNING]

    client = MlflowClient(uri)
    runs = all_runs(client)
    assert runs and all(r.info.status != "RUNNING" for r in runs)
    assert client.get_run(killed.user_attrs["mlflow_run_id"]).info.status == "FAILED"
    # its retry inherited the killed trial's user attrs, but not the verdict that it was killed
    (retry,) = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert killed.number != retry.number and retry.state == TrialState.COMPLETE
    assert trials[0].user_attrs["killed"] is True and retry.user_attrs["killed"] is False
    assert retry.user_attrs["mlflow_run_id"] != killed.user_attrs["mlflow_run_id"]
