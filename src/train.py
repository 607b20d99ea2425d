"""Train the IcGAN (or, with loss=autoencoder, the autoencoder alone) on a dataset; writes
<paths.model_dir>/generator.pt, logs the run to MLflow and registers the model.

    python src/train.py +experiment=bridge
    python src/train.py +experiment=foam profile=gpu
    python src/train.py +experiment=bridge --cfg job -p model
    python src/train.py -m +experiment=bridge seed=0,1,2

Thin on purpose: Hydra's standard flags and composition (`defonet.entry`), then
`defonet.training.train` per run.
"""

from __future__ import annotations

from defonet.entry import EntryPoint

ENTRY = EntryPoint("train", __doc__, output_keys=("paths.model_dir",),
                   appendable_groups=("experiment",))


def train_one(cfg) -> float:
    from defonet.training import monitor_of, train

    result = train(cfg)
    print(f"{cfg.experiment_name}: {monitor_of(cfg)[0]}={result.monitor_value:.4f} "
          f"checkpoint={result.checkpoint_path} mlflow_run={result.run_id or '-'}")
    return result.monitor_value


main = ENTRY.main(train_one)

if __name__ == "__main__":
    ENTRY.run(main)
