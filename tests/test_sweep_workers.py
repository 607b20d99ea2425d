"""Sweep workers as separate processes (`python src/sweep.py`): two workers share one study (an
sqlite database or an Optuna journal file), a killed worker's trial is failed and re-run on
resume, and a bad setting is one line + exit 2."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from defonet.sweeps import run_sweep, sweep_from_overrides
from sweep_support import FAKE_TRAIN_FN, fresh_tracking_uri, subprocess_env, write_fake_conf

ROOT = Path(__file__).resolve().parents[1]
SWEEP = [sys.executable, str(ROOT / "src" / "sweep.py")]


#: the storages a study's workers can share without a server
STORAGES = {"sqlite": "sqlite:///{folder}/optuna.db", "journal": "journal://{folder}/optuna.journal"}


def storage_url(kind: str, folder: Path) -> str:
    return STORAGES[kind].format(folder=folder)


def open_storage(url: str):
    """What Optuna opens for `url` (a journal is not a URL Optuna parses itself)."""
    if url.startswith("journal:"):
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        return JournalStorage(JournalFileBackend(url.removeprefix("journal://")))
    return url


def overrides(tmp_path, conf, n_trials, *extra, storage_kind="sqlite") -> list[str]:
    return ["sweep=tiny", f"sweep.storage={storage_url(storage_kind, tmp_path)}",
            f"sweep.train_conf_dir={conf}", f"sweep.train_fn={FAKE_TRAIN_FN}",
            f"sweep.output_dir={tmp_path / 'out'}", "sweep.experiment=null",
            f"sweep.n_trials={n_trials}", "sweep.heartbeat_interval_s=5",
            "sweep.grace_period_s=10", *extra]


def study_runs(client, study_name):
    runs = client.search_runs(
        [e.experiment_id for e in client.search_experiments()],
        filter_string=f"tags.`optuna.study_name` = '{study_name}'")
    parents = [r for r in runs if r.data.tags.get("defonet.role") == "study"]
    children = [r for r in runs if r.data.tags.get("defonet.role") == "trial"]
    return parents, children


@pytest.mark.parametrize("storage_kind", sorted(STORAGES))
def test_two_workers_finish_the_requested_trials_together_without_duplicates(tmp_path,
                                                                             storage_kind):
    """A worker process and this process share one study of 6 trials."""
    tracking_uri = fresh_tracking_uri(tmp_path)
    conf = write_fake_conf(tmp_path, tracking_uri, sleep_s=0.15)
    storage = open_storage(storage_url(storage_kind, tmp_path))
    MlflowClient(tracking_uri).search_experiments()  # create the store's tables once, up front
    args = overrides(tmp_path, conf, 6, "sweep.train_overrides=[]", storage_kind=storage_kind)
    other = subprocess.Popen(SWEEP + args + ["worker=1"], cwd=tmp_path, env=subprocess_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: trials_of(storage), "the other worker never started a trial")
        spec, _ = sweep_from_overrides(args)
        mine = run_sweep(spec, worker=0)
        _out, err = other.communicate(timeout=120)
    finally:
        if other.poll() is None:
            other.kill()
    assert other.returncode == 0, err[-2000:]

    study = optuna.load_study(study_name="tiny", storage=storage)
    counted = [t for t in study.trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(counted) == 6
    assert not [t for t in study.trials if t.state == TrialState.RUNNING]
    surplus = [t for t in study.trials if t.state == TrialState.FAIL]
    assert all(t.user_attrs.get("surplus") for t in surplus)  # a lost race, never a duplicate
    pids = {t.user_attrs["worker_pid"] for t in counted}
    assert len(pids) == 2 and os.getpid() in pids and 0 < len(mine.ran_here) < 6
    assert len({tuple(sorted(t.params.items())) for t in counted}) == 6

    parents, children = study_runs(MlflowClient(tracking_uri), "tiny")
    assert len(parents) == 1
    trial_numbers = sorted(int(r.data.tags["optuna.trial_number"]) for r in children)
    assert trial_numbers == sorted(t.number for t in counted)
    assert all(r.data.tags["mlflow.parentRunId"] == parents[0].info.run_id for r in children)
    assert all(r.info.status != "RUNNING" for r in children + parents)


def trials_of(storage):
    try:
        return optuna.load_study(study_name="tiny", storage=storage).trials
    except Exception:  # not created yet
        return []


def wait_for(condition, message, timeout_s=90.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(message)


@pytest.mark.parametrize("storage_kind", sorted(STORAGES))
def test_a_killed_worker_is_resumed_with_its_trial_failed_and_rerun(tmp_path, storage_kind):
    """What `kill -9` leaves behind (a RUNNING trial of a dead pid with a RUNNING child run,
    the same state a real SIGKILL of a worker process leaves) is failed and re-run: on a
    journal too, which keeps no heartbeats (the dead pid is what tells)."""
    tracking_uri = fresh_tracking_uri(tmp_path)
    conf = write_fake_conf(tmp_path, tracking_uri)
    storage = open_storage(storage_url(storage_kind, tmp_path))
    no_pruning = ("sweep.train_overrides=[]", "sweep.pruner.kind=none")
    spec, _ = sweep_from_overrides(overrides(tmp_path, conf, 1, *no_pruning,
                                             storage_kind=storage_kind))
    run_sweep(spec)  # one complete trial, and the study's parent run
    study = optuna.load_study(study_name="tiny", storage=storage)
    parent_id = study.user_attrs["mlflow_parent_run_id"]
    gone_pid = subprocess.Popen(["true"])
    gone_pid.wait()
    trial = study.ask()
    killed_params = {"alpha": trial.suggest_float("alpha", 0.5, 0.95),
                     "lr": trial.suggest_float("lr", 1e-4, 1e-3, log=True)}
    client = MlflowClient(tracking_uri)
    orphan = client.create_run(client.get_run(parent_id).info.experiment_id,
                               tags={"mlflow.parentRunId": parent_id})
    for key, value in {"worker_host": os.uname().nodename, "worker_pid": gone_pid.pid,
                       "mlflow_run_id": orphan.info.run_id}.items():
        trial.set_user_attr(key, value)

    spec, _ = sweep_from_overrides(overrides(tmp_path, conf, 3, *no_pruning,
                                             storage_kind=storage_kind))
    result = run_sweep(spec)
    trials = optuna.load_study(study_name="tiny", storage=storage).trials
    assert trials[1].state == TrialState.FAIL and trials[1].user_attrs["killed"]
    assert trials[2].params == killed_params  # the killed trial re-run with its parameters
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL] + \
        [TrialState.COMPLETE] * 2
    assert result.n_complete == 3 and result.ran_here == [2, 3]
    dead_run = client.get_run(orphan.info.run_id)
    assert dead_run.info.status == "FAILED" and dead_run.data.tags["optuna.state"] == "FAIL"
    parents, children = study_runs(client, "tiny")
    assert len(parents) == 1
    assert all(r.info.status != "RUNNING" for r in children + parents)


def test_a_trial_killed_before_it_named_its_worker_is_retried_after_the_grace_period(tmp_path):
    """kill -9 between Optuna creating a trial and the objective recording its worker leaves a
    RUNNING trial that names no process (the kill campaign hit it once in 20 points). It held
    a slot forever and the rerun stopped one trial short; now it is failed and re-run once
    older than the grace period."""
    tracking_uri = fresh_tracking_uri(tmp_path)
    conf = write_fake_conf(tmp_path, tracking_uri)
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"

    def args(n_trials):
        return [o.replace("sweep.grace_period_s=10", "sweep.grace_period_s=2")
                for o in overrides(tmp_path, conf, n_trials, "sweep.train_overrides=[]",
                                   "sweep.pruner.kind=none")]

    spec, _ = sweep_from_overrides(args(1))
    run_sweep(spec)
    optuna.load_study(study_name="tiny", storage=storage).ask()  # RUNNING, no worker, no params
    spec, _ = sweep_from_overrides(args(2))
    started = time.monotonic()
    result = run_sweep(spec)
    trials = optuna.load_study(study_name="tiny", storage=storage).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL,
                                         TrialState.COMPLETE]
    assert trials[1].user_attrs["killed"] and result.n_complete == 2
    assert result.ran_here == [2] and time.monotonic() - started >= 2


def test_entry_script_reports_a_bad_setting_in_one_line(tmp_path):
    out = subprocess.run(SWEEP + ["sweep=tiny", "sweep.sampler=annealing"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "sweep.sampler" in lines[0] and "Traceback" not in out.stderr
