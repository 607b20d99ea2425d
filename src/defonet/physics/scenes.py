"""The bodies we simulate: a simply supported plank bridge and a foam board under a wheel.

World frame (metres), shared by both scenes and by the voxel grids built around them:
- x along the span (bridge) or the block's length (foam); y across, centred on y = 0; z up.
- The body's TOP surface is at z = 0 before loading; the body occupies −thickness ≤ z ≤ 0.
- Bridge: the left support line is at x = 0, the right at x = length_m (the plank ends sit on
  the supports: `length_m` is the span), both along the bottom edges (z = −thickness).
  Left = pin (ux = uz = 0), right = roller (uz = 0); one point also holds uy = 0.
- Loads: downward uniform pressure over a rectangular patch on the top face, its centre at
  (load_position_m, load_offset_y_m); `force_n` is the patch's total force.
- `WheelOnFoamScene` (the foam dataset's scene) is a rigid wheel pressed into a foam board
  and lives in the wheel's own contact frame instead (see its docstring).
- `PressurePatchFoamScene` is a small-strain foam block under a fixed wheel-sized pressure
  patch (its sink is exactly proportional to force): no dataset simulates it; it stays as the
  linear reference that tests/test_physics_foam.py checks against Boussinesq's estimate. Its
  block covers 0 ≤ x ≤ length_m and rests bonded on a rigid floor at z = −thickness.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from defonet.errors import ConfigError
from defonet.physics.loads import ROBOT_AXLE_PATCH_M, WHEEL_CONTACT_PATCH_M
from defonet.physics.materials import Material, get_material
from defonet.physics.mesh import axis_with_breaks, graded_axis


def _positive(scene: str, **values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, (int, float, np.floating)) and value > 0):
            raise ConfigError(f"{scene}.{name} must be positive, got {value!r}")


def _patch_inside(scene: str, load_position_m, load_offset_y_m, patch, length_m, width_m):
    along, across = patch
    x0, x1 = load_position_m - along / 2, load_position_m + along / 2
    y0, y1 = load_offset_y_m - across / 2, load_offset_y_m + across / 2
    tol = 1e-9
    if x0 < -tol or x1 > length_m + tol:
        raise ConfigError(
            f"{scene}.load_position_m={load_position_m!r}: the {along} m load patch must lie "
            f"inside 0..{length_m} m"
        )
    if y0 < -width_m / 2 - tol or y1 > width_m / 2 + tol:
        raise ConfigError(
            f"{scene}.load_patch_m={tuple(patch)!r}: the patch must fit across the "
            f"{width_m} m width"
        )


def box_mesh(lower, upper) -> trimesh.Trimesh:
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    transform = np.eye(4)
    transform[:3, 3] = (lower + upper) / 2
    return trimesh.creation.box(extents=upper - lower, transform=transform)


@dataclass(frozen=True)
class _LoadedBox:
    """What both scenes share: a box body in the world frame (x from 0 along the span, y centred,
    top face at z = 0) and a rectangular load patch centred at (load_position_m,
    load_offset_y_m). Subclasses add the patch and their own fields."""

    length_m: float
    width_m: float
    thickness_m: float
    material: Material | str
    force_n: float
    load_position_m: float

    def _check_load(self, scene: str) -> None:
        if self.force_n < 0:
            raise ConfigError(f"{scene}.force_n must be >= 0, got {self.force_n!r}")
        if len(self.load_patch_m) != 2 or min(self.load_patch_m) <= 0:
            raise ConfigError(f"{scene}.load_patch_m must be two positive sizes, got "
                              f"{self.load_patch_m!r}")
        _patch_inside(scene, self.load_position_m, self.load_offset_y_m, self.load_patch_m,
                      self.length_m, self.width_m)

    def bounds_m(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([0.0, -self.width_m / 2, -self.thickness_m]),
                np.array([self.length_m, self.width_m / 2, 0.0]))

    def undeformed_mesh(self) -> trimesh.Trimesh:
        return box_mesh(*self.bounds_m())

    def view_target_m(self) -> np.ndarray:
        """What a depth camera looks at: the centre of the top face."""
        lower, upper = self.bounds_m()
        return np.array([(lower[0] + upper[0]) / 2, (lower[1] + upper[1]) / 2, upper[2]])

    def patch_bounds_m(self) -> tuple[float, float, float, float]:
        along, across = self.load_patch_m
        return (self.load_position_m - along / 2, self.load_position_m + along / 2,
                self.load_offset_y_m - across / 2, self.load_offset_y_m + across / 2)


@dataclass(frozen=True)
class BridgeScene(_LoadedBox):
    load_patch_m: tuple[float, float] = ROBOT_AXLE_PATCH_M
    load_offset_y_m: float = 0.0
    #: mesh: elements along the span (None → max(20, ⌈L / 5 cm⌉)), across, through thickness
    elements_along: int | None = None
    elements_across: int = 6
    elements_through: int = 1
    kind: str = field(default="bridge", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "material", get_material(self.material))
        object.__setattr__(self, "load_patch_m", tuple(float(v) for v in self.load_patch_m))
        _positive("bridge", length_m=self.length_m, width_m=self.width_m,
                  thickness_m=self.thickness_m)
        self._check_load("bridge")

    @property
    def second_moment_m4(self) -> float:
        return self.width_m * self.thickness_m**3 / 12.0

    def mesh_axes_m(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x0, x1, y0, y1 = self.patch_bounds_m()
        # ~20 quadratic elements resolve a span's bending to 0.3 % (docs/physics.md); longer spans
        # keep elements under 5 cm so the 4 cm load patch stays resolved.
        n_along = self.elements_along or max(20, int(np.ceil(self.length_m / 0.05 - 1e-9)))
        # No mesh lines at the patch's ends along the span: the load is integrated exactly over
        # partly covered facets, so the mesh (and its factorisation) is the same for every load
        # position. Across, the patch edges are fixed for a dataset and become mesh lines.
        x = np.linspace(0.0, self.length_m, n_along + 1)
        y = axis_with_breaks(-self.width_m / 2, self.width_m / 2,
                             self.width_m / self.elements_across, (y0, y1))
        z = np.linspace(-self.thickness_m, 0.0, self.elements_through + 1)
        return x, y, z


@dataclass(frozen=True)
class PressurePatchFoamScene(_LoadedBox):
    """Small-strain (Hooke) foam block under a uniform pressure on a fixed wheel-sized patch.

    Not the foam dataset's physics (that is `WheelOnFoamScene`): a linear reference whose sink
    scales exactly with force / modulus, checked against Steinbrenner's layered Boussinesq
    estimate (tests/test_physics_foam.py, benchmarks/bench_fem.py)."""

    wheel: str = "side"
    load_patch_m: tuple[float, float] | None = None  # None → the wheel's contact patch
    load_offset_y_m: float = 0.0
    #: mesh: element size under the patch and far away, and the growth ratio between them
    fine_step_m: float | None = None  # None → a quarter of the patch's shorter side
    coarse_step_m: float = 0.04
    growth: float = 1.4
    kind: str = field(default="foam", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "material", get_material(self.material))
        if self.wheel not in WHEEL_CONTACT_PATCH_M:
            raise ConfigError(f"foam.wheel must be one of {sorted(WHEEL_CONTACT_PATCH_M)}, "
                              f"got {self.wheel!r}")
        patch = self.load_patch_m or WHEEL_CONTACT_PATCH_M[self.wheel]
        object.__setattr__(self, "load_patch_m", tuple(float(v) for v in patch))
        if self.fine_step_m is None:
            object.__setattr__(self, "fine_step_m", min(self.load_patch_m) / 4)
        _positive("foam", length_m=self.length_m, width_m=self.width_m,
                  thickness_m=self.thickness_m, fine_step_m=self.fine_step_m,
                  coarse_step_m=self.coarse_step_m)
        self._check_load("foam")

    def mesh_axes_m(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x0, x1, y0, y1 = self.patch_bounds_m()
        # The fine zone reaches half a patch beyond the patch, where strains are largest.
        reach = max(self.load_patch_m) / 2
        x = graded_axis(0.0, self.length_m, x0 - reach, x1 + reach, self.fine_step_m,
                        self.coarse_step_m, self.growth, (x0, x1))
        y = graded_axis(-self.width_m / 2, self.width_m / 2, y0 - reach, y1 + reach,
                        self.fine_step_m, self.coarse_step_m, self.growth, (y0, y1))
        z = graded_axis(-self.thickness_m, 0.0, -reach, 0.0, self.fine_step_m,
                        self.coarse_step_m, self.growth)
        return x, y, z


@dataclass(frozen=True)
class WheelOnFoamScene:
    """One rigid wheel of the robot on a foam board, in the wheel's contact frame.

    Paper §IV-B predicts "the deformation around the point of contact of each wheel
    separately", so this scene (its FEM block, its voxel grid, its depth view) is centred on
    the contact point: the wheel's lowest point touches the board's top at the origin, x along
    the board's length (the direction of travel), y across, z up; the board covers
    −contact_x_m ≤ x ≤ board_length_m − contact_x_m and |y| ≤ board_width_m / 2 (the wheel on
    the board's centre line) and rests bonded on a rigid floor at z = −thickness_m.

    Only a block of half-size `window_m` around the contact is simulated: the dent decays
    within a few contact lengths, so the board beyond adds cost, not accuracy. Where the window
    cuts the board the cut faces are rollers (the board continues); where the board's real edge
    is nearer, that face is free. `physics_model` picks the law: "hyperelastic" (Ogden–Storåkers
    hyperfoam, finite strain) or "linear" (small-strain Hooke's law), both with the same
    frictionless rigid-wheel contact (`physics.contact`).
    """

    board_length_m: float
    board_width_m: float
    thickness_m: float
    material: Material | str
    wheel: str
    force_n: float
    contact_x_m: float
    physics_model: str = "hyperelastic"
    window_m: float = 0.09
    #: mesh: element size at the contact and far away, the growth between, the fine depth
    #: (conf/dataset/foam.yaml `fem` says why these)
    fine_step_m: float = 0.005
    coarse_step_m: float = 0.02
    growth: float = 1.4
    fine_depth_m: float = 0.025
    kind: str = field(default="foam", init=False)

    def __post_init__(self) -> None:
        from defonet.physics.hyperelastic import material_law
        from defonet.physics.wheels import get_wheel

        object.__setattr__(self, "material", get_material(self.material))
        wheel = get_wheel(self.wheel)
        material_law(self.material, self.physics_model)  # a known model the material suits
        _positive("foam", board_length_m=self.board_length_m, board_width_m=self.board_width_m,
                  thickness_m=self.thickness_m, window_m=self.window_m,
                  fine_step_m=self.fine_step_m, coarse_step_m=self.coarse_step_m,
                  fine_depth_m=self.fine_depth_m)
        if not self.force_n > 0:
            raise ConfigError(f"foam.force_n must be positive, got {self.force_n!r}")
        along, across = wheel.footprint_half_m
        if not along <= self.contact_x_m <= self.board_length_m - along:
            raise ConfigError(
                f"foam.contact_x_m={self.contact_x_m!r}: the {self.wheel} wheel "
                f"({2 * along * 100:.1f} cm long) misses the {self.board_length_m} m board; "
                f"its contact must lie within {along:.4g}..{self.board_length_m - along:.4g} m")
        if across > self.board_width_m / 2:
            raise ConfigError(f"foam.board_width_m={self.board_width_m!r} is narrower than the "
                              f"{self.wheel} wheel")
        if self.window_m < 2 * along:
            raise ConfigError(f"foam.window_m={self.window_m!r} must be at least twice the "
                              f"wheel's half-length ({along} m)")

    @property
    def load_position_m(self) -> float:
        """Where along the board the wheel stands (the bridge's load position, for foam)."""
        return float(self.contact_x_m)

    @property
    def edge_distance_m(self) -> float:
        """Distance from the contact point to the nearer end of the board (along x)."""
        return float(min(self.contact_x_m, self.board_length_m - self.contact_x_m))

    def block(self):
        """The simulated half block (`physics.contact.Block`)."""
        from defonet.physics.contact import Block

        x_lo = max(-self.contact_x_m, -self.window_m)
        x_hi = min(self.board_length_m - self.contact_x_m, self.window_m)
        y_hi = min(self.board_width_m / 2, self.window_m)
        free = (x_lo > -self.window_m, x_hi < self.window_m, y_hi < self.window_m)
        return Block((x_lo, x_hi), y_hi, self.thickness_m, free)

    def bounds_m(self) -> tuple[np.ndarray, np.ndarray]:
        block = self.block()
        return (np.array([block.x_m[0], -block.y_max_m, -self.thickness_m]),
                np.array([block.x_m[1], block.y_max_m, 0.0]))

    def undeformed_mesh(self) -> trimesh.Trimesh:
        return box_mesh(*self.bounds_m())

    def view_target_m(self) -> np.ndarray:
        """What a depth camera looks at: the contact point."""
        return np.zeros(3)
