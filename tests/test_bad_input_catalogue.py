"""The bad-input catalogue: every entry point, fed something a user can get wrong, answers with
ONE line naming the culprit, a non-zero exit, no traceback, and writes nothing.

Each case runs the real entry script (`src/*.py`, the `defonet` command) as a subprocess in its
own empty working directory, with MLflow pointed at a sqlite file inside that directory, so any
stray output (an `mlflow.db`, `outputs/`, `lightning_logs/`, a half-written dataset) is caught.
The shared fixtures (datasets, checkpoints, depth images) live in another folder whose contents
are fingerprinted before and after: an entry point must not touch its inputs either.

`docs/bad_inputs.md` is generated from these cases. The test fails when the file is stale;
regenerate it with

    DEFONET_UPDATE_CATALOGUE=1 .venv/bin/python -m pytest tests/test_bad_input_catalogue.py
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from factories import tiny_model_cfg

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad_inputs.md"
UPDATE_ENV = "DEFONET_UPDATE_CATALOGUE"
PYTHON = sys.executable
DEFONET_BIN = Path(PYTHON).parent / "defonet"
#: Subprocesses in flight at once: each is mostly one core of import work (torch, lightning).
PARALLEL = 2
CASE_TIMEOUT_S = 240

PROGRAMS = {
    "simulate": [PYTHON, str(ROOT / "src" / "simulate.py")],
    "train": [PYTHON, str(ROOT / "src" / "train.py")],
    "evaluate": [PYTHON, str(ROOT / "src" / "evaluate.py")],
    "sweep": [PYTHON, str(ROOT / "src" / "sweep.py")],
    "import_dataset": [PYTHON, str(ROOT / "src" / "import_dataset.py")],
    "defonet": ([str(DEFONET_BIN)] if DEFONET_BIN.is_file()
                else [PYTHON, "-m", "defonet.cli"]),
}
#: How a command is shown in the doc.
SHOWN = {"simulate": "python src/simulate.py", "train": "python src/train.py",
         "evaluate": "python src/evaluate.py", "sweep": "python src/sweep.py",
         "import_dataset": "python src/import_dataset.py", "defonet": "defonet"}


@dataclass(frozen=True)
class Case:
    """One bad input. `args` may hold `{fx}` (the fixtures folder) and `{cwd}` placeholders;
    `culprit` is a regular expression the last stderr line must match (case-insensitive)."""

    name: str
    group: str
    program: str
    args: tuple[str, ...]
    culprit: str


# Small-model overrides so that a train case that got past validation would still be quick.
TINY_TRAIN = ("model.resolution=16", "model.generator.channels=[8,16]",
              "model.generator.latent_dim=16", "model.critic.channels=[8,16]",
              "trainer.max_epochs=1", "logger=none")
TRAIN_OK = ("+experiment=bridge", "data.path={fx}/ds16", "paths.model_dir={cwd}/model",
            *TINY_TRAIN)
EVAL_OK = ("+experiment=bridge", "data.path={fx}/ds16", "paths.model_dir={fx}/model16",
           "evaluate.out_dir={cwd}/eval", "evaluate.autoencoder_checkpoint=null")
CALIBRATE_OK = ("calibrate", "--checkpoint", "{fx}/model16/generator.pt", "--dataset", "{fx}/ds16",
                "--split", "val", "--alpha", "0.1", "--score", "relative",
                "--scale-floor-voxels", "1", "--out", "{cwd}/calibrated.pt")
COMPARE_OK = ("compare-margins", "--checkpoint", "{fx}/model16/generator.pt", "--checkpoint",
              "{fx}/model16/generator.pt", "--dataset", "{fx}/ds16", "--out", "{cwd}/margins.md")
PREDICT_OK = ("predict", "--checkpoint", "{fx}/ckpt16.pt", "--depth", "{fx}/depth.npy",
              "--camera", "{fx}/camera.yaml", "--material", "plywood", "--payload-kg", "0",
              "--load-position-m", "0.3")


def override(base: tuple[str, ...], *changes: str) -> tuple[str, ...]:
    """Hydra overrides `base` with some `key=value` replaced (same key) or appended."""
    args = list(base)
    for change in changes:
        key = change.split("=", 1)[0]
        same = [k for k, a in enumerate(args) if a.split("=", 1)[0] == key]
        if same:
            args[same[0]] = change
        else:
            args.append(change)
    return tuple(args)


def predict_with(**changes: str) -> tuple[str, ...]:
    """PREDICT_OK with some `--flag value` pairs replaced or appended."""
    return override_flags(PREDICT_OK, **changes)


def override_flags(base: tuple[str, ...], **changes: str) -> tuple[str, ...]:
    """`base` with some `--flag value` pairs replaced or appended."""
    args = list(base)
    for flag, value in changes.items():
        option = "--" + flag.replace("_", "-")
        if option in args:
            args[args.index(option) + 1] = value
        else:
            args += [option, value]
    return tuple(args)


CASES: list[Case] = [
    # -- configs --------------------------------------------------------------------------
    Case("alpha above 1", "config", "train", override(TRAIN_OK, "loss.alpha=1.5"), r"loss\.alpha"),
    Case("beta below 0", "config", "train", override(TRAIN_OK, "loss.beta=-0.1"), r"loss\.beta"),
    Case("negative gradient-penalty lambda", "config", "train",
         override(TRAIN_OK, "loss.gp_lambda=-1"), r"loss\.gp_lambda"),
    Case("gradient penalty every 0th critic update", "config", "train",
         override(TRAIN_OK, "loss.gp_every=0"), r"loss\.gp_every"),
    Case("alpha not a number", "config", "train", override(TRAIN_OK, "loss.alpha=high"),
         r"loss\.alpha"),
    Case("max_epochs not an integer", "config", "train",
         override(TRAIN_OK, "trainer.max_epochs=ten"),
         r"max_epochs"),
    Case("unknown condition encoding (group)", "config", "train",
         override(TRAIN_OK, "condition=gray"),
         r"condition"),
    Case("unknown condition kind (value)", "config", "train",
         override(TRAIN_OK, "condition.kind=gray"), r"condition\.kind"),
    Case("critic condition layer that does not exist", "config", "train",
         override(TRAIN_OK, "model.critic.condition_layer=9"), r"condition_layer"),
    Case("unknown experiment", "config", "train", ("+experiment=moon", "logger=none"),
         r"experiment"),
    Case("unknown config key", "config", "train", override(TRAIN_OK, "loss.alhpa=0.5"), r"alhpa"),
    Case("batch size zero", "config", "train", override(TRAIN_OK, "data.batch_size=0"),
         r"data\.batch_size"),
    Case("resume without a checkpoint", "config", "train", override(TRAIN_OK, "ckpt_path=last"),
         r"ckpt_path"),
    Case("unknown dataset config (group)", "config", "simulate",
         ("dataset=moon", "out={cwd}/d"), r"dataset"),
    Case("unknown material", "config", "simulate",
         ("dataset=tiny", "dataset.materials=[unobtainium]", "out={cwd}/d"), r"unobtainium"),
    Case("n_jobs zero", "config", "simulate", ("dataset=tiny", "n_jobs=0", "out={cwd}/d"),
         r"n_jobs"),
    Case("negative TSDF truncation", "config", "simulate",
         ("dataset=tiny", "dataset.truncation_voxels=-1", "out={cwd}/d"), r"truncation"),
    Case("unknown sweep (group)", "config", "sweep", ("sweep=moon",), r"sweep"),
    Case("sweep from an unknown experiment", "config", "sweep",
         ("sweep=tiny", "sweep.experiment=moon", "sweep.storage=sqlite:///{cwd}/optuna.db"),
         r"moon"),
    Case("simulate zero samples", "config", "simulate",
         ("dataset=tiny", "n_samples=0", "out={cwd}/d"), r"n_samples"),
    Case("sweep with zero trials", "config", "sweep",
         ("sweep=tiny", "sweep.n_trials=0", "sweep.storage=sqlite:///{cwd}/optuna.db"),
         r"n_trials"),
    Case("unknown sampler", "config", "sweep",
         ("sweep=tiny", "sweep.sampler=magic", "sweep.storage=sqlite:///{cwd}/optuna.db"),
         r"sampler"),
    Case("unknown import source (group)", "config", "import_dataset",
         ("source=moon", "path={fx}/none", "out={cwd}/d"), r"source"),
    Case("evaluation clearance not positive", "config", "evaluate",
         override(EVAL_OK, "evaluate.clearance_m=-0.01"), r"clearance"),
    Case("misspelt loss key", "config", "train",
         override(TRAIN_OK, "++loss.tsdf_band_wieght=3"), r"tsdf_band_wieght"),
    Case("a required loss key removed", "config", "train",
         override(TRAIN_OK, "~loss.tsdf_band_weight"), r"tsdf_band_weight"),
    Case("trainer threads not an integer", "config", "train",
         override(TRAIN_OK, "trainer.threads=many"), r"trainer\.threads"),
    Case("unknown profile (group)", "config", "train", override(TRAIN_OK, "profile=tpu"),
         r"profile"),
    Case("calibration alpha outside (0, 1)", "config", "train",
         override(TRAIN_OK, "calibration.alpha=1.5"), r"calibration\.alpha"),
    Case("calibration on the test split", "config", "train",
         override(TRAIN_OK, "calibration.split=test"), r"calibration\.split='test'"),
    Case("calibration on the training split", "config", "train",
         override(TRAIN_OK, "calibration.split=train"), r"training split"),
    Case("unknown calibration score", "config", "train",
         override(TRAIN_OK, "calibration.score=vibes"), r"calibration\.score"),
    Case("calibration floor not positive", "config", "train",
         override(TRAIN_OK, "calibration.scale_floor_voxels=0"), r"calibration\.scale_floor_voxels"),
    Case("calibration alpha not a number", "config", "train",
         override(TRAIN_OK, "calibration.alpha=most"), r"calibration\.alpha"),
    Case("monitor on a training metric", "config", "train",
         override(TRAIN_OK, "monitor.metric=train/loss_ae"), r"monitor\.metric"),
    Case("unknown monitor mode", "config", "train", override(TRAIN_OK, "monitor.mode=up"),
         r"monitor\.mode"),
    Case("negative image interval", "config", "train",
         override(TRAIN_OK, "image_every_n_epochs=-1"), r"image_every_n_epochs"),
    Case("one hat node per field", "config", "train",
         override(TRAIN_OK, "condition=hat", "condition.bins=1"), r"condition\.bins"),
    Case("seed not an integer", "config", "train", override(TRAIN_OK, "seed=lucky"), r"seed"),
    Case("evaluation batch size zero", "config", "evaluate",
         override(EVAL_OK, "evaluate.batch_size=0"), r"evaluate\.batch_size"),
    Case("multirun over an interval", "config", "train",
         ("-m", *override(TRAIN_OK, "seed=interval(0,1)")), r"interval"),
    Case("unknown command-line flag", "cli", "train", ("--bogus", *TRAIN_OK), r"--bogus"),
    Case("--cfg of an unknown part", "cli", "simulate", ("--cfg", "yaml"), r"--cfg"),
    # -- datasets -------------------------------------------------------------------------
    Case("dataset folder missing", "dataset", "train",
         override(TRAIN_OK, "data.path={fx}/nowhere"), r"nowhere"),
    Case("corrupt shard", "dataset", "train", override(TRAIN_OK, "data.path={fx}/ds16_corrupt"),
         r"shard-00000"),
    Case("missing shard", "dataset", "train", override(TRAIN_OK, "data.path={fx}/ds16_noshard"),
         r"shard-00000"),
    Case("folder without manifest", "dataset", "train", override(TRAIN_OK, "data.path={fx}/depth"),
         r"manifest"),
    Case("shard carrying a pickled object", "dataset", "train",
         override(TRAIN_OK, "data.path={fx}/ds16_pickle"), r"shard-00000"),
    Case("manifest shard path outside the dataset folder", "dataset", "train",
         override(TRAIN_OK, "data.path={fx}/ds16_escape"), r"inside the dataset folder"),
    Case("manifest not UTF-8", "dataset", "train",
         override(TRAIN_OK, "data.path={fx}/ds16_latin1"), r"ds16_latin1.*UTF-8"),
    Case("dataset grid other than the model's", "dataset", "train",
         override(TRAIN_OK, "model.resolution=32"), r"16³.*32³|32³.*16³|resolution"),
    Case("checkpoint grid other than the dataset's", "dataset", "evaluate",
         override(EVAL_OK, "paths.model_dir={fx}/model_othergrid"), r"grid"),
    Case("evaluation dataset missing", "dataset", "evaluate",
         override(EVAL_OK, "data.path={fx}/nowhere"), r"nowhere"),
    Case("output dataset exists (no overwrite)", "dataset", "simulate",
         ("dataset=tiny", "out={fx}/ds16"), r"ds16"),
    Case("import input missing", "dataset", "import_dataset",
         ("source=tfrecord", "path={fx}/nowhere.tfrecord", "out={cwd}/d"), r"nowhere"),
    # -- outputs: a folder the user made is never replaced (docs/bad_inputs.md) -----------
    Case("simulate overwrite=true into a folder that is not a dataset", "dataset", "simulate",
         ("dataset=tiny", "out={fx}/depth", "overwrite=true"), r"depth.*not written by defonet"),
    Case("import overwrite=true into a folder that is not a dataset", "dataset",
         "import_dataset", ("source=tfrecord", "path={fx}/ds16", "out={fx}/depth",
                            "overwrite=true"), r"depth.*not written by defonet"),
    Case("evaluation report into a folder that is not a report", "dataset", "evaluate",
         override(EVAL_OK, "evaluate.out_dir={fx}/depth"), r"evaluate\.out_dir=.*depth"),
    Case("fresh training into a folder holding a trained model", "config", "train",
         override(TRAIN_OK, "paths.model_dir={fx}/model16"), r"model16.*ckpt_path=last"),
    # -- depth input ----------------------------------------------------------------------
    Case("depth of integer dtype", "depth", "defonet", predict_with(depth="{fx}/depth_int.npy"),
         r"depth_int.*dtype|dtype.*depth_int"),
    Case("depth of the wrong size", "depth", "defonet",
         predict_with(depth="{fx}/depth_small.npy"), r"depth_small.*px.*camera"),
    Case("depth all invalid (NaN)", "depth", "defonet",
         predict_with(depth="{fx}/depth_nan.npy"), r"depth|point|valid"),
    Case("depth 3-D array", "depth", "defonet", predict_with(depth="{fx}/depth_3d.npy"),
         r"depth_3d.*2-D|2-D"),
    Case("depth file missing", "depth", "defonet", predict_with(depth="{fx}/nowhere.npy"),
         r"nowhere\.npy"),
    Case("depth of unsupported format", "depth", "defonet",
         predict_with(depth="{fx}/camera.yaml"), r"camera\.yaml|extension"),
    Case("depth .npy that is a PNG image", "depth", "defonet",
         predict_with(depth="{fx}/png_named.npy"), r"png_named\.npy is a PNG image"),
    Case("depth .png that is a JPEG photo", "depth", "defonet",
         predict_with(depth="{fx}/photo.png"), r"photo\.png is a JPEG image"),
    Case("camera file that is a PNG image", "depth", "defonet",
         predict_with(camera="{fx}/image.png"), r"image\.png is a PNG image"),
    Case("camera file with a null key", "depth", "defonet",
         predict_with(camera="{fx}/camera_null_key.yaml"), r"key None is not a name"),
    Case("empty region of interest", "depth", "defonet",
         (*PREDICT_OK, "--roi", "5", "5", "5", "6", "6", "6"), r"roi|point|grid"),
    Case("inverted region of interest", "depth", "defonet",
         (*PREDICT_OK, "--roi", "1", "1", "1", "0", "0", "0"), r"roi"),
    # -- checkpoints ----------------------------------------------------------------------
    Case("checkpoint of another model size", "checkpoint", "defonet",
         predict_with(checkpoint="{fx}/ckpt_othersize.pt"), r"ckpt_othersize"),
    Case("truncated checkpoint", "checkpoint", "defonet",
         predict_with(checkpoint="{fx}/ckpt_truncated.pt"), r"ckpt_truncated"),
    Case("checkpoint that is not a checkpoint", "checkpoint", "defonet",
         predict_with(checkpoint="{fx}/camera.yaml"), r"camera\.yaml"),
    Case("checkpoint carrying a pickled program", "checkpoint", "defonet",
         predict_with(checkpoint="{fx}/ckpt_pickle.pt"), r"ckpt_pickle"),
    Case("model URI against a store that does not exist", "checkpoint", "defonet",
         predict_with(checkpoint="models:/defonet-bridge@best"), r"no MLflow store"),
    Case("checkpoint with a malformed calibration", "checkpoint", "defonet",
         predict_with(checkpoint="{fx}/ckpt_badcal.pt"), r"ckpt_badcal.*calibration"),
    Case("truncated checkpoint for evaluation", "checkpoint", "evaluate",
         override(EVAL_OK, "paths.model_dir={fx}/model_truncated"),
         r"model_truncated"),
    # -- CLI arguments --------------------------------------------------------------------
    Case("predict without --depth", "cli", "defonet",
         ("predict", "--checkpoint", "{fx}/ckpt16.pt", "--camera", "{fx}/camera.yaml",
          "--material", "plywood", "--payload-kg", "0"), r"--depth"),
    Case("negative payload", "cli", "defonet", predict_with(payload_kg="-5"), r"payload"),
    Case("payload not a number", "cli", "defonet", predict_with(payload_kg="heavy"),
         r"payload"),
    Case("material the model was not trained on", "cli", "defonet",
         predict_with(material="steel"), r"steel|material"),
    Case("unknown wheel", "cli", "defonet", predict_with(wheel="tank"), r"wheel"),
    Case("unknown material (physics mode)", "cli", "defonet",
         ("assess-bridge", "--material", "unobtainium", "--length-m", "0.6", "--width-m", "0.3",
          "--thickness-m", "0.006"), r"unobtainium"),
    Case("negative span", "cli", "defonet",
         ("assess-bridge", "--material", "plywood", "--length-m", "-0.6", "--width-m", "0.3",
          "--thickness-m", "0.006"), r"length"),
    Case("load off the span", "cli", "defonet",
         ("assess-bridge", "--material", "plywood", "--length-m", "0.6", "--width-m", "0.3",
          "--thickness-m", "0.006", "--load-position-m", "0.9"), r"load-position|span"),
    Case("route map missing", "cli", "defonet",
         ("route", "--map", "{fx}/nowhere.yaml"), r"nowhere\.yaml"),
    Case("route map that is a NumPy array", "cli", "defonet",
         ("route", "--map", "{fx}/depth.npy"), r"depth\.npy is a NumPy \.npy array"),
    # A finite coordinate so large that dividing it by the cell size overflows (fuzzing found
    # the start one): each is refused against the map's extent, naming the key.
    Case("route map start far outside (huge finite x)", "cli", "defonet",
         ("route", "--map", "{fx}/map_huge_start.yaml"), r"start_m .*x must be in \[0, 5\) m"),
    Case("route map goal far outside (huge finite y)", "cli", "defonet",
         ("route", "--map", "{fx}/map_huge_goal.yaml"), r"goal_m .*y in \[0, 4\) m"),
    Case("route map region box corner far outside", "cli", "defonet",
         ("route", "--map", "{fx}/map_huge_box.yaml"),
         r"'foam_board' box_m .*x0 and x1 must be in \[0, 5\] m"),
    Case("route map cell size huge", "cli", "defonet",
         ("route", "--map", "{fx}/map_huge_cell.yaml"), r"cell_m .*must be in \(0, 4\] m"),
    Case("route map size huge", "cli", "defonet",
         ("route", "--map", "{fx}/map_huge_size.yaml"), r"size_m .*\(0, 100,000\] m"),
    Case("JSON output into a folder", "cli", "defonet",
         ("assess-bridge", "--material", "plywood", "--length-m", "0.6", "--width-m", "0.3",
          "--thickness-m", "0.006", "--json", "{fx}"), r"output|folder"),
    Case("unknown subcommand", "cli", "defonet", ("fly",), r"fly"),
    Case("clearance not positive", "cli", "defonet", predict_with(clearance_m="0"),
         r"clearance"),
    Case("unknown precision", "cli", "defonet", predict_with(precision="fp16"), r"--precision"),
    Case("mesh of an unknown format", "cli", "defonet", predict_with(mesh="{cwd}/out.xyz"),
         r"--mesh"),
    Case("payload and force both given", "cli", "defonet", predict_with(force_n="50"),
         r"--force-n|--payload-kg"),
    Case("assess-bridge with a model but no depth", "cli", "defonet",
         ("assess-bridge", "--checkpoint", "{fx}/ckpt16.pt", "--camera", "{fx}/camera.yaml",
          "--material", "plywood"), r"--depth"),
    Case("route model of an unknown kind", "cli", "defonet",
         ("route", "--map", "{fx}/map.yaml", "--checkpoint", "tank={fx}/ckpt16.pt"),
         r"tank.*bridge=PATH"),
    Case("route with a negative payload", "cli", "defonet",
         ("route", "--map", "{fx}/nowhere.yaml", "--payload-kg", "-1"), r"payload"),
    Case("calibrate on a dataset folder that is missing", "cli", "defonet",
         override_flags(CALIBRATE_OK, dataset="{fx}/nowhere"), r"nowhere"),
    Case("calibrate on a split the dataset lacks", "cli", "defonet",
         override_flags(CALIBRATE_OK, split="holdout"), r"holdout"),
    Case("calibrate with an unknown score", "cli", "defonet",
         override_flags(CALIBRATE_OK, score="vibes"), r"--score"),
    Case("route with an unknown uncertain policy", "cli", "defonet",
         ("route", "--map", "{fx}/nowhere.yaml", "--uncertain", "ignore"), r"--uncertain"),
    Case("calibrate onto an existing file", "cli", "defonet",
         override_flags(CALIBRATE_OK, out="{fx}/ckpt16.pt"), r"ckpt16\.pt exists"),
    Case("calibrate on the test split", "cli", "defonet",
         override_flags(CALIBRATE_OK, split="test"), r"validation split"),
    Case("calibrate with alpha outside (0, 1)", "cli", "defonet",
         override_flags(CALIBRATE_OK, alpha="1.5"), r"--alpha"),
    Case("calibrate with a relative score and no floor", "cli", "defonet",
         override_flags(CALIBRATE_OK, scale_floor_voxels="0"), r"--scale-floor-voxels"),
    Case("calibrate grouped by a field the samples lack", "cli", "defonet",
         (*CALIBRATE_OK, "--group-by", "colour"), r"group_by='colour'"),
    Case("calibrate a checkpoint that is missing", "cli", "defonet",
         override_flags(CALIBRATE_OK, checkpoint="{fx}/nowhere.pt"), r"nowhere\.pt"),
    Case("compare margins of a single checkpoint", "cli", "defonet",
         ("compare-margins", "--checkpoint", "{fx}/model16/generator.pt", "--dataset",
          "{fx}/ds16", "--out", "{cwd}/margins.md"), r"at least 2 checkpoints"),
    Case("compare margins of uncalibrated checkpoints", "cli", "defonet",
         COMPARE_OK, r"needs a calibration"),
    Case("compare margins with a checkpoint that is missing", "cli", "defonet",
         (*COMPARE_OK, "--checkpoint", "{fx}/nowhere.pt"), r"nowhere\.pt"),
    Case("compare margins into a report that is not Markdown", "cli", "defonet",
         override_flags(COMPARE_OK, out="{cwd}/margins.txt"), r"name it \*\.md"),
    Case("compare margins onto an existing report", "cli", "defonet",
         override_flags(COMPARE_OK, out="{fx}/earlier.md"), r"earlier\.md exists"),
]


# -- fixtures ---------------------------------------------------------------------------------
def _synthetic_dataset(path: Path, resolution: int = 16, pitch_m: float = 0.02) -> Path:
    """A few plank-like samples on a small grid: enough to be opened and trained on."""
    from defonet.data.dataset import ConditionField, Sample, write_dataset
    from defonet.geometry.grid import GridSpec

    fields = [ConditionField("material", "categorical", categories=("plywood", "aluminium")),
              ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
    r = resolution
    undeformed = np.zeros((r, r, r), bool)
    undeformed[2:-2, 4:-4, r // 2] = True
    tsdf = np.where(undeformed, -0.5, 3.0).astype(np.float32)
    view = undeformed.copy()
    samples = []
    for i, split in enumerate(["train"] * 4 + ["val"] * 2 + ["test"] * 2):
        target = np.roll(undeformed, -(i % 2), axis=2)
        samples.append(Sample(
            name=f"s{i}", split=split, input_occupancy=view, target_fraction=target.astype(
                np.float32), target_binary=target, undeformed_fraction=undeformed.astype(
                np.float32), undeformed_binary=undeformed,
            condition={"material": ("plywood", "aluminium")[i % 2], "force_n": 50.0 + 10 * i,
                       "load_position_m": 0.1 + 0.02 * i},
            target_tsdf=np.where(target, -0.5, 3.0).astype(np.float32), undeformed_tsdf=tsdf,
            meta={"scene": "bridge", "max_deflection_m": 0.02 * (i % 2),
                  "max_deflection_x_m": 0.16}))
    return write_dataset(path, samples, GridSpec(r, (0.0, 0.0, 0.0), pitch_m), fields,
                         samples_per_shard=4)


def _bridge_grid_and_camera():
    from defonet.geometry.camera import PinholeCamera
    from defonet.geometry.grid import GridSpec
    from defonet.physics.scenes import BridgeScene

    scene = BridgeScene(0.6, 0.4, 0.005, "plywood", 61.8, 0.3)
    lower, upper = scene.bounds_m()
    grid = GridSpec.enclosing(np.asarray(lower) - [0, 0, 0.05], upper, 16)
    camera = PinholeCamera.kinect(position_m=(0.3, -0.8, 0.8), target_m=(0.3, 0.0, 0.0),
                                  width_px=160, height_px=120)
    return scene, grid, camera


def _tiny_checkpoint(path: Path, grid, channels=(4, 8)) -> Path:
    import torch

    from defonet.data.conditions import build_encoder
    from defonet.data.dataset import ConditionField
    from defonet.models.checkpoint import save_generator
    from defonet.models.generator import build_generator

    fields = [ConditionField("material", "categorical", categories=("aluminium", "plywood")),
              ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
    encoder = build_encoder("continuous", fields, np.array([[0, 61.8, 0.1], [1, 110.8, 0.5]]))
    model_cfg = tiny_model_cfg(grid.resolution, channels)
    torch.manual_seed(0)
    generator = build_generator(model_cfg, encoder.dim)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_generator(path, generator, model_cfg=model_cfg, encoder=encoder, grid=grid,
                          output_kind="tsdf", condition_fields=fields, extra={})


def _with_meta(source: Path, path: Path, **fields) -> None:
    """A copy of a checkpoint with some header fields replaced."""
    import torch

    payload = torch.load(source, map_location="cpu", weights_only=True)
    payload["meta_json"] = json.dumps({**json.loads(payload["meta_json"]), **fields})
    torch.save(payload, path)


def _other_size_checkpoint(source: Path, path: Path) -> None:
    """The weights of one model under the description of a bigger one."""
    import json

    import torch

    payload = torch.load(source, map_location="cpu", weights_only=True)
    meta = json.loads(payload["meta_json"])
    meta["model_cfg"]["generator"]["channels"] = [8, 16]
    payload["meta_json"] = json.dumps(meta)
    torch.save(payload, path)


class Pwn:
    """Unpickling this runs `mkdir PWNED` in the loader's cwd: a safe loader never does."""

    def __reduce__(self):
        return (os.mkdir, ("PWNED",))


def _pickled_checkpoint(source: Path, path: Path) -> None:
    import torch

    payload = torch.load(source, map_location="cpu", weights_only=True)
    payload["extra"] = Pwn()
    torch.save(payload, path)


def _pickled_shard(dataset: Path) -> None:
    """Shard 0 rewritten with an object array, its checksum updated so only the pickle is wrong."""
    import json

    shard = dataset / "shard-00000.npz"
    with np.load(shard) as archive:
        arrays = {key: archive[key] for key in archive.files}
    arrays["condition"] = np.array([Pwn()] * len(arrays["condition"]), dtype=object)
    np.savez_compressed(shard, **arrays)
    manifest = json.loads((dataset / "manifest.json").read_text())
    manifest["shards"][0]["sha256"] = hashlib.sha256(shard.read_bytes()).hexdigest()
    (dataset / "manifest.json").write_text(json.dumps(manifest))


def build_fixtures(fx: Path) -> None:
    import yaml

    from defonet.geometry.depth import render_depth
    from defonet.geometry.grid import GridSpec

    fx.mkdir(parents=True, exist_ok=True)
    ds = _synthetic_dataset(fx / "ds16")
    corrupt = fx / "ds16_corrupt"
    shutil.copytree(ds, corrupt)
    shard = corrupt / "shard-00000.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    missing = fx / "ds16_noshard"
    shutil.copytree(ds, missing)
    (missing / "shard-00000.npz").unlink()

    shutil.copytree(ds, fx / "ds16_pickle")
    _pickled_shard(fx / "ds16_pickle")
    # A manifest whose shard path leaves the dataset folder, and one that is not UTF-8.
    escape = fx / "ds16_escape"
    shutil.copytree(ds, escape)
    manifest = json.loads((escape / "manifest.json").read_text())
    manifest["shards"][0]["file"] = "../ds16/shard-00000.npz"
    (escape / "manifest.json").write_text(json.dumps(manifest))
    latin = fx / "ds16_latin1"
    shutil.copytree(ds, latin)
    (latin / "manifest.json").write_bytes(
        (latin / "manifest.json").read_bytes().replace(b'"train"', b'"tr\xe4in"', 1))

    scene, grid, camera = _bridge_grid_and_camera()
    ckpt = _tiny_checkpoint(fx / "ckpt16.pt", grid)
    _other_size_checkpoint(ckpt, fx / "ckpt_othersize.pt")
    _pickled_checkpoint(ckpt, fx / "ckpt_pickle.pt")
    (fx / "ckpt_truncated.pt").write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    _with_meta(ckpt, fx / "ckpt_badcal.pt", calibration={"method": "split_conformal",
                                                         "alpha": 2.0})
    # Evaluation reads <model_dir>/generator.pt; one on another grid, one cut short.
    dataset_grid = GridSpec(16, (0.0, 0.0, 0.0), 0.02)
    _tiny_checkpoint(fx / "model16" / "generator.pt", dataset_grid)
    _tiny_checkpoint(fx / "model_othergrid" / "generator.pt", GridSpec(16, (0.0, 0.0, 0.0), 0.03))
    (fx / "model_truncated").mkdir()
    (fx / "model_truncated" / "generator.pt").write_bytes(
        (fx / "model16" / "generator.pt").read_bytes()[:1000])

    (fx / "camera.yaml").write_text(yaml.safe_dump(camera.to_dict()))
    (fx / "camera_null_key.yaml").write_text(yaml.safe_dump(camera.to_dict()) + "null: 1.0\n")
    (fx / "earlier.md").write_text("# an earlier report\n")  # an output never overwritten
    shutil.copy(ROOT / "conf" / "maps" / "paper_route.yaml", fx / "map.yaml")
    huge = 1.797693134862316e307  # finite; over a 0.1 m cell it is infinite
    paper = yaml.safe_load((fx / "map.yaml").read_text())
    foam = [dict(r, box_m=[2.0, 0.0, huge, 1.0]) if r["name"] == "foam_board" else r
            for r in paper["regions"]]
    for name, patch in {"start": {"start_m": [huge, 0.5]}, "goal": {"goal_m": [4.5, -huge]},
                        "box": {"regions": foam}, "cell": {"cell_m": huge},
                        "size": {"size_m": [huge, 4.0]}}.items():
        (fx / f"map_huge_{name}.yaml").write_text(yaml.safe_dump({**paper, **patch}))
    depth = render_depth(scene.undeformed_mesh(), camera).astype(np.float32)
    assert np.isfinite(depth).any(), "the fixture camera must see the bridge"
    np.save(fx / "depth.npy", depth)
    np.save(fx / "depth_int.npy", np.nan_to_num(depth * 1000).astype(np.int32))
    np.save(fx / "depth_small.npy", depth[::2, ::2].copy())
    np.save(fx / "depth_nan.npy", np.full_like(depth, np.nan))
    np.save(fx / "depth_3d.npy", np.stack([depth, depth]))
    # files of the wrong kind behind a plausible name (refused by their magic bytes)
    from PIL import Image

    Image.fromarray(np.zeros((4, 4), np.uint16)).save(fx / "image.png")
    (fx / "png_named.npy").write_bytes((fx / "image.png").read_bytes())
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(fx / "photo.png", format="JPEG")
    (fx / "depth").mkdir()  # a folder that is no dataset
    (fx / "depth" / "readme.txt").write_text("not a dataset\n")


def fingerprint(folder: Path) -> dict[str, str]:
    """Relative path → content hash of every file (and folder) under `folder`."""
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        out[rel] = (hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "dir")
    return out


# -- running ----------------------------------------------------------------------------------
# Importing torch + lightning costs 5-15 s per interpreter on a busy 2-core machine, so one
# "zygote" interpreter imports the package once and forks a child per case. The child runs the
# entry script's own file as `__main__` (runpy), or `defonet.cli.main` as the console script
# does, in the case's cwd and environment, with stdout/stderr redirected to files: the same
# code path as a cold start, minus the import time. A few cases are also run cold (see
# `test_cold_start_matches_the_zygote`) to keep that claim honest.
ZYGOTE = r"""
import json, os, runpy, sys, time, traceback
import defonet.cli, defonet.config, defonet.data.simulate, defonet.data.importers
import defonet.training, defonet.sweeps, defonet.evaluation, defonet.predictor
jobs = json.load(sys.stdin)
parallel, timeout_s = int(sys.argv[1]), float(sys.argv[2])

def child(job):
    os.chdir(job["cwd"])
    os.environ.update(job["env"])
    out = os.open(job["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    err = os.open(job["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(out, 1)
    os.dup2(err, 2)
    code = 0
    try:
        if job["script"] == "defonet":
            sys.argv = ["defonet", *job["args"]]
            code = defonet.cli.main(job["args"])
        else:
            sys.argv = [job["script"], *job["args"]]
            runpy.run_path(job["script"], run_name="__main__")
    except SystemExit as exc:
        code = exc.code
    except BaseException:
        traceback.print_exc()
        code = 1
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

results, running, pending = {}, {}, list(enumerate(jobs))
while pending or running:
    while pending and len(running) < parallel:
        k, job = pending.pop(0)
        pid = os.fork()
        if pid == 0:
            child(job)
        running[pid] = (k, time.monotonic())
    pid, status = os.waitpid(-1, os.WNOHANG)
    if pid == 0:
        for pid, (k, started) in list(running.items()):
            if time.monotonic() - started > timeout_s:
                os.kill(pid, 9)
        time.sleep(0.02)
        continue
    k, started = running.pop(pid)
    results[k] = {"returncode": os.waitstatus_to_exitcode(status),
                  "seconds": time.monotonic() - started}
print(json.dumps([results[k] for k in range(len(jobs))]))
"""


@dataclass
class Outcome:
    case: Case
    returncode: int
    stdout: str
    stderr: str
    cwd_files: list[str]
    seconds: float

    @property
    def last_line(self) -> str:
        lines = [line for line in self.stderr.splitlines() if line.strip()]
        return lines[-1].strip() if lines else ""


def case_env(cwd: Path) -> dict[str, str]:
    return {"MLFLOW_TRACKING_URI": f"sqlite:///{cwd / 'mlflow.db'}",
            "MLFLOW_ARTIFACT_ROOT": str(cwd / "mlartifacts"), "DEFONET_ACCELERATOR": "cpu",
            "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "GIT_PYTHON_REFRESH": "quiet",
            "DEFONET_PROFILE": "cpu"}


def cwd_files(cwd: Path) -> list[str]:
    return sorted(str(p.relative_to(cwd)) for p in cwd.rglob("*"))


def run_case(case: Case, fx: Path, cwd: Path) -> Outcome:
    """One case in a fresh interpreter (a cold start, exactly what a user runs)."""
    cwd.mkdir(parents=True)
    args = [a.format(fx=fx, cwd=cwd) for a in case.args]
    start = time.perf_counter()
    try:
        proc = subprocess.run(PROGRAMS[case.program] + args, cwd=cwd,
                              env=dict(os.environ, **case_env(cwd)), capture_output=True,
                              text=True, timeout=CASE_TIMEOUT_S)
        returncode, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as exc:
        returncode, stdout, stderr = -9, str(exc.stdout or ""), f"TIMEOUT {exc.stderr or ''}"
    return Outcome(case, returncode, stdout, stderr, cwd_files(cwd), time.perf_counter() - start)


def run_cases_forked(cases: list[Case], fx: Path, base: Path) -> dict[str, Outcome]:
    """All cases through one zygote interpreter that forks a child per case."""
    import json

    jobs, cwds = [], []
    logs = base / "logs"
    logs.mkdir()
    for k, case in enumerate(cases):
        cwd = base / f"cwd{k:02d}"
        cwd.mkdir()
        cwds.append(cwd)
        script = "defonet" if case.program == "defonet" else PROGRAMS[case.program][-1]
        jobs.append({"script": script, "args": [a.format(fx=fx, cwd=cwd) for a in case.args],
                     "cwd": str(cwd), "env": case_env(cwd),
                     "stdout": str(logs / f"{k:02d}.out"), "stderr": str(logs / f"{k:02d}.err")})
    proc = subprocess.run([PYTHON, "-c", ZYGOTE, str(PARALLEL), str(CASE_TIMEOUT_S)],
                          input=json.dumps(jobs), capture_output=True, text=True,
                          cwd=base, env=dict(os.environ, OMP_NUM_THREADS="1"),
                          timeout=CASE_TIMEOUT_S * 2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    outcomes = {}
    for k, (case, result) in enumerate(zip(cases, results, strict=True)):
        outcomes[case.name] = Outcome(
            case, result["returncode"], (logs / f"{k:02d}.out").read_text(),
            (logs / f"{k:02d}.err").read_text(), cwd_files(cwds[k]), result["seconds"])
    return outcomes


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    base = tmp_path_factory.mktemp("catalogue")
    fx = base / "fixtures"
    build_fixtures(fx)
    before = fingerprint(fx)
    start = time.perf_counter()
    outcomes = run_cases_forked(CASES, fx, base)
    seconds = time.perf_counter() - start
    return {"outcomes": outcomes, "fx": fx, "base": base, "before": before,
            "after": fingerprint(fx), "seconds": seconds}


def test_catalogue_is_large_and_covers_every_kind_of_input():
    names = [case.name for case in CASES]
    assert len(names) == len(set(names)) >= 25
    assert {case.group for case in CASES} == {"config", "dataset", "depth", "checkpoint", "cli"}
    assert set(PROGRAMS) <= {case.program for case in CASES}


@pytest.mark.parametrize("case", CASES, ids=[c.name.replace(" ", "_") for c in CASES])
def test_bad_input_fails_in_one_line_naming_the_culprit(catalogue, case):
    outcome = catalogue["outcomes"][case.name]
    output = outcome.stdout + outcome.stderr
    assert outcome.returncode not in (0, -9), f"exit {outcome.returncode}: {output[-1500:]}"
    assert "Traceback" not in output, output[-3000:]
    last = outcome.last_line
    assert re.search(case.culprit, last, flags=re.IGNORECASE), (
        f"last stderr line does not name the culprit /{case.culprit}/: {last!r}")
    assert outcome.cwd_files == [], f"files written in the working directory: {outcome.cwd_files}"


def test_fixtures_are_left_untouched(catalogue):
    assert catalogue["after"] == catalogue["before"]


def test_the_good_command_the_cases_spoil_works(catalogue, tmp_path):
    """The predict cases fail for their stated reason, not because the fixture is broken."""
    case = Case("control", "cli", "defonet", PREDICT_OK, "")
    outcome = run_case(case, catalogue["fx"], tmp_path / "cwd")
    assert outcome.returncode == 0, outcome.stderr[-2000:]
    assert "deflection" in outcome.stdout.lower()


COLD = ("alpha above 1", "unknown material", "truncated checkpoint")


def test_cold_start_matches_the_zygote(catalogue):
    """A fresh interpreter per command (what a user runs) answers exactly as the forked child."""
    from concurrent.futures import ThreadPoolExecutor

    cases = [case for case in CASES if case.name in COLD]
    base = catalogue["base"] / "cold"
    with ThreadPoolExecutor(max_workers=len(cases)) as pool:
        cold = list(pool.map(lambda kc: run_case(kc[1], catalogue["fx"], base / f"c{kc[0]}"),
                             enumerate(cases)))
    for outcome in cold:
        forked = catalogue["outcomes"][outcome.case.name]
        assert outcome.returncode == forked.returncode == 2, outcome.stderr[-1500:]
        assert "Traceback" not in outcome.stdout + outcome.stderr
        assert _normalise(outcome.last_line, catalogue) == _normalise(forked.last_line,
                                                                      catalogue)
        assert outcome.cwd_files == []


def test_catalogue_runs_within_its_budget(catalogue):
    assert catalogue["seconds"] < 240, f"{catalogue['seconds']:.0f} s for {len(CASES)} cases"


# -- the generated doc ----------------------------------------------------------------------
def _normalise(text: str, catalogue) -> str:
    text = text.replace(str(catalogue["fx"]), "<fixtures>")
    text = re.sub(re.escape(str(catalogue["base"])) + r"/(cwd\d+|cold/c\d+)", "<cwd>", text)
    text = text.replace(str(ROOT), "<repo>")
    text = re.sub(r"0x[0-9a-f]{6,}", "0x…", text)
    return text.replace("|", "\\|")


def render_doc(catalogue) -> str:
    lines = [
        "# Bad-input catalogue",
        "",
        "Generated by `tests/test_bad_input_catalogue.py` (which fails when this file is stale);",
        "regenerate with `DEFONET_UPDATE_CATALOGUE=1 .venv/bin/python -m pytest "
        "tests/test_bad_input_catalogue.py`.",
        "",
        "Every case runs the real entry point in an empty working directory. Each one exits",
        "non-zero with one line on stderr naming the culprit, prints no traceback, and writes",
        "nothing (neither in the working directory nor next to its inputs). `<fixtures>` is the",
        "folder of test inputs (tiny datasets, checkpoints, depth images), `<cwd>` the working",
        "directory.",
        "",
        "| # | group | case | command | message (last stderr line) | exit |",
        "|---|---|---|---|---|---|",
    ]
    for k, case in enumerate(CASES, start=1):
        outcome = catalogue["outcomes"][case.name]
        shown_args = []
        for arg in case.args:
            if arg in TINY_TRAIN:
                continue  # the same small-model overrides on every train case
            shown_args.append(arg.replace("{fx}", "<fixtures>").replace("{cwd}", "<cwd>"))
        command = f"`{SHOWN[case.program]} {' '.join(shown_args)}`".replace("|", "\\|")
        message = _normalise(outcome.last_line, catalogue)
        if len(message) > 240:
            message = message[:237] + "…"
        lines.append(f"| {k} | {case.group} | {case.name} | {command} | {message} | "
                     f"{outcome.returncode} |")
    lines += ["", "Train cases also pass the small-model overrides "
              f"`{' '.join(TINY_TRAIN)}`.", "", *OUTPUT_SAFETY, ""]
    return "\n".join(lines)


OUTPUT_SAFETY = [
    "## Output safety",
    "",
    "One rule for every writer (`defonet.outputs`): a command replaces or deletes only a folder",
    "it made. Dataset and report folders carry a marker file, `.defonet-output.json` (the",
    "output's kind and writer); a folder without one is replaced only if it is empty or is",
    "recognisably ours from before markers (a dataset manifest; exactly `evaluate`'s files).",
    "Anything else is refused before any work, in one line naming the folder. Staging and",
    "retired siblings are named `<out>.partial-<pid>-<token>` / `<out>.old-<pid>-<token>` and",
    "are cleaned only when marked and their writer no longer runs. A fresh training refuses a",
    "`paths.model_dir` that holds a `generator.pt` unless `ckpt_path=last` or `overwrite=true`.",
    "Files are written to a temporary sibling and renamed, with 0666 minus the umask.",
    "",
    "Failures that are not the user's print one line too: a full disk or another OS error",
    "names the file (`<program>: error: No space left on device: <file>`), anything else",
    "`<program>: internal error: <type>: <message> — please report it (traceback in <log>)`,",
    "with the traceback in `$DEFONET_LOG_DIR` (default `<temp dir>/defonet-logs`). Passwords in",
    "tracking or storage URLs are redacted (`user:***@`) in MLflow params, tags and",
    "`train_config.yaml`; MLflow telemetry (`MLFLOW_DISABLE_TELEMETRY`) and DVC analytics",
    "(`.dvc/config`) are off by default.",
    "",
    "A full disk is tried for real (`tests/test_reliability_disk_full.py`): simulate, import,",
    "train, evaluate and `defonet predict` rerun over their own output under a file-size limit",
    "(`ulimit -f`, which makes the largest write fail with `File too large`). Each exits with",
    "one line naming the output, the previous dataset, checkpoints, report and prediction files",
    "are byte-for-byte intact, and no temp file or staging folder is left. Lightning's",
    "checkpoints are written the same way as every other output (a temporary sibling renamed",
    "into place), not by Lightning's own writer, which stages in the temp dir and moves it.",
    "",
    "Kills at random moments (`tests/test_reliability_kill_campaign.py`): `make faults`",
    "kills simulate, import, train and a sweep at 20 seeded random times each and reruns",
    "them; datasets come out byte-identical to an uninterrupted run, a training resumes to",
    "its last epoch, a sweep ends with exactly its n_trials, and no MLflow run stays",
    "RUNNING. `make test` runs one point of simulate and of import.",
]


def test_catalogue_doc_is_current(catalogue):
    text = render_doc(catalogue)
    if os.environ.get(UPDATE_ENV):
        DOC.parent.mkdir(parents=True, exist_ok=True)
        tmp = DOC.with_name(f".{DOC.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, DOC)
    assert DOC.is_file() and DOC.read_text() == text, (
        f"{DOC.relative_to(ROOT)} is stale: rerun with {UPDATE_ENV}=1")


# -- safe by default ------------------------------------------------------------------------
def _calls(source: str, name: str) -> list[str]:
    """The text of every `name(...)` call in `source` (balanced parentheses)."""
    calls = []
    for match in re.finditer(re.escape(name) + r"\(", source):
        depth, k = 1, match.end()
        while depth and k < len(source):
            depth += {"(": 1, ")": -1}.get(source[k], 0)
            k += 1
        calls.append(source[match.start():k])
    return calls


def test_the_package_loads_no_pickles_and_serves_only_localhost():
    """The runtime cases above prove a pickled checkpoint or shard is refused; this keeps every
    other loader in the package on the safe path too."""
    unsafe = []
    for path in sorted((ROOT / "src").rglob("*.py")):
        source = path.read_text()
        for call in _calls(source, "torch.load"):
            if "weights_only=True" not in call:
                unsafe.append(f"{path.relative_to(ROOT)}: {call}")
        for call in _calls(source, "np.load"):
            if "allow_pickle=True" in call:
                unsafe.append(f"{path.relative_to(ROOT)}: {call}")
        if re.search(r"""["']0\.0\.0\.0["']""", source):
            unsafe.append(f"{path.relative_to(ROOT)}: binds 0.0.0.0")
    assert unsafe == []
    # `make ui` starts MLflow's UI through defonet.tracking.ui, which binds loopback only.
    ui = [line for line in (ROOT / "Makefile").read_text().splitlines()
          if "mlflow ui" in line or "defonet.tracking.ui" in line]
    assert ui and all("--host" not in line or "--host 127.0.0.1" in line for line in ui)
    from defonet.tracking import ui as ui_module

    assert ui_module.HOST == "127.0.0.1"
