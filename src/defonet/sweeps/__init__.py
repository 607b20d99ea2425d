"""Optuna sweeps over the train config, logged to MLflow (one parent run per study).

`python src/sweep.py sweep=NAME [overrides]` composes `conf/sweep.yaml`, builds a `SweepSpec`
from its `sweep` node and runs one worker of the study (`run_sweep`). Start the same command on
more processes or machines against one RDB storage to share the work.
"""

from defonet.sweeps.runner import SweepResult, compose_train, run_sweep
from defonet.sweeps.spec import ParamSpec, SweepSpec, sweep_spec_from_config

__all__ = [
    "ParamSpec",
    "SweepResult",
    "SweepSpec",
    "compose_train",
    "run_sweep",
    "sweep_from_overrides",
    "sweep_spec_from_config",
]


def sweep_from_overrides(overrides: list[str]) -> tuple[SweepSpec, int]:
    """(spec, worker index) from `conf/sweep.yaml` composed with command-line overrides."""
    from defonet.config import compose

    cfg = compose("sweep", overrides)
    return sweep_spec_from_config(cfg.sweep), int(cfg.worker)
