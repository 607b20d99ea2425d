"""What the closed forms say the robot does to a body: one home for the robot-on-a-plank sag
that `defonet assess-bridge` (physics mode) and the route planner's closed-form source share.
"""

from __future__ import annotations


def robot_bridge_sag_m(material: str, length_m: float, width_m: float, thickness_m: float,
                       payload_kg: float, load_position_m: float,
                       robot_mass_kg: float | None = None) -> tuple[float, float]:
    """(max sag, where along the span) of a simply supported plank under the robot's axle.

    Euler–Bernoulli with the weight spread over the axle's contact length
    (`ROBOT_AXLE_PATCH_M`), the robot being the Turtlebot 2 unless `robot_mass_kg` says
    otherwise."""
    from defonet.physics.beam import max_deflection_m, rectangular_second_moment_m4
    from defonet.physics.loads import ROBOT_AXLE_PATCH_M, TURTLEBOT2_MASS_KG, robot_weight_n
    from defonet.physics.materials import get_material

    mass_kg = TURTLEBOT2_MASS_KG if robot_mass_kg is None else robot_mass_kg
    return max_deflection_m(length_m, robot_weight_n(payload_kg, mass_kg), load_position_m,
                            get_material(material).youngs_modulus_pa,
                            rectangular_second_moment_m4(width_m, thickness_m),
                            patch_length_m=ROBOT_AXLE_PATCH_M[0])
