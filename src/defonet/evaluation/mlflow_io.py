"""An evaluation's MLflow side channel: which training run a checkpoint came from, that run's
metric history, and logging the evaluation's metrics and files back to it. Tracking never
fails an evaluation: a missing run or store is skipped, and said so."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from defonet.errors import one_line
from defonet.tracking.stores import mlflow_client

#: Where training keeps its MLflow run id in the model dir (defonet.training.RUN_ID_FILE; not
#: imported, so evaluation does not pull in Lightning). tests/test_train.py holds them together.
TRAINING_RUN_ID_FILE = "mlflow_run_id"


def training_run_id(loaded, model_dir: Path) -> str | None:
    """The training run: from the checkpoint's extra, training's run-id file or its metrics."""
    extra = getattr(loaded, "extra", None) or {}
    for key in ("mlflow_run_id", "run_id"):
        if isinstance(extra, dict) and extra.get(key):
            return str(extra[key])
    id_file = model_dir / TRAINING_RUN_ID_FILE
    if id_file.is_file() and id_file.read_text().strip():
        return id_file.read_text().strip()
    path = model_dir / "train_metrics.json"
    if path.is_file():
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError:
            return None
        for key in ("mlflow_run_id", "run_id"):
            if isinstance(data, dict) and data.get(key):
                return str(data[key])
    return None


def mlflow_history(run_id: str | None, tracking_uri: str) -> dict[str, list[tuple[float, float]]]:
    """Per-step series of every training metric of a run ({} when there is no such run)."""
    if not run_id:
        return {}
    try:
        client = mlflow_client(tracking_uri)
        names = [n for n in client.get_run(run_id).data.metrics if not n.startswith("eval/")]
        return {name: [(float(m.step), float(m.value))
                       for m in client.get_metric_history(run_id, name)] for name in names}
    except Exception:  # tracking is a side channel: no curves rather than no evaluation
        return {}


def flat_numbers(data: dict, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a nested dict with dotted keys (for MLflow metrics)."""
    out: dict[str, float] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_numbers(value, f"{name}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) \
                and math.isfinite(value):
            out[name] = float(value)
    return out


def log_to_mlflow(out_dir: Path, metrics_json: dict, run_id: str | None,
                  tracking_uri: str) -> str:
    """Log the metrics and files to the experiment's training run; a missing run is skipped."""
    if not run_id:
        return "skipped: no MLflow run id in the checkpoint or train_metrics.json"
    try:
        client = mlflow_client(tracking_uri)
        client.get_run(run_id)
        from mlflow.entities import Metric

        wanted = {k: v for k, v in flat_numbers(metrics_json).items()
                  if k.startswith(("methods.", "gan_vs_baselines.", "iou", "deflection_error"))}
        # One batch, not one store transaction per metric (~100 metrics: seconds on sqlite).
        stamp = int(time.time() * 1000)
        batch = [Metric("eval/" + name.replace("@", "_"), value, stamp, 0)
                 for name, value in wanted.items()]
        for start in range(0, len(batch), 1000):  # MLflow's per-request limit
            client.log_batch(run_id, metrics=batch[start:start + 1000])
        client.log_artifacts(run_id, str(out_dir), artifact_path="eval")
    except Exception as exc:  # tracking is a side channel: never fail an evaluation on it
        return f"skipped: {one_line(exc)}"
    return f"logged to run {run_id}"


