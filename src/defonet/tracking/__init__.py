"""MLflow, in one package (docs/architecture.md): this module sets up a training run (tracking
URI, experiment, tags, params, figures); `studies` keeps a sweep's parent and trial runs;
`models` logs, registers and loads trained generators as MLflow models.

The default store is embedded: `sqlite:///mlflow.db` with artifacts in `mlartifacts/` (MLflow
rejects plain-folder stores now). Both come from the config, whose defaults read the
`MLFLOW_TRACKING_URI` / `MLFLOW_ARTIFACT_ROOT` environment variables. The URI is always passed
explicitly to Lightning's `MLFlowLogger`, never left to a process-wide default.
"""

from __future__ import annotations

import re
import subprocess
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from defonet.tracking.processes import HOST_TAG, PID_TAG, pid_alive, worker_identity  # noqa: F401
from defonet.tracking.remote import TrackingUnreachable
from defonet.tracking.stores import ensure_mlflow_store, mlflow_client

DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"
DEFAULT_ARTIFACT_ROOT = "mlartifacts"
PARENT_RUN_TAG = "mlflow.parentRunId"
#: MLflow refuses param values longer than this.
MAX_PARAM_CHARS = 6000


# scheme://user:password@host -> scheme://user:***@host (a password never reaches a log)
_CREDENTIALS = re.compile(r"(?P<head>[A-Za-z][A-Za-z0-9+.\-]*://[^:/@\s]*):(?P<secret>[^@/\s]+)@")


def redact_credentials(text: str) -> str:
    """`text` with the password of every URL in it replaced by `***` (the user name stays)."""
    return _CREDENTIALS.sub(r"\g<head>:***@", text)


#: MLflow's own tag for the commit a run's code came from (the UI links it).
GIT_COMMIT_TAG = "mlflow.source.git.commit"


def _git(args: list[str], repo_dir: str | Path | None) -> str | None:
    cwd = str(repo_dir or Path(__file__).resolve().parents[3])
    try:
        return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def git_commit(repo_dir: str | Path | None = None) -> str | None:
    """The checked-out commit of defonet's own tree, or None outside git."""
    return _git(["rev-parse", "HEAD"], repo_dir) or None


def git_dirty(repo_dir: str | Path | None = None) -> bool | None:
    """Whether that tree has uncommitted changes to tracked files (None: no git)."""
    status = _git(["status", "--porcelain", "--untracked-files=no"], repo_dir)
    return None if status is None else bool(status)


def artifact_uri(location: str | Path) -> str:
    """A folder (relative to the working directory) or URI → an absolute artifact URI."""
    text = str(location)
    if "://" in text or text.startswith("file:"):
        return text
    return Path(text).resolve().as_uri()


def run_tags(dataset_hash: str, scenario: str, parent_run_id: str | None = None,
             extra: Mapping[str, str] | None = None) -> dict[str, str]:
    # The commit goes in MLflow's own tag, not a second one of ours: MLflow fills it only when
    # the main script lies in a git tree (not under pytest or a notebook), and a run's tags
    # win over the ones it infers, so every run has exactly one, defonet's tree's commit.
    # Whether that tree had changes MLflow does not say: `git_dirty`.
    tags = {"dataset_hash": dataset_hash, "scenario": scenario}
    commit, dirty = git_commit(), git_dirty()
    if commit:
        tags[GIT_COMMIT_TAG] = commit
    if dirty is not None:
        tags["git_dirty"] = str(dirty).lower()
    if parent_run_id:
        # MLflow's own nesting tag: the UI shows the run under its parent (one per sweep study).
        tags[PARENT_RUN_TAG] = parent_run_id
    tags.update({k: str(v) for k, v in worker_identity().items()})
    tags.update({k: str(v) for k, v in (extra or {}).items()})
    return tags


#: MLflow's tag on a dataset input saying what the run used it for.
DATASET_CONTEXT_TAG = "mlflow.data.context"


def dvc_hash(folder: str | Path) -> str:
    """The DVC version of a data folder, as `dvc add` and dvc.lock record it (`<md5>.dir`),
    computed from the files (DVC's own hashing, no cache written): the dataset a run trained on
    is found by it whether or not that folder is a DVC output here."""
    import tempfile

    from dvc_data.hashfile.build import build
    from dvc_data.hashfile.db import HashFileDB
    from dvc_objects.fs.local import LocalFileSystem

    fs = LocalFileSystem()
    with tempfile.TemporaryDirectory() as scratch:
        _, _, tree = build(HashFileDB(fs, scratch), str(Path(folder).resolve()), fs, "md5",
                           dry_run=True)
    return str(tree.hash_info.value)


def log_dataset_input(client, run_id: str, dataset, context: str = "training") -> str:
    """Log `dataset` (a `defonet.data.dataset.Dataset`) as the run's MLflow dataset input: its
    folder name, its DVC hash as the digest (the UI's Dataset column shows both), its path as
    the source and the sample count of each split as the profile. Returns the DVC hash."""
    import json

    from mlflow.entities import Dataset, DatasetInput, InputTag

    splits: dict[str, int] = {}
    for sample in dataset.samples_meta:
        splits[sample["split"]] = splits.get(sample["split"], 0) + 1
    root = Path(dataset.root).resolve()
    digest = dvc_hash(root)
    entity = Dataset(name=root.name, digest=digest, source_type="local",
                     source=json.dumps({"uri": root.as_uri()}),
                     profile=json.dumps({"num_rows": len(dataset.samples_meta),
                                         "splits": splits}))
    client.log_inputs(run_id, datasets=[DatasetInput(entity, [InputTag(DATASET_CONTEXT_TAG,
                                                                       context)])])
    return digest


def close_dead_runs(tracking_uri: str, experiment_name: str, keep: str | None = None) -> list[str]:
    """End as KILLED every RUNNING run of the experiment whose owning process, on this host,
    is gone (a kill -9, an out-of-memory kill, a closed laptop lid); returns their ids.

    Runs of other hosts are left alone (their processes cannot be checked from here), and so
    is `keep` (a run about to be resumed). A pid reused by a new process keeps its old run
    RUNNING: the check errs on the side of leaving a run open."""
    client = mlflow_client(tracking_uri)
    experiment = client.get_experiment_by_name(experiment_name)
    if experiment is None:
        return []
    me = worker_identity()
    closed = []
    for run in client.search_runs([experiment.experiment_id], "attributes.status = 'RUNNING'"):
        tags = run.data.tags
        if run.info.run_id == keep or tags.get(HOST_TAG) != me[HOST_TAG]:
            continue
        try:
            pid = int(tags[PID_TAG])
        except (KeyError, ValueError):
            continue
        if pid == me[PID_TAG] or pid_alive(pid):
            continue
        client.set_tag(run.info.run_id, "defonet.closed_because",
                       f"process {pid} on {me[HOST_TAG]} ended without closing the run")
        client.set_terminated(run.info.run_id, status="KILLED")
        closed.append(run.info.run_id)
    return closed


def make_logger(tracking_uri: str, experiment_name: str, artifact_location: str | Path | None,
                tags: Mapping[str, str], run_name: str | None = None, run_id: str | None = None):
    """Lightning's MLflow logger on `tracking_uri`. `artifact_location` applies to an experiment
    it creates; None leaves it to the store (a tracking server's own artifact root, which it
    serves to every client, where a local folder would be this machine's alone)."""
    from defonet.tracking.logger import ReachableMLFlowLogger

    ensure_mlflow_store(tracking_uri)
    return ReachableMLFlowLogger(
        experiment_name=experiment_name,
        run_name=run_name,
        tracking_uri=tracking_uri,
        tags=dict(tags),
        artifact_location=None if artifact_location is None else artifact_uri(artifact_location),
        run_id=run_id,
        log_model=False,
    )


def loggable_params(flat: Mapping[str, object]) -> dict[str, str]:
    """Flattened config → MLflow params (strings, None shown as "null", long values cut,
    passwords in URLs redacted)."""
    out = {}
    for key, value in flat.items():
        text = "null" if value is None else redact_credentials(str(value))
        out[key] = text[:MAX_PARAM_CHARS]
    return out


def run_exists(client_or_uri, run_id: str | None) -> bool:
    """Whether the store (an `MlflowClient` or a tracking URI) holds a run with this id."""
    if not run_id:
        return False
    client = client_or_uri
    if isinstance(client_or_uri, str):
        client = mlflow_client(client_or_uri)
    try:
        client.get_run(run_id)
    except TrackingUnreachable:
        raise  # a server that does not answer says nothing about the run
    except Exception:  # unknown run, other store
        return False
    return True


def prediction_figure(input_grid: np.ndarray, predicted: np.ndarray, target: np.ndarray,
                      title: str = "", predicted_label: str = "prediction"):
    """Side view (x along, z up) through the middle y slice: input / prediction / target."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2), dpi=100)
    mid = input_grid.shape[1] // 2
    panels = [("input (partial view)", input_grid), (predicted_label, predicted), ("target", target)]
    for k, (name, grid) in enumerate(panels):
        ax = fig.add_subplot(1, 3, k + 1)
        ax.imshow(np.asarray(grid, dtype=float)[:, mid, :].T, origin="lower", cmap="viridis",
                  interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (voxels)")
        ax.set_ylabel("z (voxels)")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
