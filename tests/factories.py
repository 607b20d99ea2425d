"""Tiny synthetic data for tests that train: a plank on a 16³ grid whose sag depends on the
condition (material, force, load position), so a network can learn it in a few epochs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from defonet.data.dataset import ConditionField, Sample, write_dataset
from defonet.geometry.grid import GridSpec

R = 16
PITCH_M = 0.02
TRUNCATION = 3.0
FIELDS = [ConditionField("material", "categorical", categories=("plywood", "aluminium")),
          ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
SPAN = (2, 14)  # plank along x, voxels
WIDTH = (4, 12)  # across y
TOP_VOX, THICKNESS_VOX = 8.0, 1.5
STIFFNESS = {"plywood": 2.0, "aluminium": 0.5}  # voxels of sag per 100 N


def sag_profile_vox(material: str, force_n: float, position_frac: float) -> np.ndarray:
    """A smooth sag along x, zero at the supports, peaking near the load position."""
    x = np.arange(R) + 0.5
    u = np.clip((x - SPAN[0]) / (SPAN[1] - SPAN[0]), 0, 1)
    warped = u ** (np.log(0.5) / np.log(position_frac))  # peak moves to the load
    return STIFFNESS[material] * force_n / 100.0 * np.sin(np.pi * warped)


def slab_grids(sag_vox: np.ndarray):
    """Fraction, conservative binary and TSDF (voxel units) of a plank with top TOP − sag(x)."""
    z = np.arange(R)
    zc = z + 0.5
    fraction = np.zeros((R, R, R), np.float32)
    tsdf = np.full((R, R, R), TRUNCATION, np.float32)
    for ix in range(*SPAN):
        top = TOP_VOX - sag_vox[ix]
        bottom = top - THICKNESS_VOX
        column = np.clip(np.minimum(z + 1, top) - np.maximum(z, bottom), 0, 1)
        distance = np.where(zc > top, zc - top, np.where(zc < bottom, bottom - zc,
                                                         -np.minimum(zc - bottom, top - zc)))
        fraction[ix, WIDTH[0]:WIDTH[1], :] = column
        tsdf[ix, WIDTH[0]:WIDTH[1], :] = np.clip(distance, -TRUNCATION, TRUNCATION)
    return fraction, fraction > 0, tsdf


def top_view(binary: np.ndarray) -> np.ndarray:
    """What a camera above sees: the topmost occupied voxel of each column."""
    view = np.zeros_like(binary)
    filled = binary.any(axis=2)
    top = R - 1 - np.argmax(binary[:, :, ::-1], axis=2)
    ix, iy = np.nonzero(filled)
    view[ix, iy, top[ix, iy]] = True
    return view


def make_dataset(path, n_train=24, n_val=8, seed=0, resolution=R, n_test=0):
    """Samples s000.. in order: n_train train, n_val val, then n_test test. The meta's
    `max_deflection_m` is the sag profile's peak, the "FEM" truth a calibration reads."""
    rng = np.random.default_rng(seed)
    und_fraction, und_binary, und_tsdf = slab_grids(np.zeros(R))
    samples = []
    for i in range(n_train + n_val + n_test):
        material = ("plywood", "aluminium")[i % 2]
        force_n = float(rng.choice([40.0, 80.0, 120.0]))
        position = float(rng.choice([0.3, 0.5, 0.7]))
        sag_vox = sag_profile_vox(material, force_n, position)
        fraction, binary, tsdf = slab_grids(sag_vox)
        split = "train" if i < n_train else "val" if i < n_train + n_val else "test"
        samples.append(Sample(
            name=f"s{i:03d}", split=split,
            input_occupancy=top_view(und_binary), target_fraction=fraction, target_binary=binary,
            undeformed_fraction=und_fraction, undeformed_binary=und_binary,
            condition={"material": material, "force_n": force_n,
                       "load_position_m": position * (SPAN[1] - SPAN[0]) * PITCH_M},
            target_tsdf=tsdf, undeformed_tsdf=und_tsdf,
            meta={"scene": "synthetic", "max_deflection_m": float(sag_vox.max() * PITCH_M)},
        ))
    grid = GridSpec(resolution, (0.0, 0.0, 0.0), PITCH_M)
    return write_dataset(path, samples, grid, FIELDS, samples_per_shard=16)



def tiny_train_overrides(dataset_path, work: Path, *extra: str) -> list[str]:
    """A bridge-experiment training on the tiny dataset: 16³, two levels, 2 epochs, one thread,
    every store under `work`."""
    return [
        "+experiment=bridge",
        f"data.path={dataset_path}",
        f"paths.model_dir={work / 'model'}",
        f"logger.tracking_uri=sqlite:///{work / 'mlflow.db'}",
        f"logger.artifact_location={work / 'mlartifacts'}",
        "model.resolution=16",
        "model.generator.channels=[8,16]",
        "model.generator.latent_dim=32",
        "model.critic.channels=[8,16]",
        "trainer.max_epochs=2",
        # one thread: on a shared 2-core machine two OpenMP threads per process thrash (7x slower)
        "trainer.threads=1",
        "data.batch_size=4",
        "optim.lr_initial=2e-3",
        "optim.lr=2e-3",
        "image_every_n_epochs=1",
        *extra,
    ]


def generator_spec(**fields):
    """A small generator spec: strided, TSDF head, no decoder extras unless `fields` say so."""
    from defonet.models.generator import GeneratorSpec

    base = dict(resolution=16, channels=(4, 8), latent_dim=8, condition_dim=0,
                downsampling="strided", tsdf_head=True, truncation_voxels=3.0,
                negative_slope=0.2, decoder_condition=False, decoder_coordinates=False,
                head_kernel=4)
    return GeneratorSpec(**{**base, **fields})


def critic_spec(**fields):
    """A small critic spec (condition beside the paper's second layer unless `fields` say so)."""
    from defonet.models.critic import CriticSpec

    base = dict(resolution=16, in_channels=2, channels=(4, 8), condition_dim=0,
                condition_layer=1, negative_slope=0.2, input_pool=1)
    return CriticSpec(**{**base, **fields})


def tiny_model_cfg(resolution: int = 16, channels=(4, 8), tsdf_head: bool = True,
                   name: str = "tiny") -> dict:
    """A complete `model` config node for a tiny network (every key the specs require)."""
    spec = generator_spec(resolution=resolution, channels=tuple(channels), tsdf_head=tsdf_head)
    generator = {k: v for k, v in vars(spec).items() if k not in ("resolution", "condition_dim")}
    return {"name": name, "resolution": resolution,
            "generator": {**generator, "channels": list(channels)},
            "critic": {"channels": [4, 8], "condition_layer": 1, "negative_slope": 0.2,
                       "input_pool": 1}}


def untrained_checkpoint(path: Path, dataset, seed: int = 0) -> Path:
    """An untrained tiny TSDF generator for `dataset` (opened), saved like a training's export
    (its dataset hash, trained on "train"), with weights from `seed`."""
    import torch

    from defonet.data.conditions import build_encoder
    from defonet.models.checkpoint import save_generator
    from defonet.models.generator import build_generator

    encoder = build_encoder("continuous", FIELDS, dataset.condition_matrix())
    model_cfg = tiny_model_cfg(dataset.grid.resolution)
    torch.manual_seed(seed)
    return save_generator(path, build_generator(model_cfg, encoder.dim), model_cfg=model_cfg,
                          encoder=encoder, grid=dataset.grid, output_kind="tsdf",
                          condition_fields=FIELDS,
                          extra={"dataset_hash": dataset.hash, "train_split": "train"})


def comsol_options(**fields):
    """conf/source/comsol.yaml's options with `fields` changed."""
    from dataclasses import replace

    from defonet.data.importers.comsol import ComsolOptions

    return replace(ComsolOptions.defaults(), **fields)


def physnet_options(**fields):
    """conf/source/tfrecord.yaml's options with `fields` changed."""
    from dataclasses import replace

    from defonet.data.importers.physnet import PhysNetOptions

    return replace(PhysNetOptions.defaults(), **fields)


def process_train_overrides(dataset: Path, work: Path, *extra: str) -> list[str]:
    """A bridge-experiment training on the tiny dataset for a separate process (killed,
    resumed, run twice, or in DDP): one thread, no images, the caller sets the epochs."""
    return ["+experiment=bridge", f"data.path={dataset}", f"paths.model_dir={work / 'model'}",
            f"logger.tracking_uri=sqlite:///{work / 'mlflow.db'}",
            f"logger.artifact_location={work / 'mlartifacts'}",
            "model.resolution=16", "model.generator.channels=[8,16]",
            "model.generator.latent_dim=32", "model.critic.channels=[8,16]",
            "trainer.threads=1", "image_every_n_epochs=0", *extra]


def subprocess_env() -> dict[str, str]:
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore",
                GIT_PYTHON_REFRESH="quiet", DEFONET_ACCELERATOR="cpu")


def folder_bytes(root: Path) -> dict[str, bytes]:
    """Every file directly in `root` by name: what byte-identity checks of a dataset compare."""
    return {p.name: p.read_bytes() for p in sorted(Path(root).iterdir())}
