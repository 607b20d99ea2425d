"""Trained generators as MLflow models: logged with a signature, registered per experiment
(`defonet-<experiment_name>`: `defonet-bridge`, its baseline `defonet-bridge_ae`), and loaded
back from `models:/…` or `runs:/…` URIs.

The MLflow model is a pyfunc logged as code (`pyfunc_model.py`, MLflow's models-from-code)
whose one artifact is the exported `generator.pt` (weights, model description and condition
encoder; see defonet.models.checkpoint), not `mlflow.pytorch`'s pickled module nor a pickled
`PythonModel`: unpickling runs arbitrary code, and a URI must load with the same safety as a
file. `mlflow.pyfunc.load_model("models:/defonet-bridge@best")` predicts from a dict of
"occupancy" grids and raw "condition" rows (its signature and input example say so). Loading a URI downloads the artifact and opens it with `load_generator`
(`weights_only`), so every check a file gets, a registry version gets too.

Each training registers a new version; the alias `best` points at the version whose run has
the best monitored validation value, so `models:/defonet-bridge@best` is "compare in the UI,
then take the best" without a file path, and `models:/defonet-bridge/latest` the newest. Only a
training that may move the alias does (`logger.move_best_alias`: the pipeline's; a hand run's
version is registered beside it and leaves `@best` where the pipeline put it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from defonet.errors import UserError, one_line
from defonet.tracking.stores import mlflow_client, sqlite_file

#: The artifact path of the MLflow model inside its run.
MODEL_ARTIFACT = "generator_model"
#: The run's artifact folder of every training's exported files (`generator.pt` among them):
#: a run without a logged model (a sweep trial) still loads from `runs:/<id>` through it.
RUN_FILES_FOLDER = "model"
#: The checkpoint's key among the pyfunc model's artifacts (read by `pyfunc_model.py`).
CHECKPOINT_ARTIFACT = "generator"
BEST_ALIAS = "best"
URI_SCHEMES = ("models:/", "runs:/")


def registered_name(experiment: str) -> str:
    return f"defonet-{experiment}"


def is_model_uri(text: str | Path) -> bool:
    return str(text).startswith(URI_SCHEMES)


def _model_code() -> Path:
    """The pyfunc's code file: MLflow logs it as the model (models-from-code), no pickle."""
    return Path(__file__).with_name("pyfunc_model.py")


def input_example(loaded) -> dict[str, np.ndarray]:
    """One request the model answers: an empty grid of its resolution and the middle of each
    condition field's fitted range (the first category of a categorical one)."""
    grid = np.zeros((1, *loaded.grid.shape), np.float32)
    row = [code.low if code.field.kind == "categorical" else (code.low + code.high) / 2
           for code in loaded.encoder.codes]
    return {"occupancy": grid, "condition": np.asarray([row], np.float64)}


def signature(resolution: int, n_condition_fields: int):
    """Input grid + raw condition → the primary output, all float tensors."""
    from mlflow.models import ModelSignature
    from mlflow.types.schema import Schema, TensorSpec

    grid = (-1, resolution, resolution, resolution)
    return ModelSignature(
        inputs=Schema([TensorSpec(np.dtype(np.float32), grid, "occupancy"),
                       TensorSpec(np.dtype(np.float64), (-1, n_condition_fields), "condition")]),
        outputs=Schema([TensorSpec(np.dtype(np.float32), grid, "output")]))


@dataclass(frozen=True)
class Registered:
    name: str
    version: str
    #: whether this version now holds the `best` alias
    best: bool
    #: whether it beat the holder of `best` (and took the alias only if it was allowed to)
    beat_best: bool = False


def log_and_register(tracking_uri: str, run_id: str, checkpoint: Path, experiment: str,
                     monitor: str, mode: str, value: float, *, move_best: bool) -> Registered:
    """Log `checkpoint` as the run's MLflow model, register it as a new version of
    `defonet-<experiment>` and, if `move_best`, move the `best` alias to it when its `monitor`
    value beats the current best's (`mode` min or max)."""
    from defonet.tracking.remote import reported_unreachable

    # MLflow's fluent API below has no client of ours to report an unreachable server.
    with reported_unreachable(tracking_uri):
        return _log_and_register(tracking_uri, run_id, checkpoint, experiment, monitor, mode,
                                 value, move_best)


def _log_and_register(tracking_uri: str, run_id: str, checkpoint: Path, experiment: str,
                      monitor: str, mode: str, value: float, move_best: bool) -> Registered:
    import mlflow

    from defonet import __version__
    from defonet.models.checkpoint import load_generator

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    loaded = load_generator(checkpoint)
    client = mlflow_client(tracking_uri)
    mlflow.set_tracking_uri(tracking_uri)
    name = registered_name(experiment)
    with mlflow.start_run(run_id=run_id):
        info = mlflow.pyfunc.log_model(
            name=MODEL_ARTIFACT, python_model=str(_model_code()),
            artifacts={CHECKPOINT_ARTIFACT: str(checkpoint)},
            signature=signature(loaded.grid.resolution, len(loaded.condition_fields)),
            input_example=input_example(loaded),
            # Stated, not inferred: inference imports the model in a subprocess (slow).
            pip_requirements=[f"defonet=={__version__}"],
            metadata={"monitor": monitor, "monitor_value": float(value), "experiment": experiment})
    try:
        client.get_registered_model(name)
    except Exception:  # noqa: BLE001 - MLflow raises its own type for "does not exist"
        client.create_registered_model(name, description=f"defonet generators of experiment {experiment}")
    # The logged model's id with its `models:/m-…` URI: a tracking server refuses that source
    # without it (an embedded store does not check).
    version = client.create_model_version(name, info.model_uri, run_id=run_id,
                                          model_id=info.model_id,
                                          tags={"monitor": monitor, "monitor_value": str(value)})
    better = _is_better(client, name, value, mode)
    if better and move_best:
        client.set_registered_model_alias(name, BEST_ALIAS, version.version)
    return Registered(name, str(version.version), better and move_best, better)


def _is_better(client, name: str, value: float, mode: str) -> bool:
    try:
        current = client.get_model_version_by_alias(name, BEST_ALIAS)
    except Exception:  # noqa: BLE001 - no alias yet
        return True
    try:
        previous = float(current.tags.get("monitor_value"))
    except (TypeError, ValueError):
        return True
    return value < previous if mode == "min" else value > previous


def _require_existing_store(uri: str, store: str) -> None:
    """Reading a model must not create a store: MLflow makes an empty sqlite file on first use."""
    database = sqlite_file(store)
    if database is not None and not database.is_file():
        raise UserError(f"model {uri}: no MLflow store at {store} "
                        "(set MLFLOW_TRACKING_URI to the store that holds it)")


def _bare_run_artifact(uri: str, store: str) -> str:
    """A bare `runs:/<id>`: its MLflow model, or where the run logged none (a sweep trial's run,
    `logger.register_model=false`), the exported files it logged."""
    run_id = uri.removeprefix("runs:/")
    try:
        logged = {a.path for a in mlflow_client(store).list_artifacts(run_id)}
    except UserError:  # an unreachable server, said in one line
        raise
    except Exception:  # noqa: BLE001 - an unknown run: the download below names it
        logged = set()
    folder = RUN_FILES_FOLDER if RUN_FILES_FOLDER in logged and MODEL_ARTIFACT not in logged \
        else MODEL_ARTIFACT
    return f"{uri}/{folder}"


def checkpoint_from_uri(uri: str, tracking_uri: str | None, folder: Path) -> Path:
    """Download the `generator.pt` behind a `models:/…` or `runs:/…` URI into `folder` and
    return its path; an unknown model, version or run is one `UserError` line."""
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    try:
        import mlflow
    except ImportError:
        raise UserError(f"{uri}: loading a model URI needs MLflow (pip install mlflow)") from None
    import logging

    logging.getLogger("mlflow").setLevel(logging.WARNING)  # store set-up chatter on stderr
    store = tracking_uri or mlflow.get_tracking_uri()
    _require_existing_store(uri, store)
    mlflow.set_tracking_uri(store)
    if uri.startswith("runs:/") and uri.rstrip("/").count("/") == 1:
        uri = _bare_run_artifact(uri.rstrip("/"), store)
    try:
        local = Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, dst_path=str(folder)))
    except Exception as exc:  # noqa: BLE001 - MLflow's own errors name what is missing
        raise UserError(f"model {uri} could not be loaded from {mlflow.get_tracking_uri()}: "
                        f"{one_line(exc)[:200]}") from None
    found = sorted(local.rglob("generator.pt")) if local.is_dir() else [local]
    if not found or not found[0].is_file():
        raise UserError(f"model {uri} holds no generator.pt (not a defonet model)")
    return found[0]
