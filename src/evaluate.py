"""Evaluate one experiment on its test split: `python src/evaluate.py +experiment=bridge`.

Composes conf/evaluate.yaml (the training tree plus an `evaluate` block) with the given Hydra
overrides and writes reports/eval/<experiment>/ (metrics.json, plots/, summary.md).
"""

from __future__ import annotations

import sys

from defonet.config import compose
from defonet.errors import run_guarded

USAGE = "usage: python src/evaluate.py +experiment=NAME [hydra overrides ...]"


def main(argv: list[str] | None = None) -> int:
    overrides = sys.argv[1:] if argv is None else list(argv)
    if {"-h", "--help"} & set(overrides):
        print(USAGE)
        return 0
    from defonet.evaluation import evaluate_experiment

    metrics = evaluate_experiment(compose("evaluate", overrides))
    print(headline(metrics))
    return 0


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


if __name__ == "__main__":
    raise SystemExit(run_guarded(main, program="evaluate"))
