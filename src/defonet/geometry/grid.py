"""The voxel grid every part of defonet agrees on.

Axes: x along the span (or the first horizontal axis), y across, z up. Arrays are indexed
`[ix, iy, iz]`. Voxel `(i, j, k)` covers `origin_m + (i, j, k) * pitch_m` to
`origin_m + (i + 1, j + 1, k + 1) * pitch_m`; its centre sits half a pitch inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from defonet.errors import UserError

#: Beyond this a grid's float arrays pass half a gigabyte each: a typo, not a grid.
MAX_RESOLUTION = 512
#: A grid lies within this distance of the world origin on every axis, with voxels of at least
#: PITCH_MIN_M: any point's voxel coordinate in that range stays below 2^53 (exact in float64,
#: safe to cast to int64), so finite numbers never overflow into a voxel index.
MAX_GRID_COORD_M = 1e6
PITCH_MIN_M = 1e-9


@dataclass(frozen=True)
class GridSpec:
    resolution: int
    origin_m: tuple[float, float, float]
    pitch_m: float

    def __post_init__(self) -> None:
        try:
            resolution = int(self.resolution)
            pitch_m = float(self.pitch_m)
            origin_m = tuple(float(v) for v in self.origin_m)
        except (TypeError, ValueError, OverflowError):
            raise UserError(f"grid must be numbers: resolution {self.resolution!r}, pitch_m "
                            f"{self.pitch_m!r}, origin_m {self.origin_m!r}") from None
        if resolution != self.resolution or not 2 <= resolution <= MAX_RESOLUTION:
            raise UserError(f"grid.resolution must be an integer in [2, {MAX_RESOLUTION}], "
                            f"got {self.resolution!r}")
        if not (pitch_m > 0 and math.isfinite(pitch_m)):
            raise UserError(f"grid.pitch_m must be positive and finite, got {self.pitch_m!r}")
        if not PITCH_MIN_M <= pitch_m <= 2 * MAX_GRID_COORD_M / resolution:
            raise UserError(f"grid.pitch_m must be in [{PITCH_MIN_M:g}, "
                            f"{2 * MAX_GRID_COORD_M / resolution:g}] m at resolution "
                            f"{resolution}, got {self.pitch_m!r}")
        if len(origin_m) != 3 or not all(math.isfinite(v) for v in origin_m):
            raise UserError(f"grid.origin_m must be 3 finite values, got {self.origin_m!r}")
        extent_m = resolution * pitch_m
        if not all(-MAX_GRID_COORD_M <= v and v + extent_m <= MAX_GRID_COORD_M
                   for v in origin_m):
            raise UserError(f"grid.origin_m {list(origin_m)} puts the grid ({extent_m:g} m a "
                            f"side) outside [{-MAX_GRID_COORD_M:g}, {MAX_GRID_COORD_M:g}] m")
        object.__setattr__(self, "resolution", resolution)
        object.__setattr__(self, "origin_m", origin_m)
        object.__setattr__(self, "pitch_m", pitch_m)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.resolution,) * 3

    @property
    def extent_m(self) -> float:
        return self.resolution * self.pitch_m

    @property
    def upper_m(self) -> np.ndarray:
        return np.asarray(self.origin_m) + self.extent_m

    def centres_m(self, axis: int) -> np.ndarray:
        """Voxel-centre coordinates along one axis (metres)."""
        return self.origin_m[axis] + (np.arange(self.resolution) + 0.5) * self.pitch_m

    def to_voxel(self, points_m: np.ndarray) -> np.ndarray:
        """Continuous voxel coordinates: voxel i spans [i, i + 1)."""
        return (np.asarray(points_m, dtype=float) - np.asarray(self.origin_m)) / self.pitch_m

    def to_metres(self, voxel_coords: np.ndarray) -> np.ndarray:
        return np.asarray(self.origin_m) + np.asarray(voxel_coords, dtype=float) * self.pitch_m

    def contains(self, lower_m, upper_m) -> bool:
        """Whether the axis-aligned box [lower_m, upper_m] lies inside the grid."""
        lo = np.asarray(lower_m, dtype=float)
        hi = np.asarray(upper_m, dtype=float)
        return bool(np.all(lo >= np.asarray(self.origin_m)) and np.all(hi <= self.upper_m))

    def to_dict(self) -> dict:
        return {"resolution": self.resolution, "origin_m": list(self.origin_m), "pitch_m": self.pitch_m}

    @classmethod
    def from_dict(cls, data: dict) -> GridSpec:
        try:
            return cls(int(data["resolution"]), tuple(data["origin_m"]), float(data["pitch_m"]))
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise UserError(f"grid spec is malformed: {exc!r}") from None

    @classmethod
    def enclosing(cls, lower_m, upper_m, resolution: int, margin_voxels: float = 2.0) -> GridSpec:
        """A cubic grid centred on a box, with `margin_voxels` of free space on its longest side."""
        lo = np.asarray(lower_m, dtype=float)
        hi = np.asarray(upper_m, dtype=float)
        longest = float(np.max(hi - lo))
        pitch = longest / (resolution - 2 * margin_voxels)
        centre = (lo + hi) / 2
        origin = centre - pitch * resolution / 2
        return cls(resolution, tuple(origin), pitch)
