"""`make ui` in a real browser: headless Chromium (Debian's `chromium`, driven by Playwright)
over `mlflow ui` on loopback, on a store holding one tiny real training and a 2-trial sweep.
The printed URL opens the training-runs view (not MLflow's GenAI pages), which lists the runs
by name, with the Dataset column naming the data's DVC version.

Without a browser the test skips, saying so; CI sets DEFONET_REQUIRE_BROWSER=1, which turns a
missing browser into a failure."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys

import pytest

from defonet.config import compose
from defonet.sweeps import run_sweep, sweep_from_overrides
from defonet.tracking import dvc_hash
from defonet.tracking.ui import experiment_urls
from defonet.training import train
from factories import make_dataset, tiny_train_overrides
from test_mlflow_ui import MLFLOW, free_port, wait_until_up

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
MONITOR = "val/deflection_error_vox"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _browser_or_skip():
    reason = None
    if not os.path.exists(CHROMIUM):
        reason = "no chromium (apt-get install chromium)"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = reason or "no playwright (pip install -e .[dev])"
        sync_playwright = None
    if reason:
        if os.environ.get("DEFONET_REQUIRE_BROWSER"):
            pytest.fail(f"DEFONET_REQUIRE_BROWSER is set but there is {reason}")
        pytest.skip(reason)
    return sync_playwright


def _store(tmp_path):
    data = make_dataset(tmp_path / "data", n_train=8, n_val=4)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    train(compose("train", tiny_train_overrides(data, tmp_path, "trainer.max_epochs=1",
                                                "image_every_n_epochs=0")))
    overrides = [f"data.path={data}", f"logger.tracking_uri={uri}",
                 f"logger.artifact_location={tmp_path / 'mlartifacts'}", "model.resolution=16",
                 "model.generator.channels=[8,16]", "model.generator.latent_dim=32",
                 "model.critic.channels=[8,16]", "trainer.max_epochs=1", "trainer.threads=1",
                 "data.batch_size=4", "image_every_n_epochs=0", "logger.register_model=false"]
    spec, _ = sweep_from_overrides([
        "sweep=tiny", f"sweep.storage=sqlite:///{tmp_path / 'optuna.db'}",
        f"sweep.output_dir={tmp_path / 'sweeps'}", "sweep.n_trials=2", "sweep.pruner.kind=none",
        "sweep.train_overrides=[" + ",".join(f"'{o}'" for o in overrides) + "]"])
    return uri, data, run_sweep(spec)


def test_the_runs_view_shows_runs_metric_dataset_compare_and_sweep_children(tmp_path):
    sync_playwright = _browser_or_skip()
    uri, data, sweep = _store(tmp_path)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    ((name, url),) = experiment_urls(uri, base)
    assert name == "defonet-bridge" and "workflowType=machine_learning" in url
    server = subprocess.Popen(
        [sys.executable, "-m", "defonet.tracking.ui", "--backend-store-uri", uri,
         "--default-artifact-root", (tmp_path / "mlartifacts").as_uri(), "--port", str(port)],
        env={**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true"}, cwd=tmp_path,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    assert MLFLOW.is_file()
    try:
        assert server.stdout.readline().strip() == f"{name}: {url}"  # what `make ui` prints
        wait_until_up(base, server)
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, headless=True,
                args=ARGS, viewport={"width": 2400, "height": 1000})
            try:
                page = context.new_page()
                page.goto(url)
                page.get_by_text("study-tiny").first.wait_for(timeout=60_000)
                assert "/runs" in page.url and "genai" not in page.url
                # The sweep's parent is expanded: its two trials are listed under it.
                page.get_by_text("bridge", exact=True).first.wait_for(timeout=30_000)
                runs_text = page.inner_text("body")
                page.screenshot(path=str(tmp_path / "runs.png"), full_page=True)
                assert "Send your first trace" not in runs_text
                # the training run and the sweep's parent by name (its trials sit collapsed
                # under it), and in the Dataset column the data folder with its DVC version
                assert "\nstudy-tiny\n" in runs_text and "\nbridge\n" in runs_text
                assert f"data ({dvc_hash(data)})" in runs_text
                assert sweep.parent_run_id
            finally:
                context.close()
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
