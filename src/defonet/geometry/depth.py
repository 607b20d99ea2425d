"""Depth images: synthetic rendering, Kinect-like noise, loading real images, back-projection.

One code path for synthetic and real depth (docs/architecture.md): a depth image in metres (NaN = no
measurement) plus a `PinholeCamera` → world points → points inside a region of interest → a
partial occupancy grid on the dataset's `GridSpec`. `partial_view_occupancy` renders a mesh and
then takes exactly the path a robot's depth image takes (`depth_to_occupancy`).

Synthetic views are rendered at the camera's own resolution; the dataset's views use a Kinect
subsampled 4× to 160 × 120 (the paper subsamples the depth image too), which keeps rendering at
a few milliseconds per view.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from defonet.errors import UserError
from defonet.filekinds import require_kind
from defonet.geometry.camera import PinholeCamera
from defonet.geometry.grid import GridSpec
from defonet.geometry.voxelize import rasterize_triangles

#: Points are pushed this fraction of a voxel along their ray, away from the camera: a surface
#: seen exactly on a voxel boundary then lands in the voxel behind it, which holds the body.
SURFACE_NUDGE_VOXELS = 1e-3
#: Triangles closer than this to the camera plane are not rendered (no near-plane clipping).
NEAR_PLANE_M = 1e-3
#: Default valid range of a loaded depth image (Kinect v1 reports ~0.4–8 m).
MIN_RANGE_M = 0.05
MAX_RANGE_M = 10.0


# ---------------------------------------------------------------------------------- rendering
def render_depth(mesh, camera: PinholeCamera) -> np.ndarray:
    """Z-depth (metres, float32 (H, W)) of the nearest surface per pixel; NaN where no hit.

    A z-buffer rasteriser: each triangle is projected and covers the pixel centres inside it
    (shared edges go to exactly one triangle); depth is interpolated perspective-correctly
    (1/z is linear in the image), which is exact for planar triangles.
    """
    vertices_cam = camera.to_camera(np.asarray(mesh.vertices, dtype=float))
    faces = np.asarray(mesh.faces, dtype=np.int64)
    in_front = np.all(vertices_cam[faces][:, :, 2] > NEAR_PLANE_M, axis=1)
    faces = faces[in_front]
    depth = np.full(camera.width_px * camera.height_px, np.inf)
    if len(faces):
        safe_z = np.where(vertices_cam[:, 2] > NEAR_PLANE_M, vertices_cam[:, 2], 1.0)
        pixels = camera.project(np.column_stack([vertices_cam[:, :2], safe_z]))
        hits = rasterize_triangles(pixels[faces], camera.width_px, camera.height_px)
        inverse_z = np.einsum("mk,mk->m", hits.weights, 1.0 / safe_z[faces[hits.triangle]])
        np.minimum.at(depth, hits.j * camera.width_px + hits.i, 1.0 / inverse_z)
    depth[~np.isfinite(depth)] = np.nan
    return depth.reshape(camera.height_px, camera.width_px).astype(np.float32)


# -------------------------------------------------------------------------------------- noise
@dataclass
class KinectNoise:
    """Kinect-v1-like depth noise, reproducible from `seed`.

    Axial noise: Gaussian with σ(z) = base_sigma_m + quadratic_sigma_per_m · z², the quadratic
    growth measured by Khoshelham & Elberink, "Accuracy and resolution of Kinect depth data for
    indoor mapping applications", Sensors 12(2):1437–1454, 2012 (σ ≈ 1.43 mm at 1 m, ~4 cm at
    5 m, i.e. 1.43e-3 · z²). Dropout: each valid pixel is lost (NaN) with `dropout_probability`.
    Depth is quantised to `quantisation_m` (the 16-bit PNG's 1 mm) when positive.
    `apply` draws from one generator seeded once, so a sequence of calls is reproducible.
    """

    seed: int = 0
    quadratic_sigma_per_m: float = 1.43e-3
    base_sigma_m: float = 0.0
    dropout_probability: float = 0.0
    quantisation_m: float = 0.0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.dropout_probability < 1.0:
            raise UserError(
                f"noise.dropout_probability must be in [0, 1), got {self.dropout_probability!r}"
            )
        if self.quadratic_sigma_per_m < 0 or self.base_sigma_m < 0 or self.quantisation_m < 0:
            raise UserError("noise sigmas and quantisation must be non-negative")
        self._rng = np.random.default_rng(self.seed)

    def sigma_m(self, depth_m: np.ndarray) -> np.ndarray:
        return self.base_sigma_m + self.quadratic_sigma_per_m * np.square(depth_m)

    def apply(self, depth_m: np.ndarray) -> np.ndarray:
        depth = np.asarray(depth_m, dtype=np.float64)
        valid = np.isfinite(depth)
        noisy = depth + self._rng.standard_normal(depth.shape) * self.sigma_m(
            np.where(valid, depth, 0.0)
        )
        if self.quantisation_m > 0:
            noisy = np.round(noisy / self.quantisation_m) * self.quantisation_m
        dropped = self._rng.random(depth.shape) < self.dropout_probability
        noisy[~valid | dropped | (noisy <= 0)] = np.nan
        return noisy.astype(np.float32)


# -------------------------------------------------------------------------------- file I/O
def load_depth_image(
    path: str | Path,
    camera: PinholeCamera | None = None,
    min_range_m: float = MIN_RANGE_M,
    max_range_m: float = MAX_RANGE_M,
) -> np.ndarray:
    """A depth image as float32 metres (H, W), invalid pixels NaN.

    `.png`: 16-bit grayscale in millimetres (0 = no measurement); `.npy`: float metres.
    Pixels that are 0, NaN/inf or outside [min_range_m, max_range_m] become NaN. A size other
    than `camera`'s, an 8-bit/colour PNG, a non-float .npy or an all-invalid image is a UserError.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"depth image not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".png":
        require_kind(path, ("png",), "depth image", "a PNG (16-bit millimetres)")
        depth = _read_png_mm(path).astype(np.float64) / 1000.0
    elif suffix == ".npy":
        require_kind(path, ("npy",), "depth image", "a NumPy .npy array (float metres)")
        depth = _read_npy_m(path)
    else:
        raise UserError(
            f"depth image {path}: unsupported extension {suffix!r} (use .png in mm or .npy in m)"
        )
    if camera is not None and depth.shape != (camera.height_px, camera.width_px):
        raise UserError(
            f"depth image {path} is {depth.shape[1]}x{depth.shape[0]} px, the camera is "
            f"{camera.width_px}x{camera.height_px} px"
        )
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0) & (depth >= min_range_m) & (depth <= max_range_m)
    if not valid.any():
        raise UserError(
            f"depth image {path} has no valid pixel in [{min_range_m}, {max_range_m}] m"
        )
    return np.where(valid, depth, np.nan).astype(np.float32)


#: 16 Mpx: four times a 1080p depth frame. A header claiming more is refused before decoding.
MAX_DEPTH_PIXELS = 4096 * 4096


def _read_png_mm(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as image:  # reads the header only
            mode, (width, height) = image.mode, image.size
            if width * height > MAX_DEPTH_PIXELS:
                raise UserError(f"depth image {path} claims {width}x{height} px, more than "
                                f"{MAX_DEPTH_PIXELS:,} pixels: refusing to decode it")
            pixels = np.asarray(image)
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - untrusted bytes: PIL
        # raises OSError, SyntaxError ("broken PNG"), ValueError, zlib and struct errors
        raise UserError(f"depth image {path} is not a readable PNG: {type(exc).__name__}: "
                        f"{' '.join(str(exc).split())[:200]}") from None
    if mode.startswith("I;16") and pixels.ndim == 2:
        return pixels.astype(np.uint16)
    if mode == "I" and pixels.ndim == 2 and pixels.min() >= 0 and pixels.max() <= 65535:
        return pixels.astype(np.uint16)
    raise UserError(
        f"depth image {path} is a {mode!r} PNG; expected 16-bit grayscale in millimetres"
    )


def _read_npy_m(path: Path) -> np.ndarray:
    try:
        depth = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - decoding untrusted bytes: header, EOF, pickle
        raise UserError(f"depth image {path} is not a readable .npy: "
                        f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}") from None
    if not isinstance(depth, np.ndarray):
        raise UserError(f"depth image {path} is an .npz archive, not one .npy array")
    if depth.ndim != 2:
        raise UserError(f"depth image {path} must be 2-D (H, W), got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise UserError(f"depth image {path} must hold float metres, got dtype {depth.dtype}")
    return depth.astype(np.float64)


def save_depth_png(path: str | Path, depth_m: np.ndarray) -> Path:
    """Write a depth image as a 16-bit PNG in millimetres (NaN → 0), atomically."""
    from PIL import Image

    path = Path(path)
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise UserError(f"depth image must be 2-D, got shape {depth.shape}")
    millimetres = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0)
    if millimetres.min() < 0 or millimetres.max() > 65535:
        raise UserError("depth values must lie in [0, 65.535] m to fit a 16-bit PNG in mm")
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(f".{path.name}.partial-{os.getpid()}")
    Image.fromarray(millimetres.astype(np.uint16)).save(staging, format="PNG")
    os.replace(staging, path)
    return path


# ------------------------------------------------------------------------ points and grids
def pixel_rays_cam(camera: PinholeCamera) -> np.ndarray:
    """Per pixel (H, W, 3), the camera-frame ray scaled to unit z (read-only, cached)."""
    return _pixel_rays(camera.width_px, camera.height_px, camera.fx, camera.fy, camera.cx,
                       camera.cy)[0]


@lru_cache(maxsize=8)
def _pixel_rays(width_px: int, height_px: int, fx: float, fy: float, cx: float, cy: float):
    """(rays (H, W, 3), their lengths (H, W)) of one set of intrinsics: a robot's camera
    never changes, and building them is most of a 640×480 back-projection's cost."""
    u, v = np.meshgrid(np.arange(width_px), np.arange(height_px))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(u.shape)], axis=-1)
    lengths = np.linalg.norm(rays, axis=-1)
    rays.flags.writeable = lengths.flags.writeable = False
    return rays, lengths


@dataclass(frozen=True, eq=False)
class _WorldRays:
    """One camera's pixel rays in the world frame: pixel p at z-depth z sees eye + z·rays[:, p]."""

    eye_m: np.ndarray  # (3,) the camera centre
    rays: np.ndarray  # (3, H·W) world-frame rays of unit camera z, one contiguous row per axis
    lengths: np.ndarray  # (H·W,) their lengths (a shift along the ray of s metres is s / length in z)


def _camera_key(camera: PinholeCamera) -> tuple:
    return (camera.width_px, camera.height_px, camera.fx, camera.fy, camera.cx, camera.cy,
            np.asarray(camera.world_from_camera, dtype=np.float64).tobytes())


@lru_cache(maxsize=4)
def _world_rays(key: tuple) -> _WorldRays:
    width_px, height_px, fx, fy, cx, cy, pose_bytes = key
    pose = np.frombuffer(pose_bytes, dtype=np.float64).reshape(4, 4)
    rays_cam, lengths = _pixel_rays(width_px, height_px, fx, fy, cx, cy)
    rays_cam = rays_cam.reshape(-1, 3)
    # Rotated axis by axis in one fixed order, elementwise (no BLAS): every caller that moves a
    # subset of pixels gets bit-identical points to one that moves them all.
    rays = np.stack([pose[a, 0] * rays_cam[:, 0] + pose[a, 1] * rays_cam[:, 1] + pose[a, 2]
                     for a in range(3)])
    for array in (rays, lengths):
        array.flags.writeable = False
    return _WorldRays(pose[:3, 3].copy(), rays, lengths.reshape(-1))


def _points_on_rays(view: _WorldRays, pixels: np.ndarray, z_m: np.ndarray,
                    depth_offset_m: float) -> np.ndarray:
    """(N, 3) world points of `pixels` at z-depths `z_m`, moved `depth_offset_m` along the ray."""
    if depth_offset_m:
        z_m = z_m + depth_offset_m / view.lengths[pixels]
    points = np.empty((len(pixels), 3))
    for axis in range(3):
        points[:, axis] = view.eye_m[axis] + z_m * view.rays[axis, pixels]
    return points


def _checked_depth(depth_m: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    depth = np.asarray(depth_m)
    if depth.shape != (camera.height_px, camera.width_px):
        raise UserError(
            f"depth image is {depth.shape[-1] if depth.ndim else '?'}x"
            f"{depth.shape[0] if depth.ndim else '?'} px, the camera is "
            f"{camera.width_px}x{camera.height_px} px"
        )
    return depth


def backproject(
    depth_m: np.ndarray, camera: PinholeCamera, depth_offset_m: float = 0.0
) -> np.ndarray:
    """World points (N, 3) of the valid pixels of a z-depth image (row-major pixel order).

    `depth_offset_m` moves every point along its ray (positive = away from the camera).
    """
    depth = np.asarray(_checked_depth(depth_m, camera), dtype=np.float64).reshape(-1)
    valid = np.flatnonzero(np.isfinite(depth) & (depth > 0))
    return _points_on_rays(_world_rays(_camera_key(camera)), valid, depth[valid], depth_offset_m)


#: The box a ray is tested against is the grid's, widened by this fraction of a voxel: far
#: beyond float rounding, so no point the exact voxel test would keep is culled.
GRID_CULL_MARGIN_VOXELS = 1e-2


@lru_cache(maxsize=4)
def _grid_depth_window(key: tuple, grid: GridSpec, depth_offset_m: float):
    """Per pixel (H·W,), the raw z-depths at which its nudged point lies in the grid's box
    (widened), as float32 (near, far); near = +inf, far = −inf where the ray misses the box.

    A slab test of every ray, once per camera, grid and nudge. The window starts above 0, so
    a depth inside it is a valid one (NaN compares false)."""
    view = _world_rays(key)
    margin_m = GRID_CULL_MARGIN_VOXELS * grid.pitch_m
    lower_m = np.asarray(grid.origin_m) - margin_m
    upper_m = np.asarray(grid.upper_m) + margin_m
    near = np.zeros(view.rays.shape[1])  # z > 0: in front of the camera
    far = np.full(view.rays.shape[1], np.inf)
    for axis in range(3):
        eye, ray = view.eye_m[axis], view.rays[axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            to_lower, to_upper = (lower_m[axis] - eye) / ray, (upper_m[axis] - eye) / ray
        parallel_inside = lower_m[axis] <= eye <= upper_m[axis]
        near = np.maximum(near, np.where(ray != 0, np.minimum(to_lower, to_upper),
                                         -np.inf if parallel_inside else np.inf))
        far = np.minimum(far, np.where(ray != 0, np.maximum(to_lower, to_upper),
                                       np.inf if parallel_inside else -np.inf))
    # the window is on the nudged depth z + offset / length; shift it back to the raw depth
    nudge_z_m = depth_offset_m / view.lengths
    crossing = near <= far
    tiny = np.finfo(np.float32).smallest_subnormal
    near_raw = np.where(crossing, np.maximum(near - nudge_z_m, tiny), np.inf).astype(np.float32)
    far_raw = np.where(crossing, far - nudge_z_m, -np.inf).astype(np.float32)
    for array in (near_raw, far_raw):
        array.flags.writeable = False
    return near_raw, far_raw


def grid_points_m(
    depth_m: np.ndarray, camera: PinholeCamera, grid: GridSpec, depth_offset_m: float = 0.0
) -> np.ndarray:
    """The points of `backproject` that can lie in `grid` (its box widened by a hundredth of a
    voxel), bit-identical to `backproject`'s. Each pixel's depth is compared with the depths at
    which its ray is inside the box (in float32: a depth of 1 m rounds by 0.06 µm, the widening
    is 22 µm on the finest grid we ship), and only the pixels kept are back-projected: a
    640×480 frame costs ~0.6 ms, and a floor or wall outside the grid costs nothing."""
    depth = _checked_depth(depth_m, camera).reshape(-1)
    key = _camera_key(camera)
    near, far = _grid_depth_window(key, grid, float(depth_offset_m))
    pixels = np.flatnonzero((depth >= near) & (depth <= far))
    return _points_on_rays(_world_rays(key), pixels, depth[pixels].astype(np.float64),
                           depth_offset_m)


def points_to_occupancy(
    points_m: np.ndarray, grid: GridSpec, roi_lower_m=None, roi_upper_m=None
) -> np.ndarray:
    """Bool grid marking the voxels that hold at least one point inside the ROI box.

    The ROI (world coordinates, both corners or neither) segments the body from its
    surroundings, as the paper assumes; points outside the grid are ignored. No point left →
    UserError (an empty ROI is a mistake, not an empty body).
    """
    points = np.asarray(points_m, dtype=float).reshape(-1, 3)
    if (roi_lower_m is None) != (roi_upper_m is None):
        raise UserError("roi needs both lower and upper corners")
    inside = np.ones(len(points), dtype=bool)
    if roi_lower_m is not None:
        lower = np.asarray(roi_lower_m, dtype=float)
        upper = np.asarray(roi_upper_m, dtype=float)
        if lower.shape != (3,) or upper.shape != (3,) or np.any(lower >= upper):
            raise UserError(
                f"roi must be two 3-D corners with lower < upper, got {lower} and {upper}"
            )
        inside = inside_box(points, lower, upper)
        if not inside.any():
            raise UserError(
                f"no depth point lies inside the roi {lower.tolist()}–{upper.tolist()} m "
                f"({len(points)} points in total)"
            )
    # Axis by axis (1-D loops, several times faster than broadcasting over the (N, 3) layout),
    # and no copy of the points the roi keeps; the flat index is exact in float64.
    flat = np.zeros(len(points))
    for axis in range(3):
        voxel = np.floor((points[:, axis] - grid.origin_m[axis]) / grid.pitch_m)
        inside &= (voxel >= 0) & (voxel < grid.resolution)
        flat = flat * grid.resolution + voxel
    if not inside.any():
        raise UserError(
            f"no depth point lies inside the voxel grid ({len(points)} points in total)"
        )
    occupancy = np.zeros(grid.shape, dtype=bool)
    occupancy.reshape(-1)[flat[inside].astype(np.int64)] = True
    return occupancy


def inside_box(points_m: np.ndarray, lower_m: np.ndarray, upper_m: np.ndarray) -> np.ndarray:
    """(N,) whether each point lies in the closed box, axis by axis (1-D loops)."""
    inside = np.ones(len(points_m), dtype=bool)
    for axis in range(3):
        column = points_m[:, axis]
        inside &= (column >= lower_m[axis]) & (column <= upper_m[axis])
    return inside


def points_in_box(points_m: np.ndarray, lower_m, upper_m) -> np.ndarray:
    """The points (N, 3) inside the closed box [lower_m, upper_m]."""
    inside = inside_box(points_m, np.asarray(lower_m, dtype=float), np.asarray(upper_m, dtype=float))
    return np.compress(inside, points_m, axis=0)  # ~8x faster than points_m[inside] on (N, 3)


def depth_to_occupancy(
    depth_m: np.ndarray, camera: PinholeCamera, grid: GridSpec, roi_lower_m=None, roi_upper_m=None
) -> np.ndarray:
    """A depth image (real or synthetic) → partial occupancy grid: THE input path of the model."""
    return grid_points_and_occupancy(depth_m, camera, grid, roi_lower_m, roi_upper_m)[1]


def grid_points_and_occupancy(
    depth_m: np.ndarray, camera: PinholeCamera, grid: GridSpec, roi_lower_m=None, roi_upper_m=None
) -> tuple[np.ndarray, np.ndarray]:
    """(`grid_points_m`, the occupancy `depth_to_occupancy` returns): the predictor keeps the
    points for its readout of the observed surface."""
    offset_m = SURFACE_NUDGE_VOXELS * grid.pitch_m
    points = grid_points_m(depth_m, camera, grid, offset_m)
    try:
        return points, points_to_occupancy(points, grid, roi_lower_m, roi_upper_m)
    except UserError:
        # Nothing in the roi or the grid: the error names every point of the frame, not only
        # those the box test kept (this call raises; no point it keeps lies in the grid).
        return points, points_to_occupancy(backproject(depth_m, camera, offset_m), grid,
                                           roi_lower_m, roi_upper_m)


def partial_view_occupancy(
    mesh,
    camera: PinholeCamera,
    grid: GridSpec,
    noise: KinectNoise | None = None,
    roi_lower_m=None,
    roi_upper_m=None,
) -> np.ndarray:
    """Render `mesh` from `camera`, add `noise`, and voxelise it like a real depth image."""
    depth = render_depth(mesh, camera)
    if noise is not None:
        depth = noise.apply(depth)
    return depth_to_occupancy(depth, camera, grid, roi_lower_m, roi_upper_m)
