"""Pinhole depth camera: intrinsics (pixels) and pose (world_from_camera, 4 × 4).

Camera frame as in OpenCV: x right, y down, z forward (the optical axis). A pixel (u, v) with
integer coordinates sees the ray through (u − cx)/fx, (v − cy)/fy, 1. Depth images hold the
z-distance along the optical axis (what a Kinect reports), not the range along the ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defonet.errors import ConfigError
from defonet.filekinds import load_user_yaml

#: Kinect v1 depth intrinsics at 640 × 480 (the usual calibration, fx ≈ fy ≈ 525 px).
KINECT_FOCAL_PX_AT_640 = 525.0
KINECT_WIDTH_PX = 640
KINECT_HEIGHT_PX = 480
#: Beyond any depth sensor's frame: a bigger image side is a typo (and an array of terabytes).
MAX_IMAGE_SIDE_PX = 16_384
#: Focal lengths a real lens gives on such a frame (0.01 px: a field of view near 180°). Inside
#: this range, and with the principal point near the image, a pixel's ray (u − cx)/fx stays a
#: modest number: no overflow to infinity on back-projection.
FOCAL_RANGE_PX = (0.01, 1e7)


def look_at_world_from_camera(position_m, target_m, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose of a camera at `position_m` looking at `target_m` with image 'up' towards `up`."""
    position = np.asarray(position_m, dtype=float)
    forward = np.asarray(target_m, dtype=float) - position
    if not np.linalg.norm(forward) > 0:
        raise ConfigError("camera position_m and target_m coincide")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=float))
    if not np.linalg.norm(right) > 1e-9:
        raise ConfigError("camera up vector is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, position
    return pose


@dataclass(eq=False)
class PinholeCamera:
    width_px: int
    height_px: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            try:
                whole = int(value) == value
            except (TypeError, ValueError, OverflowError):
                whole = False
            if not whole or not 1 <= value <= MAX_IMAGE_SIDE_PX:
                raise ConfigError(f"camera.{name} must be an integer in [1, "
                                  f"{MAX_IMAGE_SIDE_PX}] px, got {value!r}")
            setattr(self, name, int(value))
        for name in ("fx", "fy", "cx", "cy"):
            try:
                setattr(self, name, float(getattr(self, name)))
            except (TypeError, ValueError, OverflowError):
                raise ConfigError(f"camera.{name} must be a number, got "
                                  f"{getattr(self, name)!r}") from None
        low, high = FOCAL_RANGE_PX
        for name in ("fx", "fy"):
            if not low <= getattr(self, name) <= high:
                raise ConfigError(f"camera.{name} must be positive, in [{low:g}, {high:g}] px, "
                                  f"got {getattr(self, name)!r}")
        # The principal point may lie off the image, by at most one image side.
        for name, side in (("cx", self.width_px), ("cy", self.height_px)):
            if not -side <= getattr(self, name) <= 2 * side:
                raise ConfigError(f"camera.{name} must be in [{-side}, {2 * side}] px (within "
                                  f"one image side of the image), got {getattr(self, name)!r}")
        pose = np.asarray(self.world_from_camera, dtype=float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ConfigError("camera.world_from_camera must be a finite 4x4 matrix")
        rotation = pose[:3, :3]
        if (
            not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) < 0
            or not np.allclose(pose[3], [0, 0, 0, 1])
        ):
            raise ConfigError(
                "camera.world_from_camera must be a rigid transform (rotation + translation)"
            )
        self.world_from_camera = pose

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def kinect(
        cls,
        position_m,
        target_m,
        up=(0.0, 0.0, 1.0),
        width_px: int = KINECT_WIDTH_PX,
        height_px: int = KINECT_HEIGHT_PX,
    ) -> PinholeCamera:
        """Kinect-v1-like intrinsics, scaled to `width_px` (e.g. 160 × 120 = 4× subsampled)."""
        scale = width_px / KINECT_WIDTH_PX
        return cls(
            width_px,
            height_px,
            KINECT_FOCAL_PX_AT_640 * scale,
            KINECT_FOCAL_PX_AT_640 * scale,
            (width_px - 1) / 2.0,
            (height_px - 1) / 2.0,
            look_at_world_from_camera(position_m, target_m, up),
        )

    @classmethod
    def kinect_framing(
        cls,
        lower_m,
        upper_m,
        view: str = "side",
        elevation_deg: float = 45.0,
        width_px: int = 160,
        height_px: int = 120,
        margin: float = 1.1,
    ) -> PinholeCamera:
        """A Kinect placed so the box [lower_m, upper_m] fills the view.

        `view="side"`: from the −y side (across the span, as in the paper's bridge experiment),
        raised by `elevation_deg` so the top face is visible; `view="top"`: straight down, image
        x along world x (the foam's top-down view). The camera distance fits the box's bounding
        sphere (times `margin`) into the narrower field of view.
        """
        lower, upper = np.asarray(lower_m, dtype=float), np.asarray(upper_m, dtype=float)
        if lower.shape != (3,) or upper.shape != (3,) or np.any(upper <= lower):
            raise ConfigError(f"camera framing box must have lower < upper, got {lower}, {upper}")
        centre = (lower + upper) / 2
        radius = np.linalg.norm(upper - lower) / 2 * margin
        probe = cls.kinect(
            (0.0, 0.0, 1.0),
            (0.0, 0.0, 0.0),
            up=(0.0, 1.0, 0.0),
            width_px=width_px,
            height_px=height_px,
        )
        half_fov = min(np.arctan(width_px / 2 / probe.fx), np.arctan(height_px / 2 / probe.fy))
        distance = radius / np.sin(half_fov)
        if view == "top":
            return cls.kinect(
                centre + [0.0, 0.0, distance],
                centre,
                up=(0.0, 1.0, 0.0),
                width_px=width_px,
                height_px=height_px,
            )
        if view != "side":
            raise ConfigError(f"camera view must be 'side' or 'top', got {view!r}")
        if not 0.0 <= elevation_deg < 90.0:
            raise ConfigError(f"camera elevation_deg must be in [0, 90), got {elevation_deg!r}")
        elevation = np.radians(elevation_deg)
        direction = np.array([0.0, -np.cos(elevation), np.sin(elevation)])
        return cls.kinect(
            centre + distance * direction, centre, width_px=width_px, height_px=height_px
        )

    def resized(self, width_px: int, height_px: int) -> PinholeCamera:
        """The same camera with its image resampled to another size (intrinsics scaled)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return PinholeCamera(
            width_px,
            height_px,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.world_from_camera.copy(),
        )

    # -- geometry ----------------------------------------------------------------------------
    @property
    def position_m(self) -> np.ndarray:
        return self.world_from_camera[:3, 3].copy()

    @property
    def camera_from_world(self) -> np.ndarray:
        rotation, translation = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        inverse = np.eye(4)
        inverse[:3, :3] = rotation.T
        inverse[:3, 3] = -rotation.T @ translation
        return inverse

    def to_camera(self, points_m: np.ndarray) -> np.ndarray:
        pose = self.camera_from_world
        return np.asarray(points_m, dtype=float) @ pose[:3, :3].T + pose[:3, 3]

    def to_world(self, points_cam_m: np.ndarray) -> np.ndarray:
        pose = self.world_from_camera
        return np.asarray(points_cam_m, dtype=float) @ pose[:3, :3].T + pose[:3, 3]

    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates (u, v) of camera-frame points (z > 0)."""
        p = np.asarray(points_cam_m, dtype=float)
        return np.stack(
            [self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1
        )

    # -- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "width_px": self.width_px,
            "height_px": self.height_px,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "world_from_camera": self.world_from_camera.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> PinholeCamera:
        """From `to_dict()` output, or intrinsics plus a look-at pose (position_m, target_m, up).

        Missing intrinsics default to the Kinect's, scaled to `width_px` (default 640 × 480).
        """
        from omegaconf import OmegaConf

        if OmegaConf.is_config(data):
            data = OmegaConf.to_container(data, resolve=True)
        if not isinstance(data, dict):
            raise ConfigError(f"camera must be a mapping, got {type(data).__name__}")
        known = {
            "width_px",
            "height_px",
            "fx",
            "fy",
            "cx",
            "cy",
            "world_from_camera",
            "position_m",
            "target_m",
            "up",
        }
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"camera has unknown field(s) {unknown}; known: {sorted(known)}")
        try:
            width = int(data.get("width_px", KINECT_WIDTH_PX))
            height = int(data.get("height_px", KINECT_HEIGHT_PX))
            scale = width / KINECT_WIDTH_PX
            fx = float(data.get("fx", KINECT_FOCAL_PX_AT_640 * scale))
            fy = float(data.get("fy", fx))
            cx = float(data.get("cx", (width - 1) / 2.0))
            cy = float(data.get("cy", (height - 1) / 2.0))
        except (TypeError, ValueError, OverflowError) as exc:
            raise ConfigError(f"camera intrinsics are malformed: {exc}") from None
        if "world_from_camera" in data:
            try:
                pose = np.asarray(data["world_from_camera"], dtype=float)
            except (TypeError, ValueError, OverflowError):
                raise ConfigError("camera.world_from_camera must be a finite 4x4 matrix of "
                                  "numbers") from None
        elif "position_m" in data and "target_m" in data:
            pose = look_at_world_from_camera(
                _vector(data, "position_m"),
                _vector(data, "target_m"),
                _vector(data, "up") if "up" in data else (0.0, 0.0, 1.0),
            )
        else:
            raise ConfigError("camera needs world_from_camera (4x4) or position_m and target_m")
        return cls(width, height, fx, fy, cx, cy, pose)

    @classmethod
    def from_yaml(cls, path: str | Path) -> PinholeCamera:
        data = load_user_yaml(path, "camera file")
        if isinstance(data, dict) and isinstance(data.get("camera"), dict):
            data = data["camera"]
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None


def _vector(data: dict, name: str) -> np.ndarray:
    try:
        value = np.asarray(data[name], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"camera.{name} must be 3 numbers, got {data[name]!r}") from None
    if value.shape != (3,):
        raise ConfigError(f"camera.{name} must be 3 numbers, got {data[name]!r}")
    return value
