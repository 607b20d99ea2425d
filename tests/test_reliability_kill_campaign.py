"""The kill -9 campaign: simulate, import, train and a sweep are each killed at seeded random
moments and then rerun, and the outcome is checked as a user would check it.

- simulate, import: the rerun's dataset is byte-identical to an uninterrupted run's (shards and
  manifest; the marker file names its creator and is left out), and no staging folder lingers;
- train: the rerun (`ckpt_path=last` when a last.ckpt survived, else `overwrite=true`) trains to
  max_epochs, its generator loads, no temp file is left and no MLflow run stays RUNNING;
- sweep: the rerun ends the study with exactly n_trials finished trials (complete or pruned),
  none RUNNING, each with its own MLflow run, and no MLflow run left RUNNING.

The kill time of each point is uniform over the uninterrupted run's duration (startup
included: a kill during the imports is a point too). `make test` runs
`DEFONET_KILL_POINTS` (default 1) points of simulate and import; `make faults` runs 20 points of
every command (`DEFONET_KILL_CAMPAIGN=long`). tests/test_reliability_kill_resume.py holds the
single, targeted kills (mid-shard, mid-epoch, mid-trial) that always run."""

from __future__ import annotations

import hashlib
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

from factories import make_dataset, process_train_overrides, subprocess_env
from process_support import kill_group, start_process

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
LONG = os.environ.get("DEFONET_KILL_CAMPAIGN") == "long"
POINTS = int(os.environ.get("DEFONET_KILL_POINTS", "20" if LONG else "1"))
#: train and sweep points take ~30–60 s each: only the long campaign runs them
only_in_the_long_campaign = pytest.mark.skipif(
    not LONG, reason="train and sweep kill points run in the long campaign only (make faults)")


def kill_times(command: str, reference_s: float, n: int) -> list[float]:
    rng = random.Random(f"kill-campaign-{command}")
    return [rng.uniform(0.0, reference_s) for _ in range(n)]


def run_to_end(argv: list[str], cwd: Path) -> float:
    started = time.monotonic()
    result = subprocess.run(argv, cwd=cwd, env=subprocess_env(), capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return time.monotonic() - started


def kill_at(argv: list[str], cwd: Path, after_s: float) -> bool:
    """Start `argv`, kill its process group `after_s` seconds later; whether it was still
    running (False: it had finished, the point is a clean run)."""
    victim = start_process(argv, cwd, cwd / "victim.log", env=subprocess_env())
    deadline = time.monotonic() + after_s
    while time.monotonic() < deadline and victim.poll() is None:
        time.sleep(0.02)
    running = victim.poll() is None
    kill_group(victim)
    return running


def dataset_bytes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.name != ".defonet-output.json"}


def beside(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(folder.name))


def report(command: str, outcomes: list[str]) -> None:
    """Where the kills landed: appended as JSON lines to $DEFONET_KILL_REPORT (`make faults`
    sets it; pytest-xdist workers cannot print), else printed."""
    line = json.dumps({"command": command, "points": len(outcomes),
                       **{k: outcomes.count(k) for k in sorted(set(outcomes))}})
    path = os.environ.get("DEFONET_KILL_REPORT")
    if path:
        with open(path, "a") as handle:
            handle.write(line + "\n")
    else:
        print(line)


# -- datasets: simulate and import ----------------------------------------------------------
def simulate_argv(out: Path, *extra: str) -> list[str]:
    return [PYTHON, str(ROOT / "src" / "simulate.py"), "dataset=tiny", "n_samples=8",
            "dataset.samples_per_shard=2", "n_jobs=1", f"out={out}", "progress=false", *extra]


def import_argv(export: Path, conditions: Path, out: Path, *extra: str) -> list[str]:
    return [PYTHON, str(ROOT / "src" / "import_dataset.py"), "source=comsol", f"path={export}",
            f"source.conditions={conditions}", "source.expect_resolution=null",
            "source.undeformed_column=0",
            f"out={out}", *extra]


@pytest.fixture(scope="module")
def comsol_export(tmp_path_factory):
    from test_import_comsol import plank, write_csv, write_export

    folder = tmp_path_factory.mktemp("comsol")
    # column 0 the undeformed plank, then one sagging plank per conditions row
    export = write_export(folder / "sweep.txt", [plank(0)] + [plank(1 + k % 3) for k in range(8)])
    conditions = write_csv(folder / "sweep.csv", [
        {"name": f"f{k}", "split": ("train", "val", "test")[k % 3], "force_n": 10.0 * (k + 1),
         "material": "plywood"} for k in range(8)])
    return export, conditions


@pytest.mark.parametrize("command", ["simulate", "import"])
def test_a_dataset_writer_killed_anywhere_reruns_to_the_same_bytes(command, tmp_path,
                                                                   comsol_export):
    def argv(out: Path, *extra: str) -> list[str]:
        if command == "simulate":
            return simulate_argv(out, *extra)
        return import_argv(*comsol_export, out, *extra)

    reference = tmp_path / "reference" / "ds"
    reference.parent.mkdir()
    reference_s = run_to_end(argv(reference), reference.parent)
    expected = dataset_bytes(reference)
    outcomes = []
    for k, after_s in enumerate(kill_times(command, reference_s, POINTS)):
        work = tmp_path / f"point-{k}"
        work.mkdir()
        out = work / "ds"
        was_running = kill_at(argv(out), work, after_s)
        outcomes.append(("staging left" if any(work.glob("ds.partial-*")) else "no output yet")
                        if was_running else "finished first")
        if was_running:
            assert not out.exists() or dataset_bytes(out) == expected  # never a half dataset
        run_to_end(argv(out, "overwrite=true"), work)
        assert dataset_bytes(out) == expected, f"point {k} (kill at {after_s:.2f} s)"
        assert beside(out) == ["ds"], f"point {k}: {beside(out)}"
    report(command, outcomes)


# -- train and sweep: one tiny dataset and one timed reference run per worker ------------------
def campaign(tmp_path_factory, command: str) -> tuple[Path, Path]:
    """This worker's folder for `command`'s points, with the tiny dataset they train on."""
    base = tmp_path_factory.getbasetemp() / f"{command}-campaign"
    dataset = base / "data"
    if not dataset.exists():
        make_dataset(dataset, n_train=8, n_val=4)
    return base, dataset


def kill_time(base: Path, command: str, point: int, reference_argv) -> float:
    """Point `point`'s kill time, drawn over a reference run's duration (timed once)."""
    timing = base / "reference_s.json"
    if not timing.exists():
        reference = base / "reference"
        reference.mkdir(parents=True)
        timing.write_text(json.dumps(run_to_end(reference_argv(reference), reference)))
    return kill_times(command, json.loads(timing.read_text()), POINTS)[point]


def assert_no_run_left_running(tracking_db: Path) -> None:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tracking_db}")
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert all(r.info.status != "RUNNING" for r in runs), \
        [(r.info.run_id, r.info.status) for r in runs]


@only_in_the_long_campaign
@pytest.mark.parametrize("point", range(POINTS))
def test_a_training_killed_anywhere_resumes_to_max_epochs(point, tmp_path_factory):
    from defonet.models.checkpoint import load_generator
    from defonet.training import lightning_checkpoints

    base, dataset = campaign(tmp_path_factory, "train")

    def argv(work: Path) -> list[str]:
        return [PYTHON, str(ROOT / "src" / "train.py"),
                *process_train_overrides(dataset, work, "trainer.max_epochs=4")]

    after_s = kill_time(base, "train", point, argv)
    work = base / f"point-{point}"
    work.mkdir()
    was_running = kill_at(argv(work), work, after_s)
    model_dir = work / "model"
    rerun = ["ckpt_path=last"] if lightning_checkpoints(model_dir)[1].is_file() else \
        ["overwrite=true"]
    run_to_end([*argv(work), *rerun], work)
    report("train", [rerun[0] if was_running else "finished first"])

    metrics = json.loads((model_dir / "train_metrics.json").read_text())
    assert metrics["epochs_run"] == 4, f"kill at {after_s:.2f} s, rerun {rerun}"
    load_generator(model_dir / "generator.pt")
    temps = [p.name for p in model_dir.rglob("*") if p.name.endswith(".tmp")]
    assert temps == [], temps
    assert_no_run_left_running(work / "mlflow.db")


# -- sweep ------------------------------------------------------------------------------------
@only_in_the_long_campaign
@pytest.mark.parametrize("point", range(POINTS))
def test_a_sweep_killed_anywhere_finishes_with_exactly_n_trials(point, tmp_path_factory):
    import optuna
    from optuna.trial import TrialState

    base, dataset = campaign(tmp_path_factory, "sweep")

    def argv(work: Path) -> list[str]:
        train = [o for o in process_train_overrides(dataset, work, "trainer.max_epochs=1")[1:]
                 if not o.startswith(("paths.model_dir", "logger.tracking_uri"))]
        items = ",".join(f"'{o}'" for o in train)
        return [PYTHON, str(ROOT / "src" / "sweep.py"), "sweep=tiny",
                f"sweep.storage=sqlite:///{work / 'optuna.db'}",
                f"sweep.tracking_uri=sqlite:///{work / 'mlflow.db'}",
                f"sweep.output_dir={work / 'out'}", "sweep.n_trials=2",
                "sweep.heartbeat_interval_s=5", "sweep.grace_period_s=10",
                f"sweep.train_overrides=[{items}]"]

    after_s = kill_time(base, "sweep", point, argv)
    work = base / f"point-{point}"
    work.mkdir()
    was_running = kill_at(argv(work), work, after_s)
    run_to_end(argv(work), work)
    report("sweep", ["killed" if was_running else "finished first"])

    trials = optuna.load_study(study_name="tiny", storage=f"sqlite:///{work / 'optuna.db'}").trials
    # The study's n_trials slots hold finished trials (complete or pruned by the tiny sweep's
    # pruner); the killed trial, if any, is FAILED and was retried.
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 2, [(t.number, t.state) for t in trials]
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    # No trial ran twice: each finished trial has an MLflow child run of its own.
    assert len({t.user_attrs.get("mlflow_run_id") for t in finished}) == len(finished)
    assert_no_run_left_running(work / "mlflow.db")
