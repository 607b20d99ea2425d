"""defonet.physics: materials, robot loads, scenes and the linear-elastic FEM solver.

World frame: x along the span, y across (centred), z up, the body's top face at z = 0
(see `defonet.physics.scenes`).
"""

from defonet.physics.beam import (
    patch_load_deflection_m,
    rectangular_second_moment_m4,
    simply_supported_deflection_m,
)
from defonet.physics.fem import Solution, solve
from defonet.physics.indentation import layered_centre_sink_m
from defonet.physics.loads import (
    GRAVITY_M_S2,
    ROBOT_AXLE_PATCH_M,
    TURTLEBOT2_CLEARANCE_M,
    TURTLEBOT2_MASS_KG,
    WHEEL_CONTACT_PATCH_M,
    WHEEL_LOAD_SHARE,
    robot_weight_n,
    wheel_force_n,
)
from defonet.physics.materials import MATERIALS, Material, get_material
from defonet.physics.scenes import BridgeScene, FoamScene

__all__ = [
    "GRAVITY_M_S2", "MATERIALS", "ROBOT_AXLE_PATCH_M", "TURTLEBOT2_CLEARANCE_M",
    "TURTLEBOT2_MASS_KG", "WHEEL_CONTACT_PATCH_M", "WHEEL_LOAD_SHARE", "BridgeScene",
    "FoamScene", "Material", "Solution", "get_material", "layered_centre_sink_m",
    "patch_load_deflection_m", "rectangular_second_moment_m4", "robot_weight_n",
    "simply_supported_deflection_m", "solve", "wheel_force_n",
]
