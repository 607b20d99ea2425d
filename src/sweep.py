"""Run an Optuna study over the train config: `python src/sweep.py sweep=NAME [overrides]`.

Composes conf/sweep.yaml (search spaces in conf/sweep/) and runs one worker of the study; rerun
the same command to resume it, or start more workers (worker=1, ...) on the same storage.
"""

from __future__ import annotations

from defonet.entry import EntryPoint

ENTRY = EntryPoint(
    program="sweep", config_name="sweep",
    summary="Run one worker of an Optuna study over the train config (search spaces in "
            "conf/sweep/); rerun to resume, start more workers with worker=1, 2, ...",
    examples=("python src/sweep.py sweep=hparams sweep.n_trials=40",
              "python src/sweep.py sweep=condition_layer_ablation",
              "python src/sweep.py sweep=tiny sweep.storage=sqlite:///optuna.db worker=1"))


def sweep_one(cfg) -> object:
    from defonet.sweeps import run_sweep, sweep_spec_from_config

    spec = sweep_spec_from_config(cfg.sweep)
    result = run_sweep(spec, worker=int(cfg.worker))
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
    return result


def main(argv: list[str] | None = None) -> int:
    from defonet.entry import run_entry

    run_entry(ENTRY, argv, sweep_one)
    return 0


if __name__ == "__main__":
    from defonet.errors import run_guarded

    raise SystemExit(run_guarded(main, program="sweep"))
