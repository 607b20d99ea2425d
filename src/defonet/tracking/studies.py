"""MLflow bookkeeping for a study: one parent run per study, one nested child run per trial.

The child run is the training run itself (created by `defonet.training.train` through Lightning's
MLFlowLogger); `TrialRunTagger` finds it when fitting starts, ties it to the trial both ways
(a trial user attribute holds the run id, run tags hold the study and trial number) and makes it
a child of the parent even if the trainer did not. So a killed trial's run can be found and
closed on resume, and no run is ever left RUNNING.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

from defonet.errors import one_line
from defonet.tracking import PARENT_RUN_TAG
from defonet.tracking.stores import mlflow_client, sqlite_file

ROLE_TAG = "defonet.role"
STUDY_TAG = "optuna.study_name"
TRIAL_TAG = "optuna.trial_number"
STATE_TAG = "optuna.state"
RUN_ID_ATTR = "mlflow_run_id"

#: Optuna trial state → MLflow run status. A pruned trial was stopped on purpose: KILLED.
RUN_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}

#: What MLflow refuses in a metric or tag key (it allows alphanumerics, _ - . space : /).
_NOT_IN_A_KEY = re.compile(r"[^0-9A-Za-z_\-. :/]+")


def key_part(value) -> str:
    """A value as part of an MLflow metric or tag key: a searched list like `[8,16,32,64]`
    becomes `8-16-32-64` (MLflow rejects the brackets and commas, after the study has run)."""
    return _NOT_IN_A_KEY.sub("-", str(value)).strip("-") or "-"


def artifact_root_for(tracking_uri: str) -> str | None:
    """Artifacts beside a sqlite store (`<db folder>/mlartifacts`), as docs/architecture.md asks."""
    db_path = sqlite_file(tracking_uri)
    return None if db_path is None else (db_path.resolve().parent / "mlartifacts").as_uri()


def client_for(tracking_uri: str):
    return mlflow_client(tracking_uri)


def experiment_id_for(client, name: str, tracking_uri: str) -> str:
    """The experiment's id, created if absent (two workers may race: the loser re-reads)."""
    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        return experiment.experiment_id
    try:
        return client.create_experiment(name, artifact_location=artifact_root_for(tracking_uri))
    except Exception:
        experiment = client.get_experiment_by_name(name)
        if experiment is None:
            raise
        return experiment.experiment_id


def create_parent_run(client, experiment_id: str, study_name: str, tags: dict, params: dict) -> str:
    run = client.create_run(
        experiment_id, run_name=f"study-{study_name}",
        tags={ROLE_TAG: "study", STUDY_TAG: study_name, **tags},
    )
    for key, value in params.items():
        client.log_param(run.info.run_id, key, str(value)[:6000])
    return run.info.run_id


def set_parent_status(client, run_id: str, status: str) -> None:
    client.update_run(run_id, status=status)


def close_trial_run(client, run_id: str, state: str, value: float | None = None,
                    error: str | None = None) -> None:
    """Tag a trial's run with its Optuna outcome and end it (RUNNING is never left behind)."""
    client.set_tag(run_id, STATE_TAG, state)
    if value is not None:
        client.log_metric(run_id, "optuna/objective", float(value))
    if error:
        client.set_tag(run_id, "optuna.error", one_line(error)[:4000])
    status = RUN_STATUS.get(state, "FAILED")
    current = client.get_run(run_id).info.status
    # A finished training run of a pruned or failed trial is re-labelled; a FINISHED run of a
    # complete trial stays as the trainer ended it.
    if current == "RUNNING" or status != "FINISHED":
        client.set_terminated(run_id, status=status)


def log_text_artifact(client, run_id: str, text: str, file_name: str) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / file_name
        path.write_text(text)
        client.log_artifact(run_id, str(path))


def log_file_artifact(client, run_id: str, path: Path) -> None:
    client.log_artifact(run_id, str(path))


def make_trial_run_tagger(trial, parent_run_id: str, study_name: str, tracking_uri: str,
                          params: dict):
    """A Lightning callback tying the training run to `trial` as soon as fitting starts."""
    from lightning.pytorch.callbacks import Callback

    class TrialRunTagger(Callback):
        def __init__(self) -> None:
            super().__init__()
            self.run_id: str | None = None

        def on_fit_start(self, trainer, pl_module) -> None:
            if not trainer.is_global_zero:
                return
            for logger in trainer.loggers:
                run_id = getattr(logger, "run_id", None)
                if run_id is None or not hasattr(logger, "experiment"):
                    continue
                self.run_id = run_id
                trial.set_user_attr(RUN_ID_ATTR, run_id)
                client = client_for(tracking_uri)
                tags = client.get_run(run_id).data.tags
                if tags.get(PARENT_RUN_TAG) != parent_run_id:
                    client.set_tag(run_id, PARENT_RUN_TAG, parent_run_id)
                client.set_tag(run_id, STUDY_TAG, study_name)
                client.set_tag(run_id, TRIAL_TAG, str(trial.number))
                client.set_tag(run_id, ROLE_TAG, "trial")
                for key, value in params.items():
                    client.log_param(run_id, f"optuna.{key}", str(value))
                return

    return TrialRunTagger()

