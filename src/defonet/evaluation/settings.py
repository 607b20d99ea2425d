"""What one evaluation does (the `evaluate` block of conf/evaluate.yaml) as a typed spec.

Built once and validated once; conf/evaluate.yaml is the only home of its values
(`defonet.config.spec_from_mapping` requires every key)."""

from __future__ import annotations

from dataclasses import dataclass

from defonet.config import FromConfig, require
from defonet.physics.loads import TURTLEBOT2_CLEARANCE_M


@dataclass(frozen=True)
class EvaluationSpec(FromConfig):
    CONFIG_KEY = "evaluate"

    split: str
    checkpoint: str
    #: the autoencoder-alone baseline; None or a missing file skips it
    autoencoder_checkpoint: str | None
    out_dir: str
    #: bridge | foam | generalisation; anything else is inferred from the samples' scene
    scenario: str
    #: None = the robot's own (Turtlebot 2, defonet.physics.loads)
    clearance_m: float | None
    batch_size: int
    profile_cases: int
    render_cases: int
    profile: str | None
    #: None = $MLFLOW_TRACKING_URI, else the embedded default store (defonet.tracking)
    tracking_uri: str | None
    #: a folder for each scored model's record (`evaluation.training_record`); None = none
    training_report_dir: str | None

    def __post_init__(self) -> None:
        require(self.clearance_m is None or self.clearance_m > 0,
                f"evaluate.clearance_m must be positive, got {self.clearance_m}")
        require(self.batch_size >= 1, f"evaluate.batch_size={self.batch_size} must be >= 1")
        for name in ("profile_cases", "render_cases"):
            require(getattr(self, name) >= 0, f"evaluate.{name} must be >= 0")

    @property
    def robot_clearance_m(self) -> float:
        return TURTLEBOT2_CLEARANCE_M if self.clearance_m is None else self.clearance_m

