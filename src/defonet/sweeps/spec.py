"""What a sweep is: a search space and study settings read from plain YAML (`conf/sweep/*.yaml`).

A user edits the YAML, never the code: every parameter names the Hydra override it sets
(`loss.alpha`, `optim.lr`, a config group such as `condition`), its kind and its range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from defonet.config import spec_from_mapping
from defonet.errors import ConfigError

PARAM_KINDS = ("float", "int", "categorical")
SAMPLERS = ("tpe", "grid", "random")
PRUNERS = ("median", "none")

#: `choices: critic_layers` expands to every layer the composed critic accepts the condition at.
CRITIC_LAYERS = "critic_layers"


RESUME_MODES = ("check", "force", "restart")

#: `report.group_by: chain` groups a chained sweep's trainings by their link (`sweep.chain`).
CHAIN_GROUP = "chain"


@dataclass(frozen=True)
class ParamSpec:
    """One searched value. `name` is the Optuna parameter and, unless `override` says otherwise,
    the Hydra override key it sets."""

    name: str
    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple | str | None = None
    override: str | None = None

    def __post_init__(self) -> None:
        where = f"sweep.params.{self.name}"
        if self.kind not in PARAM_KINDS:
            raise ConfigError(f"{where}.type={self.kind!r} is not one of {list(PARAM_KINDS)}")
        if self.kind == "categorical":
            if self.choices is None or (not isinstance(self.choices, str) and not self.choices):
                raise ConfigError(f"{where}: a categorical parameter needs a non-empty `choices`")
            if isinstance(self.choices, str) and self.choices != CRITIC_LAYERS:
                raise ConfigError(
                    f"{where}.choices={self.choices!r}: give a list or {CRITIC_LAYERS!r}"
                )
            return
        if self.low is None or self.high is None:
            raise ConfigError(f"{where}: a {self.kind} parameter needs `low` and `high`")
        if not self.low < self.high:
            raise ConfigError(f"{where}: low={self.low} must be below high={self.high}")
        if self.log and self.low <= 0:
            raise ConfigError(f"{where}: a log-scaled range needs low > 0, got {self.low}")

    @property
    def override_key(self) -> str:
        return self.override or self.name

    def suggest(self, trial, choices: Sequence | None = None):
        """Ask the trial for a value (`choices` replaces a symbolic `choices` once resolved)."""
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log, step=self.step)
        if self.kind == "int":
            step = int(self.step) if self.step else 1
            return trial.suggest_int(self.name, int(self.low), int(self.high), step=step, log=self.log)
        return trial.suggest_categorical(self.name, list(choices if choices is not None else self.choices))

    def override_for(self, value) -> str:
        return f"{self.override_key}={_override_value(value)}"


def _override_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if value is None:
        return "null"
    return str(value)


@dataclass(frozen=True)
class PrunerSpec:
    kind: str
    n_startup_trials: int
    n_warmup_steps: int

    def __post_init__(self) -> None:
        if self.kind not in PRUNERS:
            raise ConfigError(f"sweep.pruner.kind={self.kind!r} is not one of {list(PRUNERS)}")


@dataclass(frozen=True)
class ReportSpec:
    """An aggregate over seeds: metrics grouped by the value of one parameter (the ablation)."""

    group_by: str
    name: str
    dir: str
    metrics: tuple[str, ...]
    #: also compare each group's seeds' own margins with their ensemble's (evaluation.ensemble)
    margins: bool
    #: a markdown file appended to the report (an earlier run's table, kept beside the new)
    history: str | None

    def __post_init__(self) -> None:
        if self.history is not None and not Path(self.history).is_file():
            raise ConfigError(f"sweep.report.history={self.history}: no such file")


@dataclass(frozen=True)
class SweepSpec:
    """Every setting of one sweep; `conf/sweep/base.yaml` is the one home of their defaults
    (`sweep_spec_from_config` requires every key)."""

    name: str
    study_name: str
    storage: str
    experiment: str | None
    train_config: str
    train_conf_dir: str | None
    train_overrides: tuple[str, ...]
    params: tuple[ParamSpec, ...]
    sampler: str
    seed: int
    n_trials: int | None
    timeout_s: float | None
    direction: str
    metric: str
    pruner: PrunerSpec
    output_dir: str
    #: a finished (complete or pruned) trial keeps its Lightning checkpoints
    keep_checkpoints: bool
    #: every trial registers its generator in the experiment's MLflow registered model
    register_models: bool
    test_metrics: bool
    report: ReportSpec | None
    tracking_uri: str | None
    mlflow_experiment: str | None
    heartbeat_interval_s: int
    grace_period_s: int
    max_retry: int
    train_fn: str
    evaluate_fn: str
    #: check = refuse to join a study started with another search space or trial config;
    #: force = join it anyway
    resume: str
    #: ((link, overrides), ...): each trial trains every link in order, each after the first
    #: starting from the previous link's generator (`init_from`); empty = one training a trial
    chain: tuple[tuple[str, tuple[str, ...]], ...]

    def __post_init__(self) -> None:
        if not self.study_name or not str(self.study_name).strip():
            raise ConfigError("sweep.study_name must be a non-empty string")
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"sweep.sampler={self.sampler!r} is not one of {list(SAMPLERS)}")
        if self.resume not in RESUME_MODES:
            raise ConfigError(f"sweep.resume={self.resume!r} is not one of {list(RESUME_MODES)}")
        if self.direction not in ("minimize", "maximize"):
            raise ConfigError(f"sweep.direction={self.direction!r} must be minimize or maximize")
        if self.n_trials is not None and int(self.n_trials) < 1:
            raise ConfigError(f"sweep.n_trials must be >= 1 or null, got {self.n_trials}")
        if self.timeout_s is not None and not float(self.timeout_s) > 0:
            raise ConfigError(f"sweep.timeout_s must be positive or null, got {self.timeout_s}")
        if self.n_trials is None and self.timeout_s is None and self.sampler != "grid":
            raise ConfigError("sweep: set n_trials or timeout_s (an open-ended sweep never stops)")
        names = [p.name for p in self.params]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ConfigError(f"sweep.params: parameter {duplicates[0]!r} appears twice")
        if self.sampler == "grid" and any(p.kind != "categorical" for p in self.params):
            bad = next(p.name for p in self.params if p.kind != "categorical")
            raise ConfigError(f"sweep.params.{bad}: the grid sampler needs categorical `choices`")
        if self.chain and self.pruner.kind != "none":
            raise ConfigError("sweep.chain: a chained trial trains several models, one pruning "
                              "curve cannot judge them; set sweep.pruner.kind=none")
        groups = names + ([CHAIN_GROUP] if self.chain else [])
        if self.report is not None and self.report.group_by not in groups:
            raise ConfigError(
                f"sweep.report.group_by={self.report.group_by!r} is not a swept parameter {groups}"
            )
        if ":" not in self.train_fn:
            raise ConfigError(f"sweep.train_fn={self.train_fn!r} must look like 'module:function'")

    def param(self, name: str) -> ParamSpec:
        return next(p for p in self.params if p.name == name)

    def trial_dir(self, number: int) -> Path:
        """The folder trial `number` trains into (its `paths.model_dir`)."""
        return Path(self.output_dir) / self.study_name / f"trial_{number:04d}"

    def model_dir(self, number: int, link: str | None = None) -> Path:
        """Where one training of trial `number` writes: the trial's folder, or for a chain
        link a folder of that name inside it."""
        return self.trial_dir(number) if link is None else self.trial_dir(number) / link

    def grid_size(self, choices: Mapping[str, Sequence]) -> int:
        return math.prod(len(choices[p.name]) for p in self.params)


def _params_from(raw) -> tuple[ParamSpec, ...]:
    """`params` is a mapping name → {type, low, high, log, step, choices, override}."""
    if raw is None:
        return ()
    if not isinstance(raw, Mapping):
        raise ConfigError("sweep.params must be a mapping of parameter name to its range")
    params = []
    for name, body in raw.items():
        if not isinstance(body, Mapping):
            raise ConfigError(f"sweep.params.{name} must be a mapping with at least `type`")
        unknown = set(body) - {"type", "low", "high", "log", "step", "choices", "override"}
        if unknown:
            raise ConfigError(f"sweep.params.{name}: unknown key {sorted(unknown)[0]!r}")
        choices = body.get("choices")
        if choices is not None and not isinstance(choices, str):
            choices = tuple(choices)
        params.append(ParamSpec(
            name=str(name), kind=str(body.get("type", "categorical" if choices else "float")),
            low=body.get("low"), high=body.get("high"), log=bool(body.get("log", False)),
            step=body.get("step"), choices=choices, override=body.get("override"),
        ))
    return tuple(params)


def _chain_from(raw) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """`chain` is a mapping link name → list of train overrides, trained in its order."""
    if raw is None or raw == {}:
        return ()
    if not isinstance(raw, Mapping):
        raise ConfigError("sweep.chain must be a mapping of link name to a list of train overrides")
    links = []
    for name, overrides in raw.items():
        if not str(name).strip() or "/" in str(name) or ":" in str(name):
            raise ConfigError(f"sweep.chain: link name {name!r} must be a plain folder name")
        if isinstance(overrides, str) or not isinstance(overrides, Sequence) or not all(
                isinstance(o, str) for o in overrides):
            raise ConfigError(f"sweep.chain.{name} must be a list of train overrides (strings)")
        links.append((str(name), tuple(overrides)))
    return tuple(links)


def sweep_spec_from_config(cfg: DictConfig | Mapping) -> SweepSpec:
    """Build a `SweepSpec` from the `sweep` node of `conf/sweep.yaml`; a missing, unknown or
    mistyped key, or a bad value, is one ConfigError naming it."""
    raw = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    if not isinstance(raw.get("pruner"), Mapping):
        raise ConfigError("sweep.pruner must be a mapping with kind, n_startup_trials, n_warmup_steps")
    pruner = spec_from_mapping(PrunerSpec, raw["pruner"], "sweep.pruner")
    report = raw.get("report")
    if report is not None and not isinstance(report, Mapping):
        raise ConfigError("sweep.report must be null or a mapping with group_by, name, dir, "
                          "metrics, margins")
    report = None if report is None else spec_from_mapping(ReportSpec, report, "sweep.report")
    values = {k: v for k, v in raw.items() if k not in ("params", "pruner", "report", "chain")}
    if values.get("train_conf_dir") is not None:
        values["train_conf_dir"] = str(Path(values["train_conf_dir"]))
    return spec_from_mapping(SweepSpec, values, "sweep", params=_params_from(raw.get("params")),
                             pruner=pruner, report=report, chain=_chain_from(raw.get("chain")))
