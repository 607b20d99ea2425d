"""defonet.physics: materials, robot loads, scenes and the FEM solvers.

World frame: x along the span, y across (centred), z up, the body's top face at z = 0
(see `defonet.physics.scenes`).

The names below load on first use (PEP 562): `defonet.physics.loads` (the robot's constants,
which the predictor and the CLI need) must not pull in the FEM stack (scikit-fem, trimesh:
~1.6 s of imports on a 2-core CPU) through this package's own import.
"""

from __future__ import annotations

import importlib

_HOMES = {
    "patch_load_deflection_m": "beam", "rectangular_second_moment_m4": "beam",
    "simply_supported_deflection_m": "beam",
    "Solution": "fem", "solve": "fem",
    "layered_centre_sink_m": "indentation",
    "GRAVITY_M_S2": "loads", "ROBOT_AXLE_PATCH_M": "loads", "TURTLEBOT2_CLEARANCE_M": "loads",
    "TURTLEBOT2_MASS_KG": "loads", "WHEEL_CONTACT_PATCH_M": "loads", "WHEEL_LOAD_SHARE": "loads",
    "robot_weight_n": "loads", "wheel_force_n": "loads",
    "MATERIALS": "materials", "Material": "materials", "get_material": "materials",
    "BridgeScene": "scenes", "FoamScene": "scenes",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'defonet.physics' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"defonet.physics.{_HOMES[name]}"), name)
    globals()[name] = value  # later lookups skip this hook
    return value


def __dir__() -> list[str]:
    return __all__
