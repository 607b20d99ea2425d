"""The small-strain pressure-patch foam model (`scenes.PressurePatchFoamScene`, no dataset's
physics: the linear reference) against Steinbrenner's layered Boussinesq estimate, and the
paper's outcome. The foam dataset's rigid wheel on hyperfoam is checked in
test_physics_contact.py."""

from __future__ import annotations

import pytest

from defonet.physics.fem import solve
from defonet.physics.indentation import layered_centre_sink_m
from defonet.physics.loads import TURTLEBOT2_CLEARANCE_M, wheel_force_n
from defonet.physics.scenes import PressurePatchFoamScene

BLOCK_M = (0.4, 0.4, 0.08)  # conf/dataset/foam.yaml
UNIT_FORCE_N = 20.0


def foam(wheel, force_n, material="pu_foam_soft", position_m=0.2, **mesh):
    return PressurePatchFoamScene(*BLOCK_M, material, force_n, position_m, wheel=wheel,
                                  **mesh)


@pytest.fixture(scope="module")
def unit_solutions():
    """The dataset-resolution solve of each wheel at one force (linearity gives the rest)."""
    return {w: (foam(w, UNIT_FORCE_N), solve(foam(w, UNIT_FORCE_N))) for w in ("castor", "side")}


@pytest.mark.parametrize("wheel", ["castor", "side"])
def test_foam_sink_matches_layered_boussinesq(unit_solutions, wheel):
    scene, solution = unit_solutions[wheel]
    estimate = layered_centre_sink_m(UNIT_FORCE_N, scene.load_patch_m, BLOCK_M[2],
                                     scene.material.youngs_modulus_pa, scene.material.poisson_ratio)
    assert solution.max_deflection_m == pytest.approx(estimate, rel=0.10)
    # The deepest point is under the patch centre.
    assert solution.max_deflection_x_m == pytest.approx(0.2, abs=scene.load_patch_m[0] / 4)
    assert solution.max_deflection_y_m == pytest.approx(0.0, abs=scene.load_patch_m[1] / 4)


def test_foam_sink_scales_with_force_over_modulus():
    # Linearity holds on any mesh, so a coarse one keeps this fast.
    coarse = dict(fine_step_m=0.01, coarse_step_m=0.08)
    soft = solve(foam("castor", 10.0, **coarse)).max_deflection_m
    soft_double = solve(foam("castor", 20.0, **coarse)).max_deflection_m
    firm = solve(foam("castor", 10.0, "pu_foam_firm", **coarse)).max_deflection_m
    assert soft_double == pytest.approx(2 * soft, rel=1e-6)
    assert firm == pytest.approx(soft * 60e3 / 300e3, rel=1e-6)


def test_paper_outcome_loaded_robot_sinks_beyond_clearance_unloaded_does_not(unit_solutions):
    def worst_sink_m(payload_kg):
        return max(solution.max_deflection_m * wheel_force_n(w, payload_kg) / UNIT_FORCE_N
                   for w, (_, solution) in unit_solutions.items())

    assert worst_sink_m(5.0) > TURTLEBOT2_CLEARANCE_M
    assert worst_sink_m(0.0) < TURTLEBOT2_CLEARANCE_M
