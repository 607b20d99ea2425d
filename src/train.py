"""Train the IcGAN: `python src/train.py +experiment=bridge [hydra overrides ...]`.

Thin on purpose: compose the config (one-line errors), call `defonet.training.train`.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> float:
    from defonet.config import compose
    from defonet.training import monitor_of, train

    cfg = compose("train", sys.argv[1:] if argv is None else argv)
    result = train(cfg)
    print(f"{cfg.experiment_name}: {monitor_of(cfg)[0]}={result.monitor_value:.4f} "
          f"checkpoint={result.checkpoint_path} mlflow_run={result.run_id or '-'}")
    return result.monitor_value


if __name__ == "__main__":
    from defonet.errors import run_guarded

    run_guarded(main, program="train")
