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
    gan = metrics["methods"]["gan"]
    still = metrics["methods"]["no_deformation"]
    print(f"{metrics['experiment']}: {metrics['n_samples']} test samples, "
          f"IoU {gan.get('iou_mean')}, max-deflection error {gan.get('deflection_error_vox_mean')} "
          f"vox (no-deformation baseline {still.get('deflection_error_vox_mean')}); "
          f"MLflow {metrics['mlflow']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_guarded(main, program="evaluate"))
