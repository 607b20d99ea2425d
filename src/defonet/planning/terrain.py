"""A 2-D grid map of the terrain a robot plans over (paper §IV-B).

The map is a rectangle of square cells; everything is hard floor unless a region says otherwise.
Regions are axis-aligned boxes in world metres (x, y) inside the map, later regions painted over
earlier ones:

```yaml
cell_m: 0.1                 # cell size
size_m: [5.0, 4.0]          # extent along x and y, from (0, 0)
speed_m_s: 0.3              # robot speed on hard floor
start_m: [0.5, 0.5]
goal_m: [4.5, 0.5]
regions:
  - {name: wall, kind: wall, box_m: [1.5, 1.0, 3.5, 2.5]}
  - {name: foam_board, kind: foam, box_m: [2.0, 0.0, 3.0, 1.0],
     material: pu_foam_soft, thickness_m: 0.05, speed_m_s: 0.2}
  - {name: plank, kind: bridge, box_m: [...], material: plywood, thickness_m: 0.006,
     width_m: 0.3,                 # the board's width if not its footprint's
     view: {depth: plank.png, camera: plank_camera.yaml, roi: [x0, y0, z0, x1, y1, z1]}}
```

A `view` (paths relative to the map file; the camera pose in the body's own frame) lets
`defonet route --checkpoint bridge=PATH` predict that region's deformation with a model.

Kinds: `floor` (rigid, traversable), `wall` (never traversable), `foam` and `bridge`
(deformable: traversable only if the predicted sink/deflection under the robot stays within the
ground clearance). A bridge spans along x unless `span_axis: y`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defonet.errors import UserError
from defonet.filekinds import load_user_yaml

REGION_KINDS = ("floor", "wall", "foam", "bridge")
DEFORMABLE_KINDS = ("foam", "bridge")


@dataclass(frozen=True)
class Region:
    name: str
    kind: str
    lower_m: tuple[float, float]
    upper_m: tuple[float, float]
    material: str | None = None
    thickness_m: float | None = None
    #: speed limit on this region (None: the map's floor speed)
    speed_m_s: float | None = None
    span_axis: str = "x"
    #: free-form extra parameters for a deformation model (e.g. width_m, load_position_m)
    params: dict = field(default_factory=dict)

    @property
    def deformable(self) -> bool:
        return self.kind in DEFORMABLE_KINDS

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.upper_m[0] - self.lower_m[0], self.upper_m[1] - self.lower_m[1])

    @property
    def span_m(self) -> float:
        """The bridge's free span: its extent along `span_axis`."""
        return self.size_m[0 if self.span_axis == "x" else 1]

    @property
    def width_m(self) -> float:
        return self.size_m[1 if self.span_axis == "x" else 0]


@dataclass(frozen=True)
class TerrainMap:
    cell_m: float
    shape: tuple[int, int]
    speed_m_s: float
    start_m: tuple[float, float]
    goal_m: tuple[float, float]
    regions: tuple[Region, ...]
    #: (nx, ny) int array: index into `regions` of the region painted last on each cell, -1 floor
    labels: np.ndarray

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.shape[0] * self.cell_m, self.shape[1] * self.cell_m)

    def cell_of(self, point_m) -> tuple[int, int]:
        """The cell containing a point (x, y) in metres."""
        x, y = (float(v) for v in point_m)
        # Compared before dividing: a huge x / cell_m is infinite, and int() of it a crash.
        (x_m, y_m) = self.size_m
        if not (0 <= x < x_m and 0 <= y < y_m):
            raise UserError(f"point ({x:g}, {y:g}) m lies outside the map: x must be in "
                            f"[0, {x_m:g}) m and y in [0, {y_m:g}) m")
        # min(): x just below the extent may round up to the next cell on division.
        return (min(int(math.floor(x / self.cell_m)), self.shape[0] - 1),
                min(int(math.floor(y / self.cell_m)), self.shape[1] - 1))

    def centre_m(self, cell) -> tuple[float, float]:
        return ((cell[0] + 0.5) * self.cell_m, (cell[1] + 0.5) * self.cell_m)

    def region_at(self, cell) -> Region | None:
        index = int(self.labels[cell[0], cell[1]])
        return None if index < 0 else self.regions[index]

    def region(self, name: str) -> Region:
        for region in self.regions:
            if region.name == name:
                return region
        raise UserError(f"map has no region named {name!r}; it has {[r.name for r in self.regions]}")


#: A 2 km square at 1 m cells, or a 20 m room at 1 cm: beyond this a map is a typo, not a map.
MAX_MAP_CELLS = 4_000_000
#: The longest side a map may have: far beyond any room or yard a robot plans over, and small
#: enough that no sum of cell lengths or travel times along a route can overflow.
MAX_MAP_SIDE_M = 100_000.0


def _pair(value, what: str) -> tuple[float, float]:
    try:
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise UserError(f"map: {what} must be two numbers, got {value!r}") from None
    if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
        raise UserError(f"map: {what} must be two finite numbers, got {value!r}")
    return pair


def _positive(value, what: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise UserError(f"map: {what} must be a number, got {value!r}") from None
    if not (math.isfinite(number) and number > 0):
        raise UserError(f"map: {what} must be positive, got {value!r}")
    return number


_REGION_KEYS = {"name", "kind", "box_m", "material", "thickness_m", "speed_m_s", "span_axis"}


def region_from_dict(data: dict, number: int, size_m: tuple[float, float]) -> Region:
    """One region of a map whose extent is `size_m` (its box must lie inside it)."""
    if not isinstance(data, dict):
        raise UserError(f"map: regions[{number}] must be a mapping, got {data!r}")
    name = str(data.get("name", f"region{number}"))
    kind = data.get("kind")
    if not isinstance(kind, str) or kind not in REGION_KINDS:
        raise UserError(f"map: region {name!r} has kind {kind!r}; expected one of {REGION_KINDS}")
    box = data.get("box_m")
    if not isinstance(box, (list, tuple)) or len(box) != 4:
        raise UserError(f"map: region {name!r} needs box_m: [x0, y0, x1, y1], got {box!r}")
    lower = _pair(box[:2], f"region {name!r} box_m")
    upper = _pair(box[2:], f"region {name!r} box_m")
    x_m, y_m = size_m
    if not all(0 <= x <= x_m and 0 <= y <= y_m for x, y in (lower, upper)):
        raise UserError(f"map: region {name!r} box_m {list(box)} leaves the map: x0 and x1 must "
                        f"be in [0, {x_m:g}] m, y0 and y1 in [0, {y_m:g}] m (size_m)")
    if not (upper[0] > lower[0] and upper[1] > lower[1]):
        raise UserError(f"map: region {name!r} box_m {list(box)} is empty (need x1 > x0, y1 > y0)")
    material = data.get("material")
    thickness = data.get("thickness_m")
    if kind in DEFORMABLE_KINDS:
        if not material:
            raise UserError(f"map: {kind} region {name!r} needs a material")
        thickness = _positive(thickness, f"region {name!r} thickness_m")
    speed = data.get("speed_m_s")
    span_axis = data.get("span_axis", "x")
    if span_axis not in ("x", "y"):
        raise UserError(f"map: region {name!r} span_axis must be 'x' or 'y', got {span_axis!r}")
    params = {k: v for k, v in data.items() if k not in _REGION_KEYS}
    return Region(
        name=name, kind=kind, lower_m=lower, upper_m=upper,
        material=None if material is None else str(material),
        thickness_m=None if thickness is None else float(thickness),
        speed_m_s=None if speed is None else _positive(speed, f"region {name!r} speed_m_s"),
        span_axis=span_axis, params=params,
    )


def paint_labels(shape: tuple[int, int], cell_m: float, regions) -> np.ndarray:
    """Cell labels: a cell belongs to a region when its centre lies inside the region's box."""
    labels = np.full(shape, -1, dtype=np.int32)
    x = (np.arange(shape[0]) + 0.5) * cell_m
    y = (np.arange(shape[1]) + 0.5) * cell_m
    for index, region in enumerate(regions):
        inside_x = (x >= region.lower_m[0]) & (x < region.upper_m[0])
        inside_y = (y >= region.lower_m[1]) & (y < region.upper_m[1])
        labels[np.ix_(inside_x, inside_y)] = index
    return labels


def terrain_from_dict(data: dict) -> TerrainMap:
    if not isinstance(data, dict):
        raise UserError(f"map must be a mapping, got {type(data).__name__}")
    for key in ("cell_m", "size_m", "start_m", "goal_m"):
        if key not in data:
            raise UserError(f"map: missing key {key!r}")
    size = _pair(data["size_m"], "size_m")
    if not all(0 < side <= MAX_MAP_SIDE_M for side in size):
        raise UserError(f"map: size_m {list(size)} must be two lengths in (0, "
                        f"{MAX_MAP_SIDE_M:,.0f}] m")
    cell_m = _positive(data["cell_m"], "cell_m")
    if cell_m > min(size):
        raise UserError(f"map: cell_m {cell_m:g} must be in (0, {min(size):g}] m, the shorter "
                        f"side of size_m {list(size)}")
    cells = (size[0] / cell_m, size[1] / cell_m)
    if not (math.isfinite(cells[0] * cells[1]) and cells[0] * cells[1] <= MAX_MAP_CELLS):
        raise UserError(f"map: size_m {list(size)} at cell_m {cell_m} is more than "
                        f"{MAX_MAP_CELLS:,} cells (a typo in size_m or cell_m?)")
    shape = (int(round(cells[0])), int(round(cells[1])))
    if min(shape) < 1:
        raise UserError(f"map: size_m {list(size)} is smaller than one {cell_m} m cell")
    listed = data.get("regions") or []
    if not isinstance(listed, list):
        raise UserError(f"map: regions must be a list of mappings, got {type(listed).__name__}")
    regions = tuple(region_from_dict(r, n, size) for n, r in enumerate(listed))
    names = [r.name for r in regions]
    if len(set(names)) != len(names):
        raise UserError(f"map: region names must be unique, got {names}")
    extent_m = (shape[0] * cell_m, shape[1] * cell_m)
    points = {what: _pair(data[what], what) for what in ("start_m", "goal_m")}
    for what, (x, y) in points.items():
        # Checked before any cell index is computed from it (x / cell_m can overflow).
        if not (0 <= x < extent_m[0] and 0 <= y < extent_m[1]):
            raise UserError(f"map: {what} {[x, y]} lies outside the map: x must be in "
                            f"[0, {extent_m[0]:g}) m and y in [0, {extent_m[1]:g}) m")
    terrain = TerrainMap(
        cell_m=cell_m, shape=shape, speed_m_s=_positive(data.get("speed_m_s", 0.3), "speed_m_s"),
        start_m=points["start_m"], goal_m=points["goal_m"],
        regions=regions, labels=paint_labels(shape, cell_m, regions),
    )
    for what, point in points.items():
        region = terrain.region_at(terrain.cell_of(point))
        if region is not None and region.kind == "wall":
            raise UserError(f"map: {what} {list(point)} lies inside wall {region.name!r}")
    return terrain


def load_terrain(path: str | Path) -> TerrainMap:
    """Read a map YAML (format in the module docstring)."""
    return terrain_from_dict(load_user_yaml(path, "map file"))
