"""`make ui`: print the URL of each experiment's training-runs view, then serve MLflow's UI.

MLflow 3's UI opens an experiment on its GenAI pages unless the URL asks for the training
workflow (`workflowType=machine_learning`) and the runs tab; these URLs do both, and open the
view a training saved for its experiment (`viewStateShareKey`, defonet.tracking.views): the
monitored metric and the model as columns.

    python -m defonet.tracking.ui --backend-store-uri sqlite:///mlflow.db --port 5000
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

HOST = "127.0.0.1"
RUNS_VIEW = "#/experiments/{id}/runs?workflowType=machine_learning"


def runs_view_url(base: str, experiment_id: str, shared_view: bool = False) -> str:
    from defonet.tracking.views import VIEW_KEY

    view = f"&viewStateShareKey={VIEW_KEY}" if shared_view else ""
    return f"{base}/{RUNS_VIEW.format(id=experiment_id)}{view}"


def experiment_urls(tracking_uri: str, base: str) -> list[tuple[str, str]]:
    """(name, URL) of every experiment with runs; an absent store has none (none is made)."""
    from defonet.tracking.stores import mlflow_client, sqlite_file

    database = sqlite_file(tracking_uri)
    if database is not None and not database.is_file():
        return []
    from defonet.tracking.views import has_monitored_view

    client = mlflow_client(tracking_uri)
    return [(e.name, runs_view_url(base, e.experiment_id, has_monitored_view(e)))
            for e in client.search_experiments()
            if client.search_runs([e.experiment_id], max_results=1)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make ui")
    parser.add_argument("--backend-store-uri", required=True)
    parser.add_argument("--default-artifact-root", required=True)
    parser.add_argument("--port", type=int, required=True)
    args = parser.parse_args(argv)
    base = f"http://{HOST}:{args.port}"
    found = experiment_urls(args.backend_store_uri, base)
    for name, url in found:
        print(f"{name}: {url}", flush=True)
    if not found:
        print(f"no training runs in {args.backend_store_uri} yet (make repro logs them); "
              f"experiments: {base}/#/experiments?workflowType=machine_learning", flush=True)
    mlflow = Path(sys.executable).with_name("mlflow")
    os.environ.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    os.execv(str(mlflow), [str(mlflow), "ui", "--backend-store-uri", args.backend_store_uri,
                           "--default-artifact-root", args.default_artifact_root,
                           "--host", HOST, "--port", str(args.port), "--workers", "1"])
    return 0  # not reached: exec replaced this process


if __name__ == "__main__":
    raise SystemExit(main())
