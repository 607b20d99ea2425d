"""Knowledge distillation: a student generator also learns a frozen teacher's TSDF.

Why: CPU latency. A narrower generator is faster, and a trained one can teach it the
function it has found, on every training input, beside the FEM ground truth.
The term is `weight` × the band-weighted L1 between the student's TSDF and the teacher's
(models.losses.tsdf_l1 with the teacher as the target), added to the autoencoder term. The
teacher must predict on the same grid and take the same condition encoding, or its TSDF
answers another question: both are checked before training starts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from defonet.config import spec_from_mapping
from defonet.errors import ConfigError, UserError


@dataclass(frozen=True)
class DistillSpec:
    """The `distill` config node (conf/distill/student.yaml holds the defaults)."""

    teacher: str
    weight: float

    def __post_init__(self) -> None:
        if not str(self.teacher).strip():
            raise ConfigError("distill.teacher is empty (which generator.pt to learn from?)")
        if not (math.isfinite(self.weight) and self.weight > 0):
            raise ConfigError(f"distill.weight must be a positive number, got {self.weight}")

    @classmethod
    def from_config(cls, values: Mapping) -> DistillSpec:
        return spec_from_mapping(cls, values, "distill")


def load_teacher(spec: DistillSpec, grid, encoder):
    """The teacher's generator, frozen and in eval mode, after checking that it predicts a
    TSDF on `grid` and encodes the conditions like `encoder` (one-line UserError if not)."""
    from defonet.models.checkpoint import load_generator

    try:
        loaded = load_generator(spec.teacher, expect_grid=grid)
    except UserError as exc:  # name the setting: the message alone says only "checkpoint ..."
        raise UserError(f"distill.teacher: {exc}") from None
    if loaded.output_kind != "tsdf":
        raise UserError(f"distill.teacher={spec.teacher} predicts {loaded.output_kind}; "
                        "distillation learns a teacher's TSDF")
    if loaded.encoder != encoder:
        raise UserError(
            f"distill.teacher={spec.teacher} encodes the conditions differently from this "
            f"training ({loaded.encoder.kind}, {loaded.encoder.dim} dims against "
            f"{encoder.kind}, {encoder.dim}): train on its dataset with its condition config")
    return loaded.generator.eval().requires_grad_(False)
