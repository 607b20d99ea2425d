"""Safety verdicts against the ground clearance (paper §IV-A)."""

from __future__ import annotations

import math

import pytest

from defonet.errors import UserError
from defonet.planning.safety import TURTLEBOT2_CLEARANCE_M, assess


def test_default_clearance_is_the_turtlebots():
    assert TURTLEBOT2_CLEARANCE_M == pytest.approx(0.015)
    assert assess(0.0149).safe and not assess(0.0151).safe


@pytest.mark.parametrize("deflection_m", [0.0, 0.004, 0.0149999, 0.015, 0.02, 0.1])
def test_margin_is_clearance_minus_sag(deflection_m):
    verdict = assess(deflection_m, clearance_m=0.015)
    assert verdict.margin_m == pytest.approx(0.015 - deflection_m)
    assert verdict.safe == (verdict.margin_m > 0)


def test_upward_deflection_is_no_sag():
    verdict = assess(-0.003, 0.01)
    assert verdict.safe and verdict.margin_m == pytest.approx(0.01)


def test_unknown_deflection_is_unsafe():
    verdict = assess(math.nan)
    assert not verdict.safe and "unknown" in verdict.reason
    assert verdict.to_dict()["deflection_m"] is None


@pytest.mark.parametrize("clearance", [0.0, -0.01, math.nan])
def test_bad_clearance_is_a_user_error(clearance):
    with pytest.raises(UserError, match="clearance"):
        assess(0.001, clearance)
