"""Score an experiment's generator (and its autoencoder baseline) on the test split against
the FEM; writes <evaluate.out_dir> (metrics.json, plots/, summary.md; by hand: the run's own
folder, outputs/<experiment>/<date>/<time>).

    python src/evaluate.py +experiment=bridge
    python src/evaluate.py +experiment=bridge paths.model_dir=outputs/bridge/2026-12-21/10-00-00
    python src/evaluate.py +experiment=foam evaluate.split=val
    python src/evaluate.py -m +experiment=bridge seed=0,1,2 paths.model_dir=multirun/bridge/2026-12-21/10-00-00

Composes conf/evaluate.yaml (the training tree plus an `evaluate` block), so the data path and
the grid are the ones the experiment was trained with. It scores the pipeline's model
(models/<experiment>) unless `paths.model_dir` names another; under `-m`, a `train.py -m`
sweep folder there gives each job the model its overrides trained.
"""

from __future__ import annotations

from defonet.entry import EntryPoint

ENTRY = EntryPoint("evaluate", __doc__, output_keys=("evaluate.out_dir",),
                   job_input_keys=("paths.model_dir",), appendable_groups=("experiment",))


def evaluate_one(cfg) -> dict:
    from defonet.evaluation import evaluate_experiment

    metrics = evaluate_experiment(cfg)
    print(headline(metrics))
    print(f"{metrics['experiment']}: report in {cfg.evaluate.out_dir} "
          f"(model {metrics['checkpoint']})")
    return metrics


def headline(metrics: dict) -> str:
    """One line: IoU and max-deflection error of the model beside the no-deformation baseline
    (imported data has no FEM deflection, so only the IoUs)."""
    gan = metrics["methods"]["gan"]
    still = metrics["methods"]["no_deformation"]
    parts = [f"IoU {gan.get('iou_mean'):.3f} (no deformation {still.get('iou_mean'):.3f})"]
    if gan.get("deflection_error_vox_mean") is not None:
        parts.append(f"max-deflection error {gan['deflection_error_vox_mean']:.2f} vox "
                     f"(no deformation {still.get('deflection_error_vox_mean'):.2f})")
    return (f"{metrics['experiment']}: {metrics['n_samples']} {metrics['split']} samples, "
            f"{', '.join(parts)}; MLflow {metrics['mlflow']}")


main = ENTRY.main(evaluate_one)

if __name__ == "__main__":
    ENTRY.run(main)
