"""defonet.physics: materials, robot loads, the two scenes the datasets simulate, the solvers.

- `BridgeScene`: a plank on two supports under the robot's axle (the bridge dataset).
- `WheelOnFoamScene`: one rigid wheel pressed into a finite-strain hyperfoam board, in the
  wheel's contact frame (the foam dataset); `solve_wheel_path` solves a whole load path.
- `solve(scene)` → `Solution` for either.

World frame: x along the span, y across (centred), z up, the body's top face at z = 0
(see `defonet.physics.scenes`). The small-strain pressure-patch foam model that
`tests/test_physics_foam.py` checks against Boussinesq's estimate is not exported here: it is
`defonet.physics.scenes.PressurePatchFoamScene`, and no dataset simulates it.

The names below load on first use (PEP 562): `defonet.physics.loads` (the robot's constants,
which the predictor and the CLI need) must not pull in the FEM stack (scikit-fem, trimesh:
~1.6 s of imports on a 2-core CPU) through this package's own import.
"""

from __future__ import annotations

import importlib

_HOMES = {
    "patch_load_deflection_m": "beam", "rectangular_second_moment_m4": "beam",
    "simply_supported_deflection_m": "beam",
    "Solution": "fem", "solve": "fem", "solve_wheel_path": "fem",
    "layered_centre_sink_m": "indentation",
    "GRAVITY_M_S2": "loads", "ROBOT_AXLE_PATCH_M": "loads", "TURTLEBOT2_CLEARANCE_M": "loads",
    "TURTLEBOT2_MASS_KG": "loads", "WHEEL_CONTACT_PATCH_M": "loads", "WHEEL_LOAD_SHARE": "loads",
    "robot_weight_n": "loads", "wheel_force_n": "loads",
    "MATERIALS": "materials", "Material": "materials", "get_material": "materials",
    "BridgeScene": "scenes", "WheelOnFoamScene": "scenes",
    "WHEELS": "wheels", "get_wheel": "wheels",
}

__all__ = sorted(_HOMES)


#: Names a user may reach for that are not the scene the pipeline simulates: a pointer, not an
#: alias (the pressure-patch model's sink is proportional to force; the wheel's is not).
_NOT_EXPORTED = {
    "FoamScene": "the foam dataset's scene is defonet.physics.WheelOnFoamScene (a rigid wheel "
                 "on finite-strain foam); the small-strain pressure-patch model is "
                 "defonet.physics.scenes.PressurePatchFoamScene",
}


def __getattr__(name: str):
    if name in _NOT_EXPORTED:
        raise AttributeError(f"module 'defonet.physics' has no attribute {name!r}: "
                             f"{_NOT_EXPORTED[name]}")
    if name not in _HOMES:
        raise AttributeError(f"module 'defonet.physics' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"defonet.physics.{_HOMES[name]}"), name)
    globals()[name] = value  # later lookups skip this hook
    return value


def __dir__() -> list[str]:
    return __all__
