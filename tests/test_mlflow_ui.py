"""`make ui`'s server: start `mlflow ui` on 127.0.0.1 over a sweep's sqlite store, find the
study's parent run and its trial child through the REST API, stop it."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from defonet.sweeps import run_sweep, sweep_from_overrides
from sweep_support import FAKE_TRAIN_FN, fresh_tracking_uri, write_fake_conf

MLFLOW = Path(sys.executable).with_name("mlflow")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def post(base: str, path: str, body: dict) -> dict:
    request = urllib.request.Request(f"{base}{path}", data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=10) as response:
        return json.loads(response.read())


def wait_until_up(base: str, server: subprocess.Popen, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise AssertionError(f"mlflow ui exited: {server.stderr.read()[-2000:]}")
        try:
            with urllib.request.urlopen(f"{base}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.5)
    raise AssertionError("mlflow ui did not come up")


def test_mlflow_ui_serves_the_study_parent_and_trial_children(tmp_path):
    conf = write_fake_conf(tmp_path, fresh_tracking_uri(tmp_path))
    db = tmp_path / "mlflow.db"
    spec, _ = sweep_from_overrides([
        "sweep=tiny", f"sweep.storage=sqlite:///{tmp_path / 'optuna.db'}",
        f"sweep.train_conf_dir={conf}", f"sweep.train_fn={FAKE_TRAIN_FN}",
        f"sweep.output_dir={tmp_path / 'out'}", "sweep.experiment=null", "sweep.n_trials=2",
        "sweep.train_overrides=[]", "sweep.pruner.kind=none",
    ])
    result = run_sweep(spec)

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = subprocess.Popen(
        [str(MLFLOW), "ui", "--backend-store-uri", f"sqlite:///{db}", "--host", "127.0.0.1",
         "--port", str(port), "--workers", "1",
         "--default-artifact-root", (tmp_path / "mlartifacts").as_uri()],
        # MLflow 3's background job runner starts a pool of consumers: not needed to browse runs.
        env={**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )
    try:
        wait_until_up(base, server)
        experiments = post(base, "/api/2.0/mlflow/experiments/search", {"max_results": 100})
        ids = [e["experiment_id"] for e in experiments["experiments"]]
        parents = post(base, "/api/2.0/mlflow/runs/search", {
            "experiment_ids": ids, "filter": "tags.`defonet.role` = 'study'"})["runs"]
        assert [p["info"]["run_id"] for p in parents] == [result.parent_run_id]
        assert parents[0]["info"]["status"] == "FINISHED"
        children = post(base, "/api/2.0/mlflow/runs/search", {
            "experiment_ids": ids,
            "filter": f"tags.mlflow.parentRunId = '{result.parent_run_id}'"})["runs"]
        tags = [{t["key"]: t["value"] for t in c["data"]["tags"]} for c in children]
        assert sorted(t["optuna.trial_number"] for t in tags) == ["0", "1"]
        assert all(t["optuna.state"] == "COMPLETE" for t in tags)
        metrics = [{m["key"] for m in c["data"]["metrics"]} for c in children]
        assert all("val/deflection_error_vox" in m for m in metrics)
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
    assert server.returncode is not None
    with socket.socket() as sock:  # the port is free again: nothing left serving
        assert sock.connect_ex(("127.0.0.1", port)) != 0
