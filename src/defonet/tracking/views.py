"""What MLflow's UI shows first for an experiment: the monitored metric.

Two of MLflow's own experiment tags carry it (both read by the UI of MLflow 3.18):
`mlflow.experiment.primaryMetric.name` makes the metric the first chart of a run comparison,
and a saved view `mlflow.sharedViewState.<key>` (opened by `viewStateShareKey=<key>` in the
URL, which `make ui` prints) shows the runs table with the run name, the dataset, the model and
the monitored metric as columns. A training writes both for its experiment;
each run's description (`mlflow.note.content`) names what it trained and what it is judged by.
"""

from __future__ import annotations

import json
import time

PRIMARY_METRIC_TAG = "mlflow.experiment.primaryMetric.name"
SHARED_VIEW_PREFIX = "mlflow.sharedViewState."
#: The saved view `make ui` opens: `#/experiments/<id>/runs?viewStateShareKey=<this>`.
VIEW_KEY = "defonet-monitored"
VIEW_NAME = "monitored metric first"
NOTE_TAG = "mlflow.note.content"
#: The parameters the view shows beside the metric (flattened config keys, as logged).
VIEW_PARAMS = ("model.name",)
#: The UI's own columns kept in the view (MLflow's defaults, less Source).
VIEW_ATTRIBUTES = ("Dataset", "Models", "Description")


def column(kind: str, key: str) -> str:
    """A runs-table column id as the UI writes it: attributes.`Dataset`, metrics.`val/x`."""
    return f"{kind}.`{key}`"


def run_note(experiment_name: str, model_name: str, dataset_hash: str, metric: str,
             mode: str) -> str:
    """The one-line run description; the runs table's Description column shows its first 50
    characters, so the metric comes before the long dataset hash."""
    best = "lower" if mode == "min" else "higher"
    return (f"{experiment_name}, model {model_name}: {metric} ({best} is better), "
            f"dataset {dataset_hash}")


def monitored_view(metric: str, earlier: dict | None = None) -> dict:
    """The view's state: the monitored metric's column first, every metric column an earlier
    view showed after it (another training of the experiment may monitor another metric).
    The runs stay sorted by start time: sorted by a metric, the UI stops nesting a sweep's
    trials under its parent run (one click on the column header sorts them there)."""
    metric_column = column("metrics", metric)
    kept = [c for c in (earlier or {}).get("selectedColumns", [])
            if c.startswith("metrics.") and c != metric_column]
    # The chart view: a section of its own, first, holding a bar chart of the monitored metric
    # across runs; the UI adds every other metric's chart in its own section after it.
    # (MLflow 3.18 sorts the sections it generates by name and reads `primaryMetric` only to
    # choose the charts, not their order, so `train/...` would come first without this.)
    section = {"uuid": "defonet-monitored", "name": "monitored", "display": True,
               "isReordered": True, "deleted": False, "isGenerated": False}
    chart = {"uuid": "defonet-monitored-metric", "type": "BAR", "runsCountToCompare": 10,
             "metricSectionId": section["uuid"], "deleted": False, "isGenerated": False,
             "metricKey": metric, "displayName": metric}
    return {"selectedColumns": [*(column("attributes", a) for a in VIEW_ATTRIBUTES),
                                *(column("params", p) for p in VIEW_PARAMS),
                                metric_column, *kept],
            "compareRunCharts": [chart], "compareRunSections": [section]}


def _earlier_state(tags: dict) -> dict | None:
    try:
        return json.loads(json.loads(tags[SHARED_VIEW_PREFIX + VIEW_KEY])["state"])
    except (KeyError, TypeError, ValueError):
        return None


def write_monitored_view(client, experiment_id: str, metric: str) -> None:
    """Tag the experiment so the UI shows `metric` first (module docstring)."""
    tags = client.get_experiment(experiment_id).tags
    now_ms = int(time.time() * 1000)
    saved = tags.get(SHARED_VIEW_PREFIX + VIEW_KEY)
    try:
        created_ms = int(json.loads(saved)["createdAt"]) if saved else now_ms
    except (TypeError, ValueError, KeyError):
        created_ms = now_ms
    state = monitored_view(metric, _earlier_state(tags))
    # The envelope of a view saved from the UI's Share button: a name, times, the state as text.
    envelope = {"name": VIEW_NAME, "createdAt": created_ms, "updatedAt": now_ms,
                "state": json.dumps(state)}
    client.set_experiment_tag(experiment_id, PRIMARY_METRIC_TAG, metric)
    client.set_experiment_tag(experiment_id, SHARED_VIEW_PREFIX + VIEW_KEY, json.dumps(envelope))


def has_monitored_view(experiment) -> bool:
    return SHARED_VIEW_PREFIX + VIEW_KEY in experiment.tags
