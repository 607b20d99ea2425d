"""Run an Optuna study over the train config: `python src/sweep.py sweep=NAME [overrides]`.

Composes conf/sweep.yaml (search spaces in conf/sweep/) and runs one worker of the study; rerun
the same command to resume it, or start more workers (worker=1, ...) on the same storage.
"""

from __future__ import annotations

import sys

from defonet.errors import run_guarded

USAGE = ("usage: python src/sweep.py sweep=NAME [sweep.n_trials=N] [sweep.storage=URL] "
         "[worker=K] [hydra overrides ...]  (NAME: hparams, condition_layer_ablation, tiny)")


def main(argv: list[str] | None = None) -> int:
    overrides = sys.argv[1:] if argv is None else list(argv)
    if {"-h", "--help"} & set(overrides):
        print(USAGE)
        return 0
    from defonet.sweeps import run_sweep, sweep_from_overrides

    spec, worker = sweep_from_overrides(overrides)
    result = run_sweep(spec, worker=worker)
    best = ("no complete trial" if result.best_trial_number is None else
            f"best trial {result.best_trial_number}: {spec.metric} = {result.best_value:.4g} "
            f"{result.best_params}")
    print(f"study {result.study_name}: {result.n_complete} complete, {result.n_pruned} pruned, "
          f"{result.n_failed} failed ({len(result.ran_here)} run by this worker); {best}; "
          f"MLflow parent run {result.parent_run_id}")
    if result.best_config_path is not None:
        print(f"best config: {result.best_config_path}")
    if result.report is not None:
        print(f"ablation: {result.report['paths']['md']} (winner {spec.report.group_by} = "
              f"{result.report['winner']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded(main, program="sweep"))
