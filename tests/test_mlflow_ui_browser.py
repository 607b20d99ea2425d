"""`make ui` in a real browser: headless Chromium (Debian's `chromium`, driven by Playwright)
over `mlflow ui` on loopback, on a store holding one tiny real training and a 2-trial sweep.
The printed URL opens the training-runs view (not MLflow's GenAI pages) in the view a training
saved for its experiment: the runs by name with the model parameter, the monitored metric, the
description and the Dataset column (the data's DVC version); its chart view starts with the
monitored metric; the sweep's parent row expands to its two trials; MLflow's compare page shows
both trials with their monitored values. Screenshots of each page stay in the test's tmp folder.

Without a browser the test skips, saying so; CI sets DEFONET_REQUIRE_BROWSER=1, which turns a
missing browser into a failure."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

from defonet.config import compose
from defonet.sweeps import run_sweep, sweep_from_overrides
from defonet.tracking import dvc_hash
from defonet.tracking.stores import mlflow_client
from defonet.tracking.ui import experiment_urls
from defonet.tracking.views import NOTE_TAG, PRIMARY_METRIC_TAG, VIEW_KEY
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


def _compare_url(base: str, experiment_id: str, run_ids: list[str]) -> str:
    """MLflow's compare-runs route, as the UI's Compare button opens it."""
    runs = json.dumps(run_ids, separators=(",", ":"))
    return f"{base}/#/compare-runs?runs={runs}&experiments=[\"{experiment_id}\"]"


def test_the_runs_view_shows_runs_metric_dataset_compare_and_sweep_children(tmp_path):
    sync_playwright = _browser_or_skip()
    uri, data, sweep = _store(tmp_path)
    client = mlflow_client(uri)
    experiment = client.get_experiment_by_name("defonet-bridge")
    trials = client.search_runs([experiment.experiment_id],
                                f"tags.`mlflow.parentRunId` = '{sweep.parent_run_id}'")
    assert len(trials) == 2
    for run in trials:  # each run's description names what it trained, on what, judged how
        assert run.data.tags[NOTE_TAG] == (f"bridge, model slim: {MONITOR} (lower is better), "
                                           f"dataset {dvc_hash(data)}")
    # the experiment's own default metric: what a comparison charts first
    assert experiment.tags[PRIMARY_METRIC_TAG] == MONITOR
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    ((name, url),) = experiment_urls(uri, base)
    assert name == "defonet-bridge" and "workflowType=machine_learning" in url
    assert f"viewStateShareKey={VIEW_KEY}" in url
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
                page.get_by_text(MONITOR).first.wait_for(timeout=30_000)
                runs_text = page.inner_text("body")
                page.screenshot(path=str(tmp_path / "runs.png"), full_page=True)
                assert "Send your first trace" not in runs_text
                assert "share key" not in runs_text  # the saved view was found and read
                # the runs by name: the training and the sweep's parent (its trials collapsed)
                assert runs_text.count("\nbridge\n") == 1 and "\nstudy-tiny\n" in runs_text
                # the saved view's columns: the model parameter and the monitored metric,
                # with each run's value, and the Dataset column naming the DVC version
                assert "model.name" in runs_text and "\nslim\n" in runs_text
                assert f"data ({dvc_hash(data)})" in runs_text
                # the description (its head: the table cuts it at 50 characters)
                assert f"\nbridge, model slim: {MONITOR} (" in runs_text

                # The chart view opens on the monitored metric: its section comes first.
                page.locator("input[name=runs-view-mode][value=CHART]").locator(
                    "xpath=..").click(force=True)
                page.wait_for_function("() => document.body.innerText.includes('\\ntrain\\n(')",
                                       timeout=30_000)
                charts_text = page.inner_text("body")
                page.screenshot(path=str(tmp_path / "charts.png"))
                first_section = charts_text.index("\nmonitored\n(1)\n")
                assert (first_section < charts_text.index(MONITOR, first_section)
                        < charts_text.index("\ntrain\n("))
                page.locator("input[name=runs-view-mode][value=TABLE]").locator(
                    "xpath=..").click(force=True)

                # The sweep's parent expanded: its two trials listed under it.
                page.locator("[role=row]", has_text="study-tiny").first.locator(
                    "[col-id='attributes.`Run Name`'] button").first.click()
                page.wait_for_function(
                    "() => document.body.innerText.split('\\nbridge\\n').length - 1 == 3",
                    timeout=30_000)
                page.screenshot(path=str(tmp_path / "sweep-children.png"))
                for trial in trials:  # the trials' rows link to their runs
                    assert page.locator(f"a[href$='/runs/{trial.info.run_id}']").count() == 1

                # The two trials compared (the runs table's Compare button opens this route):
                # both runs by id, and in its metrics table the trials' objective, which is the
                # monitored metric, with each one's value (the page shows 4 significant digits).
                page.goto(_compare_url(base, experiment.experiment_id,
                                       [r.info.run_id for r in trials]))
                page.get_by_text("Comparing 2 Runs").wait_for(timeout=60_000)
                for trial in trials:
                    page.get_by_text(trial.info.run_id).first.wait_for(timeout=30_000)
                page.get_by_text("optuna/objective").first.wait_for(timeout=30_000)
                compare_text = page.inner_text("body")
                page.screenshot(path=str(tmp_path / "compare.png"), full_page=True)
                metrics_table = compare_text[compare_text.index("\nMetrics\n"):
                                             compare_text.index("\nArtifacts\n")]
                for trial in trials:
                    value = trial.data.metrics[MONITOR]
                    assert trial.data.metrics["optuna/objective"] == pytest.approx(value)
                    assert f"\n{value:.4g}\n" in metrics_table
            finally:
                context.close()
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
