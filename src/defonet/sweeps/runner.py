"""Drive an Optuna study directly (not the Hydra sweeper, which pins optuna < 3).

One call of `run_sweep` is one worker. Any number of workers, on one machine or many, share a
study through its RDB storage (`sqlite:///optuna.db` by default; or an Optuna journal file,
`journal:<path>`, for processes on one host); together they run exactly
`n_trials` counted trials:
- counted = complete + pruned + running + failed-and-not-retried; before each trial a worker
  stops if the count is reached, and a worker that lost the race for the last slot (its new
  trial's number is not among the first `n_trials` counted) gives the slot back at once;
- a killed worker's trial is failed on the next start (its pid is gone on this host, or its
  Optuna heartbeat went stale elsewhere: RDB storages only) and re-enqueued with the same parameters, so a rerun
  of the same command resumes the study where it stopped.
Each trial composes the train config (experiment + sweep overrides + the trial's suggestions)
and calls the same `train` function `src/train.py` uses.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from defonet.config import compose
from defonet.errors import ConfigError, UserError, one_line
from defonet.sweeps.spec import CHAIN_GROUP, CRITIC_LAYERS, SweepSpec
from defonet.tracking import pid_alive, redact_credentials, run_exists, worker_identity
from defonet.tracking import studies as tracking
from defonet.tracking.stores import create_whole

log = logging.getLogger(__name__)

PARENT_ATTR = "mlflow_parent_run_id"
SURPLUS_ATTR = "surplus"
KILLED_ATTR = "killed"
OVERRIDES_ATTR = "overrides"
#: What one training of a trial was (`training_setup`), for the report's set-up block.
SETUP_ATTR = "setup"
ERROR_ATTR = "error"
#: A worker stops after this many failed trials in a row (a broken dataset or config fails
#: every trial the same way; better one clear line than n_trials tracebacks).
MAX_FAILURES_IN_A_ROW = 3


@dataclass
class SweepResult:
    study_name: str
    parent_run_id: str
    n_complete: int
    n_pruned: int
    n_failed: int
    best_trial_number: int | None
    best_value: float | None
    best_params: dict
    best_config_path: Path | None
    ran_here: list[int] = field(default_factory=list)
    report: dict | None = None


class _TrialError(Exception):
    """A trial that failed (training error, bad suggested config): the study goes on."""


class _Surplus(Exception):  # noqa: N818 - a control signal, not an error
    """This worker's trial came after the study was already full."""


# --------------------------------------------------------------------------------------------
# configs

def load_callable(path: str) -> Callable:
    module_name, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"cannot load {path!r}: {one_line(exc)}") from None


def compose_train(spec: SweepSpec, overrides: list[str]) -> DictConfig:
    experiment = [f"+experiment={spec.experiment}"] if spec.experiment else []
    conf_dir = Path(spec.train_conf_dir) if spec.train_conf_dir else None
    # Training keeps the generator that is best on the metric the study optimises.
    monitor = [f"++monitor.metric={spec.metric}",
               f"++monitor.mode={'min' if spec.direction == 'minimize' else 'max'}"]
    return compose(spec.train_config,
                   experiment + list(spec.train_overrides) + monitor + overrides,
                   conf_dir=conf_dir)


def training_setup(cfg: DictConfig, model_dir: Path) -> dict:
    """What one trial's training was, read from its composed config and from the files the
    training wrote (`train_metrics.json`, `run_identity.json`): model, profile, condition
    encoding, epochs and optimiser steps, starting weights, dataset hash, CPU and seconds."""
    from defonet.training import IDENTITY_FILE, METRICS_FILE

    def read(name: str) -> dict:
        try:
            return json.loads((model_dir / name).read_text())
        except (OSError, ValueError):
            return {}

    metrics, identity = read(METRICS_FILE), read(IDENTITY_FILE)
    condition = OmegaConf.to_container(cfg.condition, resolve=True) if "condition" in cfg else {}
    return {
        "model": str(OmegaConf.select(cfg, "model.name", default="?")),
        "profile": str(OmegaConf.select(cfg, "profile_name", default="?")),
        "condition": str(condition.get("kind", "?")) + (
            f" {condition['kinds']}" if condition.get("kinds") else ""),
        "loss": str(OmegaConf.select(cfg, "loss.name", default="?")),
        "beta": OmegaConf.select(cfg, "loss.beta", default=None),
        "max_epochs": OmegaConf.select(cfg, "trainer.max_epochs", default=None),
        "epochs": metrics.get("epochs_run"), "steps": metrics.get("steps"),
        "init_from": None if cfg.get("init_from") in (None, "") else Path(
            str(cfg.init_from)).parent.name,
        "dataset_hash": identity.get("dataset_hash"), "cpu": metrics.get("cpu"),
        "torch": metrics.get("torch"), "train_seconds": metrics.get("train_seconds"),
    }


def resolve_choices(spec: SweepSpec, probe: DictConfig) -> dict[str, list]:
    """Concrete choices per categorical parameter (`critic_layers` → 0..len(critic channels))."""
    out: dict[str, list] = {}
    for param in spec.params:
        if param.kind != "categorical":
            continue
        if param.choices == CRITIC_LAYERS:
            channels = OmegaConf.select(probe, "model.critic.channels")
            if channels is None:
                raise ConfigError(
                    f"sweep.params.{param.name}: choices {CRITIC_LAYERS!r} needs "
                    "model.critic.channels in the train config"
                )
            out[param.name] = list(range(len(channels) + 1))
        else:
            out[param.name] = list(param.choices)
    return out


def tracking_settings(spec: SweepSpec, probe: DictConfig) -> tuple[str, str, list[str]]:
    """(tracking URI, MLflow experiment, overrides that make training log to the same place)."""
    uri = (spec.tracking_uri or OmegaConf.select(probe, "logger.tracking_uri")
           or os.environ.get("MLFLOW_TRACKING_URI") or "sqlite:///mlflow.db")
    name = (spec.mlflow_experiment or OmegaConf.select(probe, "logger.experiment_name")
            or OmegaConf.select(probe, "experiment_name") or f"sweep-{spec.study_name}")
    overrides = []
    if spec.tracking_uri and OmegaConf.select(probe, "logger.tracking_uri") is not None:
        overrides.append(f"logger.tracking_uri={spec.tracking_uri}")
    if spec.mlflow_experiment and OmegaConf.select(probe, "logger.experiment_name") is not None:
        overrides.append(f"logger.experiment_name={spec.mlflow_experiment}")
    return str(uri), str(name), overrides


# --------------------------------------------------------------------------------------------
# the study

def make_storage(spec: SweepSpec, attempts: int = 5):
    """The study's storage: an RDB (with heartbeats, so a dead worker's trial on another host is
    failed and retried), or an Optuna journal file (`journal:<path>`, for worker processes on
    one host without a database; a dead worker there is found by its recorded pid).

    Workers starting together may race to create an RDB schema; the loser retries."""
    if spec.storage.startswith(JOURNAL_PREFIX):
        return _journal_storage(spec.storage)
    import warnings

    from optuna.exceptions import ExperimentalWarning
    from optuna.storages import RDBStorage

    engine_kwargs = {}
    if spec.storage.startswith("sqlite"):
        # Workers share one file: wait for its lock instead of failing with "database is locked".
        engine_kwargs = {"connect_args": {"timeout": 60}}
    for attempt in range(attempts):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ExperimentalWarning)
                create_whole(spec.storage, _build_optuna_store)  # a new sqlite file, whole
                return RDBStorage(
                    spec.storage, engine_kwargs=engine_kwargs,
                    heartbeat_interval=spec.heartbeat_interval_s,
                    grace_period=spec.grace_period_s,
                    heartbeat_stale_trial_callback=_retry_callback(spec.max_retry),
                )
        except Exception as exc:  # SQLAlchemy raises many types for a bad URL or a busy schema
            racing = "UNIQUE constraint" in str(exc) or "already exists" in str(exc) \
                or "locked" in str(exc)
            if racing and attempt + 1 < attempts:
                time.sleep(0.5 * (attempt + 1))
                continue
            raise ConfigError(
                f"sweep.storage={redact_credentials(spec.storage)!r}: {one_line(exc)[:300]}"
            ) from None
    raise AssertionError("unreachable")


#: `journal:optuna.journal` (relative to the working folder) or `journal:///abs/path`
JOURNAL_PREFIX = "journal:"


def journal_path(storage: str) -> Path:
    """The file a `journal:` storage names."""
    rest = storage[len(JOURNAL_PREFIX):]
    if rest.startswith("///"):
        rest = rest[2:]
    elif rest.startswith("//"):
        raise ConfigError(f"sweep.storage={storage!r}: a journal is a local file "
                          "(journal:relative/path or journal:///absolute/path)")
    if not rest.strip():
        raise ConfigError(f"sweep.storage={storage!r} names no journal file")
    return Path(rest)


def _journal_storage(storage: str):
    """Optuna's journal file: appends under a file lock, so worker processes on one host (or on
    a shared filesystem with working locks) share it; Optuna keeps no heartbeats in it."""
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock

    path = journal_path(storage)
    if not path.parent.is_dir():
        raise ConfigError(f"sweep.storage={storage!r}: folder {path.parent} does not exist")
    try:
        # an open(O_EXCL) lock file: works where symlinks do not (some network filesystems)
        return JournalStorage(JournalFileBackend(str(path), lock_obj=JournalFileOpenLock(str(path))))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"sweep.storage={storage!r}: {one_line(exc)[:300]}") from None


def _build_optuna_store(uri: str) -> None:
    from optuna.storages import RDBStorage

    RDBStorage(uri).engine.dispose()  # the schema is made here; close the file before linking


def _retry_callback(max_retry: int | None):
    import warnings

    from optuna.exceptions import ExperimentalWarning
    from optuna.storages import RetryHeartbeatStaleTrialCallback

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        return RetryHeartbeatStaleTrialCallback(max_retry=max_retry)


def _retried_number(trial) -> int | None:
    import warnings

    from optuna.exceptions import ExperimentalWarning
    from optuna.storages import RetryHeartbeatStaleTrialCallback

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        return RetryHeartbeatStaleTrialCallback.retried_trial_number(trial)


def sampler_seed(spec: SweepSpec, worker: int, study) -> int:
    """Distinct, reproducible seeds per worker and per resumption for the stochastic samplers.
    The grid sampler keeps `sweep.seed`: the study stores visited cells by their index in its
    seed-shuffled grid, so a worker or a resumption with another seed would read those indices
    as other cells (a killed-and-resumed beta ablation ran one cell twice and skipped one)."""
    if spec.sampler == "grid":
        return spec.seed
    return spec.seed + 100_003 * worker + len(study.get_trials(deepcopy=False))


def make_sampler(spec: SweepSpec, choices: Mapping[str, list], seed: int):
    import optuna

    if spec.sampler == "grid":
        return optuna.samplers.GridSampler({p.name: choices[p.name] for p in spec.params}, seed=seed)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed)


def make_pruner(spec: SweepSpec):
    import optuna

    if spec.pruner.kind == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(
        n_startup_trials=spec.pruner.n_startup_trials, n_warmup_steps=spec.pruner.n_warmup_steps
    )


SIGNATURE_ATTR = "defonet.signature"


def trial_inputs(probe: DictConfig) -> dict:
    """What a trial's result depends on besides its config: the code that trains it (a digest
    of the `defonet` package's Python sources, path and bytes in sorted order) and the dataset
    (its manifest's digest, which names every shard's checksum). A study whose trials were
    trained by other code or on another dataset is not the one this sweep would run."""
    import hashlib

    import defonet
    from defonet.data.dataset import MANIFEST

    package = Path(defonet.__file__).resolve().parent
    code = hashlib.sha256()
    for source in sorted(package.rglob("*.py")):
        code.update(source.relative_to(package).as_posix().encode() + b"\0")
        code.update(source.read_bytes())
    data_path = OmegaConf.select(probe, "data.path")
    manifest = Path(str(data_path)) / MANIFEST if data_path else None
    dataset = (hashlib.sha256(manifest.read_bytes()).hexdigest()
               if manifest is not None and manifest.is_file() else None)
    return {"code_sha256": code.hexdigest(), "dataset_sha256": dataset}


def study_signature(spec: SweepSpec, inputs: Mapping) -> dict:
    """What makes two sweeps the same study: the search space, what every trial composes, and
    the code and data it trains on (`trial_inputs`)."""
    return {"params": [dataclasses.asdict(p) for p in spec.params],
            "experiment": spec.experiment, "train_config": spec.train_config,
            "train_overrides": list(spec.train_overrides), "metric": spec.metric,
            "direction": spec.direction, "inputs": dict(inputs),
            # only a chained study records its chain: an older study's signature still matches
            **({"chain": [[link, list(o)] for link, o in spec.chain]} if spec.chain else {})}


def _changed_signature(study, wanted: dict) -> list[str]:
    """The signature keys in which the stored study differs (none for a study from before
    signatures)."""
    recorded = study.user_attrs.get(SIGNATURE_ATTR)
    wanted = json.loads(json.dumps(wanted))  # as stored: tuples become lists
    if recorded is None or recorded == wanted:
        return []
    return sorted(k for k in set(recorded) | set(wanted) if recorded.get(k) != wanted.get(k))


def open_study(spec: SweepSpec, storage, sampler, pruner, inputs: Mapping):
    """(study, created_here). Exactly one of several racing workers creates the study; the
    others join it only if it is the same sweep (`study_signature`). A study of another sweep
    is refused (`sweep.resume: check`), joined (`force`), or deleted and begun again
    (`restart`: what a DVC stage does, so that a stage rerun for changed code or data trains
    afresh, and a stage killed half-way resumes its own study)."""
    import optuna

    signature = study_signature(spec, inputs)

    def create():
        study = optuna.create_study(storage=storage, study_name=spec.study_name, sampler=sampler,
                                    pruner=pruner, direction=spec.direction, load_if_exists=False)
        study.set_user_attr(SIGNATURE_ATTR, signature)
        return study

    try:
        return create(), True
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=spec.study_name, storage=storage, sampler=sampler,
                                  pruner=pruner)
    changed = _changed_signature(study, signature)
    if changed and spec.resume == "restart":
        print(f"sweep {spec.study_name}: its {len(study.trials)} trial(s) were run with another "
              f"{' and '.join(changed)}: deleted, the study begins again", file=sys.stderr)
        optuna.delete_study(study_name=spec.study_name, storage=storage)
        return create(), True
    if changed and spec.resume != "force":
        raise ConfigError(
            f"study {spec.study_name!r} was started with another {' and '.join(changed)}: its "
            f"trials would not be comparable; use a new sweep.study_name, sweep.resume=restart "
            f"to begin it again, or sweep.resume=force to join it")
    wanted = optuna.study.StudyDirection.MINIMIZE if spec.direction == "minimize" \
        else optuna.study.StudyDirection.MAXIMIZE
    if study.direction != wanted:
        raise ConfigError(
            f"study {spec.study_name!r} exists with direction {study.direction.name.lower()}, "
            f"the sweep asks {spec.direction}: use another sweep.study_name"
        )
    return study, False


def is_counted(trial, retried: set[int]) -> bool:
    """Whether a trial takes one of the study's `n_trials` slots."""
    from optuna.trial import TrialState

    attrs = trial.user_attrs
    if attrs.get(SURPLUS_ATTR):
        return False
    if trial.state in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING):
        return True
    if trial.state == TrialState.FAIL:
        # A killed trial that was re-enqueued is replaced by its retry.
        return not attrs.get(KILLED_ATTR) and trial.number not in retried
    return False


def trial_line(study_name: str, study, number: int, n_trials: int, elapsed_s: float,
               ran_here: int) -> str:
    """One progress line per finished trial: its outcome, the best so far, how many of the
    study's trials are done and, from this worker's pace, the time left."""
    trials = {t.number: t for t in study.get_trials(deepcopy=False)}
    trial = trials.get(number)
    state = trial.state.name if trial is not None else "?"
    value = f" value {trial.value:.4g}" if trial is not None and trial.value is not None else ""
    try:
        best = f"best {study.best_value:.4g} (trial {study.best_trial.number})"
    except ValueError:
        best = "no complete trial yet"
    done = len(counted_trials(study))
    left = max(n_trials - done, 0)
    eta = f"ETA {elapsed_s / max(ran_here, 1) * left / 60:.1f} min" if left else "done"
    return (f"sweep {study_name}: trial {number} {state}{value} · {best} · "
            f"{min(done, n_trials)}/{n_trials} trials · {eta}")


def counted_trials(study) -> list:
    trials = study.get_trials(deepcopy=False)
    retried = {_retried_number(t) for t in trials} - {None}
    return [t for t in trials if is_counted(t, retried)]


def fail_dead_trials(study, client, grace_period_s: float) -> list[int]:
    """Fail RUNNING trials whose worker died on this host, close their runs, re-enqueue them.

    Workers on other hosts are covered by Optuna's heartbeat (failed after the grace period).
    A RUNNING trial that names no worker was killed between Optuna creating it and its
    objective starting (a few milliseconds; the kill campaign hit it once in 20 points): no
    process can be asked about it, so once it is older than the grace period it is failed too."""
    from optuna.trial import TrialState

    me = worker_identity()
    failed = []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        attrs = trial.user_attrs
        if "worker_pid" not in attrs:
            if not _older_than(trial, grace_period_s):
                continue
        elif attrs.get("worker_host") != me["worker_host"]:
            continue
        elif attrs["worker_pid"] == me["worker_pid"] or pid_alive(int(attrs["worker_pid"])):
            continue
        study._storage.set_trial_user_attr(trial._trial_id, KILLED_ATTR, True)
        if not study._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL):
            continue  # someone else finished it meanwhile
        failed.append(trial.number)
        run_id = attrs.get(tracking.RUN_ID_ATTR)
        if run_id and run_exists(client, run_id):
            tracking.close_trial_run(client, run_id, "FAIL", error="worker killed; retried")
        _retry_callback(None)(study, study._storage.get_trial(trial._trial_id))
        log.warning("trial %d: its worker (pid %s) is gone; marked failed and re-enqueued",
                    trial.number, attrs.get("worker_pid", "never recorded"))
    return failed


def _older_than(trial, seconds: float) -> bool:
    import datetime

    started = trial.datetime_start  # Optuna's local wall clock, naive
    return started is None or (datetime.datetime.now() - started).total_seconds() > seconds


def ownerless_running(trials) -> list[int]:
    """Numbers of the RUNNING trials that name no worker (see `fail_dead_trials`)."""
    from optuna.trial import TrialState

    return [t.number for t in trials
            if t.state == TrialState.RUNNING and "worker_pid" not in t.user_attrs]


def ensure_parent_run(spec: SweepSpec, study, created: bool, client, experiment_id: str,
                      params: dict) -> str:
    """The study's parent run: created by the worker that created the study, else awaited."""
    if not created:
        existing = study.user_attrs.get(PARENT_ATTR) or _await_parent(study)
        if existing and run_exists(client, existing):
            return existing
    tags = {"optuna.storage": redact_credentials(spec.storage), "optuna.sampler": spec.sampler}
    run_id = tracking.create_parent_run(client, experiment_id, spec.study_name, tags, params)
    study.set_user_attr(PARENT_ATTR, run_id)
    return run_id


def _await_parent(study, wait_s: float = 30.0) -> str | None:
    """A worker that loaded a fresh study waits for its creator to publish the parent run."""
    import optuna

    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        fresh = optuna.load_study(study_name=study.study_name, storage=study._storage)
        if PARENT_ATTR in fresh.user_attrs:
            return fresh.user_attrs[PARENT_ATTR]
        if fresh.trials:  # an old study without a parent: make one
            return None
        time.sleep(0.2)
    return None


# --------------------------------------------------------------------------------------------
# one worker

def run_sweep(spec: SweepSpec, *, worker: int = 0, train_fn: Callable | None = None,
              evaluate_fn: Callable | None = None) -> SweepResult:
    """Run this worker's share of the study; returns the study's state when it stops."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    train_fn = train_fn or load_callable(spec.train_fn)
    if spec.test_metrics and evaluate_fn is None:
        evaluate_fn = load_callable(spec.evaluate_fn)
    probe = compose_train(spec, [])  # bad experiment/overrides fail here, before any work
    choices = resolve_choices(spec, probe)
    for param in spec.params:
        _check_key(spec, probe, param.name)
    n_trials: float = spec.n_trials if spec.n_trials is not None else math.inf  # timeout only
    if spec.sampler == "grid":
        n_trials = min(n_trials, spec.grid_size(choices))
    storage = make_storage(spec)  # a bad storage URL fails before the tracking store is touched
    tracking_uri, experiment_name, tracking_overrides = tracking_settings(spec, probe)
    client = tracking.client_for(tracking_uri)
    experiment_id = tracking.experiment_id_for(client, experiment_name, tracking_uri)

    study, created = open_study(spec, storage, make_sampler(spec, choices, spec.seed),
                                make_pruner(spec), trial_inputs(probe))
    study.sampler = make_sampler(spec, choices, sampler_seed(spec, worker, study))
    parent_id = ensure_parent_run(spec, study, created, client, experiment_id,
                                  _parent_params(spec, choices, n_trials))
    tracking.set_parent_status(client, parent_id, "RUNNING")
    fail_dead_trials(study, client, spec.grace_period_s)

    ran_here: list[int] = []
    context = _TrialContext(spec, choices, tracking_overrides, parent_id, tracking_uri, client,
                            train_fn, evaluate_fn)
    started = time.monotonic()
    interrupted = False
    failures = 0
    waited_for: set[int] = set()
    try:
        while True:
            if spec.timeout_s is not None and time.monotonic() - started >= spec.timeout_s:
                break
            counted = counted_trials(study)
            if len(counted) >= n_trials:
                waiting = ownerless_running(counted)
                if not waiting:
                    break
                # A slot is held by a trial nobody runs: wait out the grace period, then it is
                # failed and re-enqueued, and this worker runs it.
                if not waited_for:
                    print(f"sweep {spec.study_name}: trial(s) {waiting} name no worker (killed "
                          f"as they started?); retrying them once {spec.grace_period_s} s old",
                          file=sys.stderr, flush=True)
                waited_for.update(waiting)
                time.sleep(1.0)
                fail_dead_trials(study, client, spec.grace_period_s)
                continue
            try:
                study.optimize(lambda trial: context.objective(study, trial, n_trials),
                               n_trials=1, catch=(_TrialError,),
                               callbacks=[context.after_trial])
            except _Surplus:
                break
            if context.last_trial is not None:
                ran_here.append(context.last_trial)
                print(trial_line(spec.study_name, study, context.last_trial, n_trials,
                                 time.monotonic() - started, len(ran_here)),
                      file=sys.stderr, flush=True)
                failures = failures + 1 if context.last_failed else 0
                if failures >= MAX_FAILURES_IN_A_ROW:
                    raise UserError(
                        f"sweep {spec.study_name}: {failures} trials failed in a row, stopping; "
                        f"last error: {context.last_error}"
                    )
    except KeyboardInterrupt:
        interrupted = True
        context.close_current(study, "FAIL", "interrupted")
        raise
    finally:
        finished = _finish(spec, study, client, parent_id, interrupted, context.evaluate_report)
    finished.ran_here = ran_here
    return finished


def _check_key(spec: SweepSpec, probe: DictConfig, name: str) -> None:
    """Groups and keys a parameter overrides must exist, so a typo fails before training."""
    key = spec.param(name).override_key
    if OmegaConf.select(probe, key, default="__missing__") == "__missing__":
        raise ConfigError(f"sweep.params.{name}: {key!r} is not a key of the train config")


def _parent_params(spec: SweepSpec, choices: Mapping, n_trials: float) -> dict:
    params = {"sweep.name": spec.name, "sweep.sampler": spec.sampler, "sweep.seed": spec.seed,
              "sweep.n_trials": n_trials if math.isfinite(n_trials) else None, "sweep.metric": spec.metric,
              "sweep.direction": spec.direction, "sweep.experiment": spec.experiment,
              "sweep.train_overrides": list(spec.train_overrides)}
    for p in spec.params:
        space = choices.get(p.name) or [p.low, p.high] + (["log"] if p.log else [])
        params[f"space.{p.name}"] = f"{p.kind} {space}"
    return params


class _TrialContext:
    """Everything one trial needs, and the bookkeeping after it."""

    def __init__(self, spec, choices, tracking_overrides, parent_id, tracking_uri, client,
                 train_fn, evaluate_fn):
        self.spec = spec
        self.choices = choices
        self.tracking_overrides = tracking_overrides
        self.parent_id = parent_id
        self.tracking_uri = tracking_uri
        self.client = client
        self.train_fn = train_fn
        self.evaluate_fn = evaluate_fn
        self.current = None
        self.last_trial: int | None = None
        self.last_failed = False
        self.last_error = ""
        self.evaluate_report = spec.report is not None

    def objective(self, study, trial, n_trials: float) -> float:
        # The worker first: importing the pruning callback pulls Lightning (~14 s cold), and a
        # RUNNING trial without a worker is failed by others once older than the grace period.
        self.current, self.last_trial = trial, None
        for key, value in worker_identity().items():
            trial.set_user_attr(key, value)
        if trial.user_attrs.get(KILLED_ATTR):
            # A retry starts with its killed predecessor's user attrs (Optuna's retry callback
            # copies them): this trial was not killed, and a genuine failure of it must count.
            trial.set_user_attr(KILLED_ATTR, False)
        from optuna_integration import PyTorchLightningPruningCallback  # noqa: F401 - the slow import

        if not _has_slot(study, trial, n_trials):
            trial.set_user_attr(SURPLUS_ATTR, True)
            self.current = None
            raise _Surplus()
        self.last_trial = trial.number
        try:
            values = {p.name: p.suggest(trial, self.choices.get(p.name)) for p in self.spec.params}
            overrides = [self.spec.param(n).override_for(v) for n, v in values.items()]
            overrides += self.tracking_overrides + ["++overwrite=true"]
            if not self.spec.register_models:
                # A trial is a measurement, not a deliverable: registering it would let an
                # ablation's variant (an autoencoder, a narrower network) take the
                # experiment's @best alias that `defonet predict models:/…@best` loads.
                overrides.append("++logger.register_model=false")
            else:
                # Asked for: a registered trial competes for @best as a pipeline training does.
                overrides.append("++logger.move_best_alias=true")
            if not self.spec.chain:
                return self._train(trial, values, overrides, link=None)
            start: Path | None = None
            for link, link_overrides in self.spec.chain:
                begin = [] if start is None else [f"init_from={start.resolve()}"]
                value = self._train(trial, {**values, CHAIN_GROUP: link},
                                    overrides + list(link_overrides) + begin, link=link)
                start = self.spec.model_dir(trial.number, link) / "generator.pt"
            # the trial's value is its last link's: the model the chain delivers
            return value
        except Exception as exc:
            import optuna

            if isinstance(exc, optuna.TrialPruned):
                raise
            trial.set_user_attr(ERROR_ATTR, one_line(f"{type(exc).__name__}: {exc}")[:2000])
            if isinstance(exc, UserError):  # one line says it all: no traceback
                raise _TrialError(one_line(exc)) from None
            raise _TrialError(str(exc)) from exc

    def _train(self, trial, values: dict, overrides: list[str], link: str | None) -> float:
        """Train one model of the trial into its folder; record its validation (and test)
        metrics and its set-up on the trial, under `<link>:` for a chain link."""
        model_dir = self.spec.model_dir(trial.number, link)
        # A trial's folder is the sweep's own: a rerun study may train into it afresh.
        overrides = overrides + [f"paths.model_dir={model_dir.resolve()}"]
        prefix = "" if link is None else f"{link}:"
        trial.set_user_attr(OVERRIDES_ATTR, overrides)
        cfg = compose_train(self.spec, overrides)
        callbacks = []
        pruner = None
        if link is None:
            from optuna_integration import PyTorchLightningPruningCallback

            pruner = PyTorchLightningPruningCallback(trial, monitor=self.spec.metric)
            callbacks.append(pruner)
        tagger = tracking.make_trial_run_tagger(trial, self.parent_id, self.spec.study_name,
                                                self.tracking_uri, values)
        result = self.train_fn(cfg, extra_callbacks=[*callbacks, tagger],
                               mlflow_parent_run_id=self.parent_id)
        if pruner is not None:
            pruner.check_pruned()
        value = float(result.monitor_value)
        if not math.isfinite(value):
            raise ValueError(f"{self.spec.metric} is {value}")
        for key, metric in (getattr(result, "metrics", None) or {}).items():
            # the last epoch's validation metrics, for the ablation table and comparisons
            if key.startswith("val/") and isinstance(metric, (int, float)):
                trial.set_user_attr(prefix + key, float(metric))
        if self.evaluate_fn is not None:
            test = self.evaluate_fn(cfg, result)
            for key, metric in test.items():
                if isinstance(metric, list):  # per-sample values: kept on the trial only
                    trial.set_user_attr(prefix + key, metric)
                    continue
                trial.set_user_attr(prefix + key, float(metric))
                if tagger.run_id:
                    self.client.log_metric(tagger.run_id, key, float(metric))
        trial.set_user_attr(prefix + SETUP_ATTR, training_setup(cfg, model_dir))
        trial.set_user_attr(prefix + self.spec.metric, value)
        return value

    def after_trial(self, study, frozen) -> None:
        """Close the trial's run with its outcome; record the value curve on the parent."""
        self.current = None
        state = frozen.state.name
        if state in ("COMPLETE", "PRUNED") and not self.spec.keep_checkpoints:
            drop_lightning_checkpoints(self.spec.trial_dir(frozen.number))
        self.last_failed = state == "FAIL"
        self.last_error = frozen.user_attrs.get(ERROR_ATTR, "")
        run_id = frozen.user_attrs.get(tracking.RUN_ID_ATTR)
        if run_id and run_exists(self.client, run_id):
            tracking.close_trial_run(self.client, run_id, state, frozen.value,
                                     frozen.user_attrs.get(ERROR_ATTR))
        if frozen.value is not None:
            self.client.log_metric(self.parent_id, "trial_value", frozen.value, step=frozen.number)
        try:
            best = study.best_value
        except ValueError:
            return
        self.client.log_metric(self.parent_id, "best_value", best, step=frozen.number)

    def close_current(self, study, state: str, reason: str) -> None:
        """An interrupted trial: close its run, and re-enqueue it so a rerun resumes it."""
        from optuna.trial import TrialState

        trial = self.current
        if trial is None:
            return
        frozen = study._storage.get_trial(trial._trial_id)
        run_id = frozen.user_attrs.get(tracking.RUN_ID_ATTR)
        if run_id and run_exists(self.client, run_id):
            tracking.close_trial_run(self.client, run_id, state, error=reason)
        if frozen.state == TrialState.FAIL:
            _retry_callback(None)(study, frozen)


def drop_lightning_checkpoints(trial_dir: Path) -> None:
    """A finished trial's Lightning checkpoints (~90 MB for slim) serve nothing: a rerun trains
    a trial afresh and the report reads its generator.pt. Only the files training writes go."""
    from defonet.training import lightning_checkpoints

    for path in lightning_checkpoints(trial_dir):
        path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # not empty: something of the user's is kept
        path.parent.rmdir()


def _has_slot(study, trial, n_trials: float) -> bool:
    """Trials are numbered in creation order, so the first `n_trials` counted ones win a race."""
    earlier = [t for t in counted_trials(study) if t.number < trial.number]
    return len(earlier) < n_trials


def _finish(spec: SweepSpec, study, client, parent_id: str, interrupted: bool,
            with_report: bool) -> SweepResult:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best = None
    if complete:
        best = study.best_trial
    best_path = None
    if best is not None:
        best_path = write_best_config(spec, best)
        tracking.log_file_artifact(client, parent_id, best_path)
        client.log_metric(parent_id, "best_value", best.value, step=best.number)
        client.set_tag(parent_id, "optuna.best_trial", str(best.number))
        client.set_tag(parent_id, "optuna.best_params", str(best.params))
    report = None
    if with_report and complete:
        from defonet.sweeps.ablation import write_ablation_report

        report = write_ablation_report(spec, complete, client, parent_id)
    still_running = any(t.state == TrialState.RUNNING for t in study.get_trials(deepcopy=False))
    if interrupted:
        tracking.set_parent_status(client, parent_id, "KILLED")
    elif not still_running:
        tracking.set_parent_status(client, parent_id, "FINISHED")
    return SweepResult(
        study_name=spec.study_name, parent_run_id=parent_id, n_complete=len(complete),
        n_pruned=sum(t.state == TrialState.PRUNED for t in trials),
        n_failed=sum(t.state == TrialState.FAIL and not t.user_attrs.get(SURPLUS_ATTR)
                     for t in trials),
        best_trial_number=None if best is None else best.number,
        best_value=None if best is None else best.value,
        best_params={} if best is None else dict(best.params),
        best_config_path=best_path, report=report,
    )


def write_best_config(spec: SweepSpec, best) -> Path:
    """The best trial's composed train config, recomposed from its overrides (atomic write)."""
    cfg = compose_train(spec, list(best.user_attrs.get(OVERRIDES_ATTR, [])))
    folder = Path(spec.output_dir) / spec.study_name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "best_config.yaml"
    header = (f"# best trial {best.number} of study {spec.study_name}: "
              f"{spec.metric} = {best.value:.6g}\n# params: {dict(best.params)}\n")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(header + OmegaConf.to_yaml(cfg))
    os.replace(tmp, path)
    return path
