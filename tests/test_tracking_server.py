"""Training and sweeps against a real `mlflow server` over HTTP (sqlite store, artifacts served by
the server, loopback): the runs, the nested trial runs, every metric, the checkpoint artifact and
the registered model are read back through the client. A server that comes up late or drops out
for a moment costs the training nothing; one that never answers ends it in one line."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
from lightning.pytorch.callbacks import Callback
from mlflow.tracking import MlflowClient

from defonet.config import compose
from defonet.tracking.remote import HTTP_ENV
from defonet.training import train
from factories import make_dataset, subprocess_env, tiny_train_overrides

ROOT = Path(__file__).resolve().parents[1]
MLFLOW = Path(sys.executable).with_name("mlflow")
EPOCHS = 2
#: A cold `mlflow server` takes ~15 s here (imports, schema); more on a loaded machine.
SERVER_START_S = 120.0
#: How long the port stays shut after the training's first request, and mid-run.
OUTAGE_S = 1.5
#: MLflow's own retry defaults would keep a training on a dead server waiting > 4 min.
NEVER_UP_LIMIT_S = 60.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@dataclass(frozen=True)
class Server:
    url: str
    port: int
    root: Path


def _tail(path: Path, chars: int = 3000) -> str:
    return path.read_text(errors="replace")[-chars:]


def wait_for_health(url: str, process: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + SERVER_START_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"mlflow server exited ({process.returncode}):\n{_tail(log)}")
        with contextlib.suppress(urllib.error.URLError, ConnectionError, TimeoutError):
            with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        time.sleep(0.25)
    raise AssertionError(f"mlflow server not healthy after {SERVER_START_S:.0f} s:\n{_tail(log)}")


def stop_group(process: subprocess.Popen) -> None:
    """The server and its uvicorn worker (one process group): TERM, then KILL."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=20)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = root / "server.log"
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false",
           "MLFLOW_DISABLE_TELEMETRY": "true"}
    with log.open("w") as handle:
        process = subprocess.Popen(
            [str(MLFLOW), "server", "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}",
             "--artifacts-destination", str(root / "artifacts"), "--host", "127.0.0.1",
             "--port", str(port), "--workers", "1"],
            cwd=root, env=env, stdout=handle, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for_health(url, process, log)
        yield Server(url, port, root)
    finally:
        stop_group(process)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data") / "tiny", n_train=8, n_val=4)


@pytest.fixture(autouse=True)
def mlflow_process_state():
    """A training sets MLflow's HTTP variables and its global tracking URI, which MLflow also
    exports as MLFLOW_TRACKING_URI: give them back, or later tests in this process would talk
    to a server that is gone by then."""
    import mlflow

    saved = {name: os.environ.get(name) for name in (*HTTP_ENV.values(), "MLFLOW_TRACKING_URI")}
    yield
    mlflow.set_tracking_uri(None)
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def http_overrides(dataset: Path, work: Path, tracking_uri: str, *extra: str) -> list[str]:
    """The tiny training, logging to `tracking_uri`; artifacts go where the server keeps them."""
    return tiny_train_overrides(dataset, work, f"logger.tracking_uri={tracking_uri}",
                                "logger.artifact_location=null", "image_every_n_epochs=0",
                                f"trainer.max_epochs={EPOCHS}", *extra)


def history(client, run_id: str, name: str) -> list[float]:
    """The values of a metric in step order (Lightning's step: the optimiser steps so far)."""
    return [m.value for m in sorted(client.get_metric_history(run_id, name), key=lambda m: m.step)]


def test_a_training_logs_its_run_metrics_checkpoint_and_model_to_the_server(server, dataset,
                                                                           tmp_path):
    """Params, one val point per epoch, the generator through the server's artifact store, and
    the registered version: all read back over HTTP."""
    from defonet.tracking.models import checkpoint_from_uri

    # As the pipeline trains: allowed to take the registry's @best alias.
    result = train(compose("train", http_overrides(dataset, tmp_path, server.url,
                                                   "logger.move_best_alias=true")))
    client = MlflowClient(tracking_uri=server.url)
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["loss.alpha"] == "0.85"
    assert run.data.params["logger.tracking_uri"] == server.url
    assert run.data.params["logger.http_max_retries"] == "5"  # conf/logger/mlflow.yaml
    assert len(run.data.tags["dataset_hash"]) == 64
    report = json.loads((tmp_path / "model" / "train_metrics.json").read_text())
    assert report["epochs_run"] == EPOCHS
    val = history(client, result.run_id, "val/deflection_error_vox")
    assert len(val) == EPOCHS
    assert result.monitor_value == pytest.approx(min(val))

    # The artifacts live in the server's store (proxied), not in a folder of this machine.
    assert run.info.artifact_uri.startswith("mlflow-artifacts:")
    local = (tmp_path / "model" / "generator.pt").read_bytes()
    downloaded = client.download_artifacts(result.run_id, "model/generator.pt",
                                           str(tmp_path / "download"))
    assert Path(downloaded).read_bytes() == local
    assert any(p.read_bytes() == local for p in (server.root / "artifacts").rglob("generator.pt"))

    version = client.get_model_version_by_alias("defonet-bridge", "best")
    assert version.run_id == result.run_id
    fetched = checkpoint_from_uri("models:/defonet-bridge@best", server.url, tmp_path / "model-uri")
    assert fetched.read_bytes() == local


def test_a_sweep_logs_its_parent_and_a_closed_child_per_trial_to_the_server(server, dataset,
                                                                           tmp_path):
    """Two real tiny trials: the study's parent run and its nested children, none RUNNING."""
    from defonet.sweeps import run_sweep, sweep_from_overrides

    trial_overrides = [
        f"data.path={dataset}", f"logger.tracking_uri={server.url}",
        "logger.artifact_location=null", "logger.register_model=false",
        "logger.experiment_name=sweep-over-http", "model.resolution=16",
        "model.generator.channels=[8,16]", "model.generator.latent_dim=32",
        "model.critic.channels=[8,16]", "trainer.max_epochs=1", "trainer.threads=1",
        "data.batch_size=4", "image_every_n_epochs=0",
    ]
    listed = "[" + ",".join(f"'{o}'" for o in trial_overrides) + "]"
    spec, _ = sweep_from_overrides([
        "sweep=tiny", "sweep.n_trials=2", "sweep.pruner.kind=none",
        f"sweep.storage=sqlite:///{tmp_path / 'optuna.db'}",
        f"sweep.output_dir={tmp_path / 'sweeps'}", f"sweep.train_overrides={listed}",
    ])
    result = run_sweep(spec)
    assert result.n_complete == 2

    client = MlflowClient(tracking_uri=server.url)
    parent = client.get_run(result.parent_run_id)
    assert parent.info.status == "FINISHED" and parent.data.tags["defonet.role"] == "study"
    assert "best_config.yaml" in {a.path for a in client.list_artifacts(result.parent_run_id)}
    children = client.search_runs([parent.info.experiment_id],
                                  f"tags.mlflow.parentRunId = '{result.parent_run_id}'")
    assert sorted(r.data.tags["optuna.trial_number"] for r in children) == ["0", "1"]
    for run in children:
        assert run.info.status == "FINISHED" and run.data.tags["optuna.state"] == "COMPLETE"
        assert len(history(client, run.info.run_id, "val/deflection_error_vox")) == 1
        assert "optuna/objective" in run.data.metrics and "train/loss_ae" in run.data.metrics


class FlakyPort:
    """A port in front of the tracking server that can be unplugged: unplugged, nothing listens
    there (a connection is refused, as by a server that is down); plugged, every connection is
    piped to the server. `events` holds (what, time.monotonic()) of each switch."""

    def __init__(self, upstream_port: int):
        self.upstream_port = upstream_port
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.events: list[tuple[str, float]] = []
        self._listener: socket.socket | None = None
        self._acceptor: threading.Thread | None = None
        self._pipes: list[socket.socket] = []
        self._lock = threading.Lock()

    def plug(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(16)
        listener.settimeout(0.1)  # the acceptor notices an unplug within this
        self._listener = listener
        self._acceptor = threading.Thread(target=self._accept, args=(listener,), daemon=True)
        self._acceptor.start()
        self.events.append(("plug", time.monotonic()))

    def unplug(self) -> None:
        """Stop listening and cut every open connection (keep-alive ones included)."""
        self._listener = None
        if self._acceptor is not None:
            self._acceptor.join()  # it closes the listener on its way out
        with self._lock:
            pipes, self._pipes = self._pipes, []
        for sock in pipes:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)  # wakes the pump blocked in recv
            sock.close()
        self.events.append(("unplug", time.monotonic()))

    def switched(self, what: str) -> list[float]:
        return [at for event, at in self.events if event == what]

    def _accept(self, listener: socket.socket) -> None:
        with listener:
            while self._listener is listener:
                try:
                    client, _ = listener.accept()
                except TimeoutError:
                    continue
                upstream = socket.create_connection(("127.0.0.1", self.upstream_port))
                with self._lock:
                    self._pipes += [client, upstream]
                for source, sink in ((client, upstream), (upstream, client)):
                    threading.Thread(target=_pump, args=(source, sink), daemon=True).start()


def _pump(source: socket.socket, sink: socket.socket) -> None:
    with contextlib.suppress(OSError):
        while data := source.recv(65536):
            sink.sendall(data)
        sink.shutdown(socket.SHUT_WR)


class RequestTimes:
    """(start, end) of every HTTP request made to `url`, each spanning all its retries."""

    def __init__(self, url: str):
        self.url = url
        self.spans: list[tuple[float, float]] = []
        self.first_started = threading.Event()

    def install(self, monkeypatch) -> None:
        import requests

        original = requests.Session.request

        def timed(session, method, url, *args, **kwargs):
            if not str(url).startswith(self.url):
                return original(session, method, url, *args, **kwargs)
            started = time.monotonic()
            self.first_started.set()
            try:
                return original(session, method, url, *args, **kwargs)
            finally:
                self.spans.append((started, time.monotonic()))

        monkeypatch.setattr(requests.Session, "request", timed)

    def spanning(self, moment: float, since: float = float("-inf")) -> list[tuple[float, float]]:
        """Requests started (after `since`) before `moment` that went through after it."""
        return [(a, b) for a, b in self.spans if since <= a < moment < b]


class OutageAfterFirstEpoch(Callback):
    """Unplugs the port once the first epoch has ended; plugs it back `seconds` later."""

    def __init__(self, port: FlakyPort, seconds: float):
        self.port = port
        self.seconds = seconds

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch == 0:
            self.port.unplug()
            threading.Timer(self.seconds, self.port.plug).start()


def test_a_server_that_comes_up_late_and_drops_out_mid_run_loses_no_metric(server, dataset,
                                                                          tmp_path, monkeypatch):
    """Nothing listens at the training's first request, and again for a moment after its first
    epoch: both requests wait through their retries, the training finishes, and every value it
    computed is on the server."""
    port = FlakyPort(server.port)
    requests_made = RequestTimes(port.url)
    requests_made.install(monkeypatch)
    cfg = compose("train", http_overrides(
        dataset, tmp_path, port.url, "logger.register_model=false",
        "logger.experiment_name=flaky-server", "logger.http_max_retries=5",
        "logger.http_backoff_factor_s=1", "logger.http_timeout_s=10"))
    outage = OutageAfterFirstEpoch(port, OUTAGE_S)
    with ThreadPoolExecutor(max_workers=1) as pool:
        training = pool.submit(train, cfg, extra_callbacks=[outage])
        try:
            assert requests_made.first_started.wait(timeout=120), "the training never called"
            time.sleep(OUTAGE_S)  # the server "comes up" a little after the training started
            port.plug()
            result = training.result(timeout=300)
        finally:
            port.unplug()

    (came_up, back), (dropped, _) = port.switched("plug")[:2], port.switched("unplug")[:2]
    assert requests_made.spanning(came_up), "no request waited for the late server"
    assert requests_made.spanning(back, since=dropped), "no request waited out the outage"

    client = MlflowClient(tracking_uri=server.url)
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    computed = json.loads((tmp_path / "model" / "train_metrics.json").read_text())["history"]
    assert [epoch["epoch"] for epoch in computed] == list(range(EPOCHS))
    for name in ("val/deflection_error_vox", "val/iou", "train/loss_ae", "train/loss_d"):
        assert history(client, result.run_id, name) == pytest.approx(
            [epoch[name] for epoch in computed]), name
    assert len(history(client, result.run_id, "train/samples_per_s")) == EPOCHS
    artifacts = {a.path for a in client.list_artifacts(result.run_id, "model")}
    assert "model/generator.pt" in artifacts


class UnplugAfterFirstEpoch(Callback):
    def __init__(self, port: FlakyPort):
        self.port = port

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch == 0:
            self.port.unplug()


def test_a_server_gone_for_longer_than_the_retries_fails_the_training_in_one_line(
        server, dataset, tmp_path):
    """Past its retries a metric is not dropped: the training stops with one line, and the
    generator exported before is whole."""
    from defonet.models.checkpoint import load_generator
    from defonet.tracking.remote import TrackingUnreachable

    port = FlakyPort(server.port)
    port.plug()
    cfg = compose("train", http_overrides(
        dataset, tmp_path, port.url, "logger.register_model=false",
        "logger.experiment_name=gone-server", "logger.http_max_retries=1",
        "logger.http_backoff_factor_s=1", "logger.http_timeout_s=2"))
    try:
        with pytest.raises(TrackingUnreachable) as failed:
            train(cfg, extra_callbacks=[UnplugAfterFirstEpoch(port)])
    finally:
        port.unplug()
    message = str(failed.value)
    assert "\n" not in message and message.startswith(f"logger.tracking_uri={port.url}: ")
    assert load_generator(tmp_path / "model" / "generator.pt").grid.resolution == 16


@pytest.mark.parametrize("override, culprit", [
    ("logger.http_max_retries=11", "logger.http_max_retries=11 must be between 0 and 10"),
    ("logger.http_backoff_factor_s=0.5", "logger.http_backoff_factor_s=0.5 is not a whole"),
    ("logger.http_timeout_s=0", "logger.http_timeout_s=0 must be >= 1"),
    ("~logger.http_timeout_s", "logger.http_timeout_s is missing from the logger config"),
])
def test_http_settings_out_of_mlflow_s_range_are_refused_before_any_work(override, culprit,
                                                                         tmp_path):
    from defonet.errors import ConfigError
    from defonet.training import validate_config

    cfg = compose("train", http_overrides(tmp_path / "data", tmp_path, "http://127.0.0.1:1",
                                          override))
    with pytest.raises(ConfigError, match=culprit.replace(".", r"\.")):
        validate_config(cfg)


def test_a_server_that_never_answers_ends_the_training_in_one_line(dataset, tmp_path):
    """A real `train.py`: one stderr line naming the URI, exit 2, within the bound the config
    sets (2 retries, 1 s backoff factor), and no exported model left behind."""
    uri = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    argv = [sys.executable, str(ROOT / "src" / "train.py"), *http_overrides(
        dataset, tmp_path, uri, "logger.http_max_retries=2", "logger.http_backoff_factor_s=1",
        "logger.http_timeout_s=2")]
    started = time.monotonic()
    done = subprocess.run(argv, cwd=tmp_path, env=subprocess_env(), capture_output=True,
                          text=True, timeout=NEVER_UP_LIMIT_S * 2)
    elapsed_s = time.monotonic() - started
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"train: error: logger.tracking_uri={uri}: ")
    assert "Connection refused" in lines[0] and "2 retries" in lines[0]
    assert "Traceback" not in done.stdout + done.stderr
    assert elapsed_s < NEVER_UP_LIMIT_S
    model_dir = tmp_path / "model"
    assert not model_dir.exists() or not [p for p in model_dir.rglob("*") if "generator" in p.name]
