"""Rigid wheels of the robot, as the height of their lower surface above its lowest point.

A wheel pressed into foam is a rigid body: the contact solver (`physics.contact`) only needs,
for each point (x, y) of the top face, how far above the wheel's lowest point the wheel's
lower surface lies there, `gap_m(x, y)` (∞ outside the wheel's footprint). x is the direction
of travel, y across it; the lowest point is at x = y = 0.

Shapes are our documented assumptions for a Turtlebot 2 (Kobuki base), beside the wheel load
shares in `physics.loads`:
* side wheel: a rubber tyre of 76 mm diameter and 20 mm width, its edges rounded with a 5 mm
  radius (a sharp-edged cylinder would put a strain singularity under its rim);
* castor: a ball of 50 mm diameter. (Kobuki's castors are small sprung wheels; a ball of that
  size has the same contact length along x, and is rotationally symmetric, so one model serves
  every heading.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from defonet.errors import ConfigError


@dataclass(frozen=True)
class Ball:
    radius_m: float
    kind: str = "ball"

    def __post_init__(self) -> None:
        if not self.radius_m > 0:
            raise ConfigError(f"ball wheel radius_m must be positive, got {self.radius_m!r}")

    @property
    def footprint_half_m(self) -> tuple[float, float]:
        return self.radius_m, self.radius_m

    def gap_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        r2 = np.asarray(x_m) ** 2 + np.asarray(y_m) ** 2
        with np.errstate(invalid="ignore"):
            gap = self.radius_m - np.sqrt(self.radius_m**2 - r2)
        return np.where(r2 < self.radius_m**2, gap, np.inf)

    edge_y_m: float | None = None

    @property
    def max_sink_m(self) -> float:
        """Deepest sink the vertical contact gap describes: past the equator the foam would
        wrap the ball, which a vertical gap cannot represent."""
        return self.radius_m


@dataclass(frozen=True)
class Tyre:
    """A cylinder with its axis along y, edges rounded: the Minkowski sum of a core cylinder
    (radius R − ρ, width w − 2ρ) and a ball of radius ρ."""

    radius_m: float
    width_m: float
    edge_radius_m: float
    kind: str = "tyre"

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.width_m > 0 and self.edge_radius_m >= 0):
            raise ConfigError(f"tyre dimensions must be positive: {self!r}")
        if 2 * self.edge_radius_m > self.width_m or self.edge_radius_m > self.radius_m:
            raise ConfigError(f"tyre edge_radius_m {self.edge_radius_m} is too large for a "
                              f"{self.width_m} m wide, {self.radius_m} m radius tyre")

    @property
    def footprint_half_m(self) -> tuple[float, float]:
        return self.radius_m, self.width_m / 2

    def gap_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        rho = self.edge_radius_m
        core_half = self.width_m / 2 - rho
        beyond = np.maximum(np.abs(np.asarray(y_m)) - core_half, 0.0)
        with np.errstate(invalid="ignore"):
            # The slice of the tyre at this y is a disc of radius (R − ρ) + sqrt(ρ² − d²).
            radius = (self.radius_m - rho) + np.sqrt(rho**2 - beyond**2)
            gap = self.radius_m - np.sqrt(radius**2 - np.asarray(x_m) ** 2)
        inside = (beyond < rho) & (np.asarray(x_m) ** 2 < radius**2) if rho > 0 else (
            (beyond == 0) & (np.asarray(x_m) ** 2 < self.radius_m**2))
        return np.where(inside, np.nan_to_num(gap, nan=np.inf), np.inf)

    @property
    def edge_y_m(self) -> float | None:
        """The tyre's edge: a node line there at every mesh size keeps the contact width from
        jumping between nodes as the mesh is refined."""
        return self.width_m / 2

    @property
    def max_sink_m(self) -> float:
        """Past its rounded edge's depth the foam would wrap the tyre's side wall."""
        return self.radius_m


@dataclass(frozen=True)
class FlatPunch:
    """A rigid flat plate of half-sizes (along, across): uniaxial compression of a block."""

    half_length_m: float
    half_width_m: float
    kind: str = "flat"

    @property
    def footprint_half_m(self) -> tuple[float, float]:
        return self.half_length_m, self.half_width_m

    def gap_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        inside = ((np.abs(np.asarray(x_m)) <= self.half_length_m + 1e-12)
                  & (np.abs(np.asarray(y_m)) <= self.half_width_m + 1e-12))
        return np.where(inside, 0.0, np.inf)

    @property
    def edge_y_m(self) -> float | None:
        return self.half_width_m

    @property
    def max_sink_m(self) -> float:
        return np.inf


#: The Turtlebot 2's wheels (see the module docstring for the assumed dimensions).
WHEELS = {
    "side": Tyre(radius_m=0.038, width_m=0.020, edge_radius_m=0.005),
    "castor": Ball(radius_m=0.025),
}


def get_wheel(name: str):
    try:
        return WHEELS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown wheel {name!r}; known wheels: {', '.join(WHEELS)}") from None
