"""The FEM on a real cluster: a Dask scheduler with separate worker processes, and a local Ray
instance, each driven through `src/simulate.py` as a user would, give the serial dataset's
bytes; a cluster that cannot be reached is one line and writes nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from defonet.config import compose
from defonet.data.simulate import simulate_from_config
from defonet.errors import ConfigError
from factories import folder_bytes, subprocess_env

ROOT = Path(__file__).resolve().parents[1]
TINY = ["dataset=tiny", "progress=false"]


def _simulate_process(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "src" / "simulate.py"), *TINY,
                           f"out={out}", *extra], capture_output=True, text=True, timeout=240,
                          env=subprocess_env(), cwd=ROOT)



@pytest.fixture(scope="module")
def serial_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("serial") / "tiny"
    simulate_from_config(compose("simulate", [*TINY, f"out={out}", "n_jobs=1"]))
    return out


@pytest.fixture(scope="module")
def dask_cluster():
    from distributed import LocalCluster

    # Separate worker processes and the real scheduler, as on a cluster (only the hosts differ).
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:
        yield cluster


def test_a_dask_cluster_runs_the_fem_and_gives_the_serial_bytes(dask_cluster, serial_dataset,
                                                                tmp_path):
    from distributed import Client

    out = tmp_path / "dask"
    done = _simulate_process(out, "joblib_backend=dask",
                             f"cluster_address={dask_cluster.scheduler_address}", "n_jobs=-1")
    assert done.returncode == 0, done.stderr[-2000:]
    assert folder_bytes(out) == folder_bytes(serial_dataset)
    with Client(dask_cluster) as client:
        executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
    # the load paths ran as tasks on the cluster's worker processes
    assert len(executed) == 2 and sum(executed.values()) >= 1
    assert done.stdout.count("dataset written") == 1


def test_a_scheduler_that_does_not_answer_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "nowhere"
    done = _simulate_process(out, "joblib_backend=dask", "cluster_address=tcp://127.0.0.1:9",
                             "cluster_connect_timeout_s=2", "n_jobs=-1")
    assert done.returncode == 2  # a user error
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0], done.stderr
    assert "tcp://127.0.0.1:9" in lines[0] and not out.exists()


def test_a_local_ray_instance_gives_the_serial_bytes(serial_dataset, tmp_path):
    out = tmp_path / "ray"
    simulate_from_config(compose("simulate", [*TINY, f"out={out}", "joblib_backend=ray",
                                              "n_jobs=2"]))
    assert folder_bytes(out) == folder_bytes(serial_dataset)


@pytest.mark.parametrize("overrides, culprit", [
    (["cluster_address=tcp://h:8786"], "joblib_backend is null"),
    (["joblib_backend=dask", "n_jobs=1"], "n_jobs=1 runs everything here"),
    (["joblib_backend=spark", "n_jobs=2"], "joblib_backend='spark' is not a joblib backend"),
])
def test_a_cluster_setting_that_cannot_work_is_one_line_before_any_work(overrides, culprit,
                                                                       tmp_path):
    with pytest.raises(ConfigError, match=culprit) as info:
        simulate_from_config(compose("simulate", [*TINY, f"out={tmp_path / 'x'}", *overrides]))
    assert "\n" not in str(info.value) and not (tmp_path / "x").exists()


def test_a_cluster_engine_that_is_not_installed_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed → ImportError
    with pytest.raises(ConfigError, match=r"pip install 'defonet\[cluster\]'"):
        simulate_from_config(compose("simulate", [*TINY, f"out={tmp_path / 'x'}",
                                                  "joblib_backend=dask", "n_jobs=2"]))
