"""No secret reaches a log or a saved config; no usage data leaves the machine by default."""

import configparser
import os
import subprocess
import sys
from pathlib import Path

from defonet.tracking import loggable_params, redact_credentials

ROOT = Path(__file__).resolve().parents[1]


def test_passwords_in_urls_are_redacted_and_the_rest_kept():
    assert (redact_credentials("postgresql://alice:s3cr%40t@db.lab:5432/mlflow")
            == "postgresql://alice:***@db.lab:5432/mlflow")
    text = "tracking_uri: mysql+pymysql://bob:hunter2@host/db\nstorage: sqlite:///optuna.db\n"
    assert redact_credentials(text) == (
        "tracking_uri: mysql+pymysql://bob:***@host/db\nstorage: sqlite:///optuna.db\n")
    for clean in ("sqlite:///mlflow.db", "http://127.0.0.1:5000", "https://host:8443/path",
                  "file:///tmp/a:b"):
        assert redact_credentials(clean) == clean


def test_mlflow_params_never_carry_a_password():
    params = loggable_params({"logger.tracking_uri": "postgresql://u:pw@h/db", "seed": 0})
    assert params == {"logger.tracking_uri": "postgresql://u:***@h/db", "seed": "0"}


def test_telemetry_and_analytics_are_off_by_default():
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_DISABLE_TELEMETRY"}
    env["PYTHONPATH"] = str(ROOT / "src")
    out = subprocess.run([sys.executable, "-c", "import os, defonet; "
                          "print(os.environ['MLFLOW_DISABLE_TELEMETRY'])"],
                         capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "true"
    assert "export MLFLOW_DISABLE_TELEMETRY ?= true" in (ROOT / "Makefile").read_text()
    dvc = configparser.ConfigParser()
    dvc.read(ROOT / ".dvc" / "config")
    assert dvc.get("core", "analytics") == "false"
