"""Train the IcGAN: `python src/train.py +experiment=bridge [hydra overrides ...]`.

Thin on purpose: Hydra's standard flags and composition (`defonet.entry`: one-line errors,
`--help`, `--cfg job`, `-m seed=0,1,2`), then `defonet.training.train` per run.
"""

from __future__ import annotations

from defonet.entry import EntryPoint

ENTRY = EntryPoint(
    program="train", config_name="train",
    summary="Train the IcGAN (or, with loss=autoencoder, the autoencoder alone) on a dataset; "
            "writes <paths.model_dir>/generator.pt and logs the run to MLflow.",
    examples=("python src/train.py +experiment=bridge",
              "python src/train.py +experiment=foam profile=gpu",
              "python src/train.py +experiment=bridge --cfg job -p model",
              "python src/train.py -m +experiment=bridge seed=0,1,2"),
    output_keys=("paths.model_dir",), appendable_groups=("experiment",))


def train_one(cfg) -> float:
    from defonet.training import monitor_of, train

    result = train(cfg)
    print(f"{cfg.experiment_name}: {monitor_of(cfg)[0]}={result.monitor_value:.4f} "
          f"checkpoint={result.checkpoint_path} mlflow_run={result.run_id or '-'}")
    return result.monitor_value


def main(argv: list[str] | None = None) -> int:
    from defonet.entry import run_entry

    run_entry(ENTRY, argv, train_one)
    return 0


if __name__ == "__main__":
    from defonet.errors import run_guarded

    raise SystemExit(run_guarded(main, program="train"))
