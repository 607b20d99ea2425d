"""Knowledge distillation (`+distill=student`): a student learns a frozen teacher's TSDF."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from defonet.config import compose
from defonet.data.datamodule import DefoDataModule
from defonet.errors import ConfigError, UserError
from defonet.models.checkpoint import load_generator, save_generator
from defonet.models.generator import build_generator
from defonet.training import train
from factories import make_dataset, tiny_train_overrides

STUDENT = "model.generator.channels=[4,8]"  # narrower than the tiny teacher's [8,16]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data") / "tiny")


def _teacher(path, cfg, seed: int = 3):
    """An untrained generator with the training's grid and condition encoding: its TSDF is
    arbitrary, so only a student that learns from it can come close to it."""
    datamodule = DefoDataModule.from_config(cfg, need_tsdf=True)
    datamodule.setup("fit")
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    torch.manual_seed(seed)
    generator = build_generator(model_cfg, datamodule.encoder.dim)
    save_generator(path, generator, model_cfg=model_cfg, encoder=datamodule.encoder,
                   grid=datamodule.grid, output_kind="tsdf",
                   condition_fields=datamodule.condition_fields)
    return datamodule


def _distance_to(teacher_path, student_path, datamodule) -> float:
    """Mean |TSDF_student − TSDF_teacher| (voxels) over the training inputs."""
    teacher = load_generator(teacher_path).generator.eval()
    student = load_generator(student_path).generator.eval()
    gaps = []
    with torch.no_grad():
        for batch in datamodule.train_dataloader():
            x, c = batch["input"], batch["condition"]
            gaps.append((student(x, c)["tsdf"] - teacher(x, c)["tsdf"]).abs().mean())
    return float(torch.stack(gaps).mean())


def test_a_student_learns_its_teachers_tsdf_and_the_teacher_is_not_saved(dataset, tmp_path):
    base = ["trainer.max_epochs=3", "image_every_n_epochs=0", "logger=none"]
    teacher_path = tmp_path / "teacher.pt"
    datamodule = _teacher(teacher_path, compose("train", tiny_train_overrides(
        dataset, tmp_path / "t", *base)))
    alone = train(compose("train", tiny_train_overrides(dataset, tmp_path / "alone", *base,
                                                        STUDENT)))
    taught = train(compose("train", tiny_train_overrides(
        dataset, tmp_path / "taught", *base, STUDENT, "+distill=student",
        f"distill.teacher={teacher_path}", "distill.weight=10")))
    assert "train/distill_l1" in taught.metrics and "train/distill_l1" not in alone.metrics
    near, far = (_distance_to(teacher_path, r.checkpoint_path, datamodule) for r in (taught, alone))
    assert near < 0.7 * far, (near, far)
    # the student's files hold the student only: its export has its own (narrower) widths, and
    # neither it nor the Lightning checkpoint carries a teacher weight
    assert load_generator(taught.checkpoint_path).generator.spec.channels == (4, 8)
    state = torch.load(tmp_path / "taught" / "model" / "lightning" / "last.ckpt",
                       weights_only=False)["state_dict"]
    assert state and not [k for k in state if "teacher" in k]


@pytest.mark.parametrize("overrides, error, culprit", [
    (["+distill=student"], ConfigError, "distill.teacher is not set"),
    (["+distill=student", "distill.teacher=x.pt", "distill.weight=0"], ConfigError,
     "distill.weight"),
    (["+distill=student", "distill.teacher=x.pt", "model.generator.tsdf_head=false"],
     ConfigError, "tsdf_head"),
    (["+distill=student", "distill.teacher=MISSING_FILE"], UserError,
     "distill.teacher: checkpoint not found: .*none.pt"),
])
def test_a_bad_distillation_setting_is_one_line_before_training(dataset, tmp_path, overrides,
                                                                error, culprit):
    overrides = [o.replace("MISSING_FILE", str(tmp_path / "none.pt")) for o in overrides]
    cfg = compose("train", tiny_train_overrides(dataset, tmp_path, "logger=none", *overrides))
    with pytest.raises(error, match=culprit) as info:
        train(cfg)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "model" / "generator.pt").exists()


def test_a_teacher_with_another_condition_encoding_is_refused(dataset, tmp_path):
    teacher_path = tmp_path / "teacher.pt"
    _teacher(teacher_path, compose("train", tiny_train_overrides(
        dataset, tmp_path / "t", "logger=none", "condition=continuous")))
    cfg = compose("train", tiny_train_overrides(
        dataset, tmp_path, "logger=none", "+distill=student", f"distill.teacher={teacher_path}"))
    with pytest.raises(UserError, match="encodes the conditions differently") as info:
        train(cfg)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "model" / "generator.pt").exists()
