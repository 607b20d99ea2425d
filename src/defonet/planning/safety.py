"""Safety verdicts: is a predicted deflection (or sink) within the robot's ground clearance?

Paper §IV-A: a crossing is safe if the body's deformation under the robot stays below the
robot's ground clearance (Turtlebot 2: 0.015 m); beyond it the chassis touches and the robot
gets stuck. A model's prediction may carry a calibrated margin (models.calibration): its
verdict is then safe, unsafe or uncertain, and a planner treats uncertain as an obstacle
unless told to act on the point estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from defonet.errors import UserError
from defonet.outputs import finite_or_none
from defonet.physics.loads import TURTLEBOT2_CLEARANCE_M  # paper §IV-A: 0.015 m

__all__ = ["SAFE", "TURTLEBOT2_CLEARANCE_M", "UNCERTAIN", "UNSAFE", "Estimate", "Verdict",
           "assess", "assess_estimate", "blocks", "check_clearance_m"]


SAFE, UNSAFE, UNCERTAIN = "safe", "unsafe", "uncertain"


@dataclass(frozen=True)
class Verdict:
    """Outcome of one safety check. `margin_m` > 0 means clearance to spare (point estimate).

    With a calibrated interval `deflection ± interval_half_width_m` (models.calibration) the
    status has three values: safe (the whole interval below the clearance), unsafe (the whole
    interval at or above it) and uncertain (it straddles the clearance). Without one it is safe
    or unsafe on the point estimate, and `calibrated` says so. `safe` is true only for "safe":
    whoever acts on a bare bool never drives onto an uncertain body."""

    status: str
    deflection_m: float
    clearance_m: float
    margin_m: float
    reason: str
    interval_half_width_m: float | None = None
    confidence: float | None = None

    @property
    def safe(self) -> bool:
        return self.status == SAFE

    @property
    def nominally_safe(self) -> bool:
        """The point estimate's verdict, ignoring the interval."""
        return math.isfinite(self.margin_m) and self.margin_m > 0

    @property
    def calibrated(self) -> bool:
        return self.interval_half_width_m is not None

    @property
    def interval_m(self) -> tuple[float, float] | None:
        if self.interval_half_width_m is None or not math.isfinite(self.deflection_m):
            return None
        sag_m = max(self.deflection_m, 0.0)
        return (max(sag_m - self.interval_half_width_m, 0.0),
                sag_m + self.interval_half_width_m)

    @property
    def label(self) -> str:
        return self.status.upper()

    def to_dict(self) -> dict:
        interval = self.interval_m
        return {
            "status": self.status,
            "safe": self.safe,
            "deflection_m": finite_or_none(self.deflection_m),
            "clearance_m": self.clearance_m,
            "margin_m": finite_or_none(self.margin_m),
            "interval_m": None if interval is None else [finite_or_none(v) for v in interval],
            "confidence": self.confidence,
            "reason": self.reason,
        }


def check_clearance_m(clearance_m: float) -> float:
    clearance_m = float(clearance_m)
    if not (math.isfinite(clearance_m) and clearance_m > 0):
        raise UserError(f"clearance_m must be a positive number of metres, got {clearance_m!r}")
    return clearance_m


def assess(deflection_m: float, clearance_m: float = TURTLEBOT2_CLEARANCE_M,
           half_width_m: float | None = None, confidence: float | None = None) -> Verdict:
    """Compare a deflection (positive = sagging/sinking down) with the ground clearance.

    An unknown deflection (NaN: nothing of the body was seen) is unsafe: a planner must not
    drive over a body it could not assess. Upward deflection (negative) counts as zero sag.
    `half_width_m` (with its `confidence`) is a calibrated margin: the verdict is then
    three-way; +inf (too few calibration samples for the level) makes every verdict uncertain.
    """
    clearance_m = check_clearance_m(clearance_m)
    deflection_m = float(deflection_m)
    if half_width_m is not None:
        half_width_m = float(half_width_m)
        if not half_width_m >= 0:
            raise UserError(f"interval half-width must be >= 0 m, got {half_width_m!r}")
    if not math.isfinite(deflection_m):
        return Verdict(UNSAFE, deflection_m, clearance_m, math.nan,
                       "deflection unknown (no surface seen), treated as unsafe",
                       half_width_m, confidence)
    sag_m = max(deflection_m, 0.0)
    margin_m = clearance_m - sag_m
    if half_width_m is None:
        status = SAFE if margin_m > 0 else UNSAFE
        relation = "below" if status == SAFE else "at or above"
        reason = (f"deflection {sag_m * 1000:.1f} mm {relation} clearance "
                  f"{clearance_m * 1000:.1f} mm")
        return Verdict(status, deflection_m, clearance_m, margin_m, reason)
    low_m, high_m = max(sag_m - half_width_m, 0.0), sag_m + half_width_m
    if high_m < clearance_m:
        status, relation = SAFE, "below"
    elif low_m >= clearance_m:
        status, relation = UNSAFE, "at or above"
    else:
        status, relation = UNCERTAIN, "straddling"
    level = "" if confidence is None else f"{100 * confidence:.0f}% "
    width = ("unbounded (too few calibration samples)" if not math.isfinite(half_width_m)
             else f"{low_m * 1000:.1f}-{high_m * 1000:.1f} mm")
    reason = (f"deflection {sag_m * 1000:.1f} mm, {level}interval {width} {relation} clearance "
              f"{clearance_m * 1000:.1f} mm")
    return Verdict(status, deflection_m, clearance_m, margin_m, reason, half_width_m, confidence)


@dataclass(frozen=True)
class Estimate:
    """A predicted deflection with its calibrated margin (None: the source has none)."""

    deflection_m: float
    half_width_m: float | None = None
    confidence: float | None = None


def assess_estimate(value: float | Estimate, clearance_m: float = TURTLEBOT2_CLEARANCE_M
                    ) -> Verdict:
    """`assess` for a bare deflection (closed forms, FEM) or a model's `Estimate`."""
    if isinstance(value, Estimate):
        return assess(value.deflection_m, clearance_m, value.half_width_m, value.confidence)
    return assess(value, clearance_m)


def blocks(verdict: Verdict, uncertain_is_obstacle: bool = True) -> bool:
    """Whether a planner must treat the body as an obstacle: unsafe always; uncertain unless
    the caller opts to act on the point estimate (`uncertain_is_obstacle=False`)."""
    if verdict.status == UNCERTAIN:
        return uncertain_is_obstacle or not verdict.nominally_safe
    return not verdict.safe
