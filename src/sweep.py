"""Run one worker of an Optuna study over the train config (search spaces in conf/sweep/);
rerun the same command to resume it, or start more workers (worker=1, 2, ...) on one storage.

    python src/sweep.py sweep=hparams sweep.n_trials=40
    python src/sweep.py sweep=condition_layer_ablation
    python src/sweep.py sweep=tiny sweep.storage=sqlite:///optuna.db worker=1
"""

from __future__ import annotations

from defonet.entry import EntryPoint

ENTRY = EntryPoint("sweep", __doc__)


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


main = ENTRY.main(sweep_one)

if __name__ == "__main__":
    ENTRY.run(main)
