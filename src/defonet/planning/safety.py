"""Safety verdicts: is a predicted deflection (or sink) within the robot's ground clearance?

Paper §IV-A: a crossing is safe if the body's deformation under the robot stays below the
robot's ground clearance (Turtlebot 2: 0.015 m); beyond it the chassis touches and the robot
gets stuck.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from defonet.errors import UserError
from defonet.physics.loads import TURTLEBOT2_CLEARANCE_M  # paper §IV-A: 0.015 m

__all__ = ["TURTLEBOT2_CLEARANCE_M", "Verdict", "assess", "check_clearance_m"]


@dataclass(frozen=True)
class Verdict:
    """Outcome of one safety check. `margin_m` > 0 means clearance to spare."""

    safe: bool
    deflection_m: float
    clearance_m: float
    margin_m: float
    reason: str

    @property
    def label(self) -> str:
        return "SAFE" if self.safe else "UNSAFE"

    def to_dict(self) -> dict:
        return {
            "safe": self.safe,
            "deflection_m": _json_float(self.deflection_m),
            "clearance_m": self.clearance_m,
            "margin_m": _json_float(self.margin_m),
            "reason": self.reason,
        }


def _json_float(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def check_clearance_m(clearance_m: float) -> float:
    clearance_m = float(clearance_m)
    if not (math.isfinite(clearance_m) and clearance_m > 0):
        raise UserError(f"clearance_m must be a positive number of metres, got {clearance_m!r}")
    return clearance_m


def assess(deflection_m: float, clearance_m: float = TURTLEBOT2_CLEARANCE_M) -> Verdict:
    """Compare a deflection (positive = sagging/sinking down) with the ground clearance.

    An unknown deflection (NaN: nothing of the body was seen) is unsafe: a planner must not
    drive over a body it could not assess. Upward deflection (negative) counts as zero sag.
    """
    clearance_m = check_clearance_m(clearance_m)
    deflection_m = float(deflection_m)
    if not math.isfinite(deflection_m):
        return Verdict(False, deflection_m, clearance_m, math.nan,
                       "deflection unknown (no surface seen), treated as unsafe")
    sag_m = max(deflection_m, 0.0)
    margin_m = clearance_m - sag_m
    safe = margin_m > 0
    relation = "below" if safe else "at or above"
    reason = f"deflection {sag_m * 1000:.1f} mm {relation} clearance {clearance_m * 1000:.1f} mm"
    return Verdict(safe, deflection_m, clearance_m, margin_m, reason)
