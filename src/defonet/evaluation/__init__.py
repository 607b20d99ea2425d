"""defonet.evaluation: metrics, baselines, the paper's scenario tables, plots and reports.

Entry points: `evaluate_experiment(cfg)` (one experiment's test split → reports/eval/<name>/)
and `write_summary()` (every experiment → reports/summary.md; optionally reports/results.json
and the README's results table).
"""

from __future__ import annotations


def evaluate_experiment(cfg) -> dict:
    from defonet.evaluation.report import evaluate_experiment as run

    return run(cfg)


def write_summary(eval_root="reports/eval", out_path="reports/summary.md", profile=None,
                  results_path=None, readme=None):
    from defonet.evaluation.report import write_summary as run

    return run(eval_root, out_path, profile, results_path, readme)


__all__ = ["evaluate_experiment", "write_summary"]
