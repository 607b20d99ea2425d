"""Robot weight → forces on the body under it (Turtlebot 2 / Kobuki base).

Wheel shares and contact patches are our documented assumptions, not manufacturer figures:
the Kobuki base has two driven side wheels and two small castors (front and back). We take
each side wheel to carry 35 % of the weight and each castor 15 % (the battery and the Kinect
mast sit near the axle, over the driven wheels, which need the weight for traction; the
castors only keep the base level). The wheels' shapes (for the rigid-wheel contact on foam)
are in `physics.wheels`: a 76 mm × 20 mm tyre with 5 mm rounded edges, and a 50 mm ball for
each castor. The fixed contact patches below belong to the small-strain pressure-patch model
(`scenes.PressurePatchFoamScene`) only: in the contact model the patch is an output of the
solve.
"""

from __future__ import annotations

from defonet.errors import ConfigError

GRAVITY_M_S2 = 9.81
TURTLEBOT2_MASS_KG = 6.3
TURTLEBOT2_MAX_PAYLOAD_KG = 5.0
#: Paper §IV: the robot's ground clearance, the safety threshold for sag and sink.
TURTLEBOT2_CLEARANCE_M = 0.015

#: Share of the robot's weight on ONE wheel of each kind (2 side + 2 castors = 1.0).
WHEEL_LOAD_SHARE = {"side": 0.35, "castor": 0.15}
#: Contact patch of one wheel: (along the direction of travel, across) in metres.
WHEEL_CONTACT_PATCH_M = {"side": (0.04, 0.02), "castor": (0.015, 0.015)}
#: On a bridge the robot's side-wheel axle line spreads the load across the board: the two
#: side wheels sit 0.23 m apart, so the default bridge patch is a 4 cm × 23 cm strip.
ROBOT_AXLE_PATCH_M = (0.04, 0.23)


def robot_weight_n(payload_kg: float, robot_mass_kg: float = TURTLEBOT2_MASS_KG) -> float:
    """Total weight of robot plus payload (N)."""
    if payload_kg < 0:
        raise ConfigError(f"payload_kg must be >= 0, got {payload_kg!r}")
    if not robot_mass_kg > 0:
        raise ConfigError(f"robot_mass_kg must be positive, got {robot_mass_kg!r}")
    return (robot_mass_kg + payload_kg) * GRAVITY_M_S2


def wheel_force_n(wheel: str, payload_kg: float, robot_mass_kg: float = TURTLEBOT2_MASS_KG) -> float:
    """Force under one wheel of kind `wheel` ("castor" or "side")."""
    if wheel not in WHEEL_LOAD_SHARE:
        raise ConfigError(f"unknown wheel {wheel!r}; known wheels: {', '.join(WHEEL_LOAD_SHARE)}")
    return WHEEL_LOAD_SHARE[wheel] * robot_weight_n(payload_kg, robot_mass_kg)
