"""Simulate a dataset: `python src/simulate.py dataset=bridge out=data/bridge seed=0 n_jobs=2`.

Thin entry point: composes `conf/simulate.yaml` with the command-line overrides and calls
`defonet.data.simulate.simulate_from_config`.
"""

from __future__ import annotations

import logging
import sys


def main(argv: list[str] | None = None) -> int:
    from defonet.config import compose
    from defonet.data.simulate import simulate_from_config

    cfg = compose("simulate", sys.argv[1:] if argv is None else argv)
    path = simulate_from_config(cfg)
    print(f"dataset written: {path}")
    return 0


if __name__ == "__main__":
    from defonet.errors import run_guarded

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("skfem").setLevel(logging.WARNING)  # per-assembly chatter
    raise SystemExit(run_guarded(main, program="simulate"))
