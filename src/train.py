"""Train the IcGAN (or, with loss=autoencoder, the autoencoder alone) on a dataset; writes
<paths.model_dir>/generator.pt (by hand: the run's own folder, outputs/<experiment>/<date>/<time>),
logs the run to MLflow and registers the model.

    python src/train.py +experiment=bridge
    python src/train.py +experiment=foam profile=gpu
    python src/train.py +experiment=bridge paths.model_dir=outputs/bridge/2026-12-21/10-00-00 ckpt_path=last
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
    print(next_steps(cfg, result.checkpoint_path))
    return result.monitor_value


def next_steps(cfg, checkpoint) -> str:
    """How to use the model just trained: predict with it, score it, resume it."""
    model_dir = checkpoint.parent
    return "\n".join([
        f"{cfg.experiment_name}: predict with it: defonet predict --checkpoint {checkpoint} "
        "--depth DEPTH --camera CAMERA --material MATERIAL --payload-kg KG (see --help)",
        f"{cfg.experiment_name}: score it: python src/evaluate.py +experiment={cfg.scenario} "
        f"experiment_name={cfg.experiment_name} paths.model_dir={model_dir}",
        f"{cfg.experiment_name}: resume it: the same command with paths.model_dir={model_dir} "
        "ckpt_path=last"])


main = ENTRY.main(train_one)

if __name__ == "__main__":
    ENTRY.run(main)
