"""Per-sample metrics of a predicted grid against the dataset's truth.

Definitions (stated in every report):
- IoU at 0.5: the prediction is binarised with its model's own rule (occupancy probability
  >= 0.5, or TSDF < 0.5 voxel: centre inside or within half a voxel of the surface) and
  compared with the dataset's *conservative* binary grid (a voxel is occupied if the body
  overlaps it at all), so thin boards never give empty targets.
- Max deflection: undeformed top-surface height minus deformed top-surface height per (x, y)
  column, read with `defonet.geometry.readout` (sub-voxel TSDF zero crossing when the model
  outputs a TSDF, occupancy-weighted otherwise), maximised over the columns defined in both.
  It is compared with (a) the FEM's continuous truth `meta["max_deflection_m"]` and (b) the
  target grid's own readout, which bounds what any model trained on these grids can reach.
- Chamfer distance: the mean of the two directed mean nearest-neighbour distances between the
  surface voxel centres (occupied voxels with an empty 6-neighbour), in metres.
- Realism, where an adversarial term should help if anywhere (the depth view leaves most of
  the body unseen and a blurry or ragged shape still reads the right sag):
  - unseen IoU: the IoU restricted to voxels more than one voxel (26-neighbourhood) from every
    voxel the depth view of the unloaded body observed — what the network must imagine: the
    underside, and the span that sags away from where the body was seen; undefined (NaN,
    counted) for a sample whose deformed body has no such voxel;
  - surface ratio: exposed voxel faces of the prediction over those of the target; 1 is as
    smooth as the FEM body, above 1 ragged (holes, floaters, a stepped top), below 1 too blunt.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from defonet.geometry.grid import GridSpec

BINARY_RULE = (
    "IoU at 0.5: prediction occupied where p >= 0.5 (TSDF < 0.5 voxel for TSDF models); truth is "
    "the dataset's conservative binary grid (a voxel is occupied if the body overlaps it at all)"
)
CHAMFER_RULE = "Chamfer: mean of both directed mean nearest distances between surface voxel centres"
REALISM_RULE = (
    "unseen IoU: IoU over voxels more than one voxel from every observed input voxel (undefined "
    "where the target has none there); surface "
    "ratio: exposed voxel faces of the prediction / of the target (1 = as smooth as the truth)"
)


def iou(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two boolean grids; 1.0 when both are empty (nothing to miss)."""
    predicted = np.asarray(predicted, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    union = np.count_nonzero(predicted | truth)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(predicted & truth) / union)


def unseen_mask(observed: np.ndarray) -> np.ndarray:
    """Voxels more than one voxel (26-neighbourhood) from every observed voxel."""
    from scipy.ndimage import binary_dilation

    near = binary_dilation(np.asarray(observed, dtype=bool), structure=np.ones((3, 3, 3), bool))
    return ~near


def unseen_iou(predicted: np.ndarray, truth: np.ndarray, observed: np.ndarray) -> float:
    """IoU of the part of the body the depth view did not see (see `unseen_mask`); NaN where
    the truth has nothing there (a stray voxel would otherwise score a whole sample 0)."""
    unseen = unseen_mask(observed)
    truth_unseen = np.asarray(truth, dtype=bool) & unseen
    if not truth_unseen.any():
        return math.nan
    return iou(np.asarray(predicted, dtype=bool) & unseen, truth_unseen)


def exposed_faces(binary: np.ndarray) -> int:
    """Faces between an occupied voxel and an empty one (the grid's outside counts as empty):
    the voxel body's surface area in face units."""
    padded = np.pad(np.asarray(binary, dtype=bool), 1, constant_values=False)
    return int(sum(np.count_nonzero(np.diff(padded, axis=axis)) for axis in range(3)))


def surface_ratio(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Exposed faces of the prediction over the truth's (NaN for an empty truth)."""
    faces_truth = exposed_faces(truth)
    return exposed_faces(predicted) / faces_truth if faces_truth else math.nan


def surface_voxels(binary: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour (the grid's outside counts as empty)."""
    occupied = np.asarray(binary, dtype=bool)
    padded = np.pad(occupied, 1, constant_values=False)
    interior = occupied.copy()
    for axis in range(3):
        for step in (-1, 1):
            interior &= np.roll(padded, step, axis=axis)[1:-1, 1:-1, 1:-1]
    return occupied & ~interior


def surface_points_m(binary: np.ndarray, grid: GridSpec) -> np.ndarray:
    """World coordinates (N, 3) of the surface voxel centres."""
    index = np.argwhere(surface_voxels(binary))
    return grid.to_metres(index + 0.5)


def chamfer_distance_m(a: np.ndarray, b: np.ndarray, grid: GridSpec) -> float:
    """Symmetric Chamfer distance between two boolean grids (NaN if either has no surface)."""
    from scipy.spatial import cKDTree

    points_a = surface_points_m(a, grid)
    points_b = surface_points_m(b, grid)
    if len(points_a) == 0 or len(points_b) == 0:
        return math.nan
    a_to_b = cKDTree(points_b).query(points_a)[0]
    b_to_a = cKDTree(points_a).query(points_b)[0]
    return float((a_to_b.mean() + b_to_a.mean()) / 2)


def deflection_profile_m(undeformed: np.ndarray, deformed: np.ndarray, grid: GridSpec,
                         kind: str) -> np.ndarray:
    """Deflection along x (R,): per x the largest sag over y; NaN where no column is defined."""
    from defonet.geometry.readout import surface_heights_m

    sag = surface_heights_m(undeformed, grid, kind) - surface_heights_m(deformed, grid, kind)
    defined = np.isfinite(sag)
    profile = np.full(grid.resolution, np.nan)
    rows = defined.any(axis=1)
    profile[rows] = np.nanmax(np.where(defined[rows], sag[rows], -np.inf), axis=1)
    return profile


@dataclass(frozen=True)
class DeflectionReading:
    """The max deflection read from one grid (metres; NaN when no column is defined)."""

    max_m: float
    x_m: float
    y_m: float


def read_max_deflection(undeformed: np.ndarray, deformed: np.ndarray, grid: GridSpec,
                        kind: str) -> DeflectionReading:
    from defonet.geometry.readout import max_deflection

    result = max_deflection(undeformed, deformed, grid, kind)
    return DeflectionReading(float(result.max_m), float(result.x_m), float(result.y_m))


@dataclass(frozen=True)
class SampleMetrics:
    """Everything one method scores on one test sample (metres unless named `_vox`)."""

    iou: float
    chamfer_m: float
    unseen_iou: float
    surface_ratio: float
    predicted_max_deflection_m: float
    predicted_max_x_m: float
    target_max_deflection_m: float
    fem_max_deflection_m: float
    fem_max_x_m: float
    deflection_error_m: float
    deflection_error_vox: float
    deflection_error_vs_target_m: float
    deflection_error_vs_target_vox: float
    location_error_m: float

    def to_dict(self) -> dict:
        return asdict(self)


def deflection_scores(predicted_max_m: float, predicted_x_m: float, target_max_m: float,
                      fem_max_m: float, fem_x_m: float, pitch_m: float) -> dict[str, float]:
    """Absolute errors of a predicted max deflection against FEM truth and the target readout."""
    error_m = abs(predicted_max_m - fem_max_m)
    versus_target_m = abs(predicted_max_m - target_max_m)
    # A prediction without any sag has no location of its maximum.
    location_m = abs(predicted_x_m - fem_x_m) if predicted_max_m > 0 else math.nan
    return {
        "deflection_error_m": error_m,
        "deflection_error_vox": error_m / pitch_m,
        "deflection_error_vs_target_m": versus_target_m,
        "deflection_error_vs_target_vox": versus_target_m / pitch_m,
        "location_error_m": location_m,
    }


def score_grid(predicted_values: np.ndarray, predicted_binary: np.ndarray,
               undeformed_values: np.ndarray, target_values: np.ndarray,
               target_binary: np.ndarray, observed: np.ndarray, grid: GridSpec, kind: str,
               fem_max_m: float, fem_x_m: float,
               target_reading: DeflectionReading | None = None) -> SampleMetrics:
    """Score one predicted grid. `*_values` are TSDFs or fractions, matching `kind`;
    `observed` is the input grid (what the depth view saw)."""
    reading = read_max_deflection(undeformed_values, predicted_values, grid, kind)
    if target_reading is None:
        target_reading = read_max_deflection(undeformed_values, target_values, grid, kind)
    scores = deflection_scores(reading.max_m, reading.x_m, target_reading.max_m, fem_max_m,
                               fem_x_m, grid.pitch_m)
    return SampleMetrics(
        iou=iou(predicted_binary, target_binary),
        chamfer_m=chamfer_distance_m(predicted_binary, target_binary, grid),
        unseen_iou=unseen_iou(predicted_binary, target_binary, observed),
        surface_ratio=surface_ratio(predicted_binary, target_binary),
        predicted_max_deflection_m=reading.max_m,
        predicted_max_x_m=reading.x_m,
        target_max_deflection_m=target_reading.max_m,
        fem_max_deflection_m=float(fem_max_m),
        fem_max_x_m=float(fem_x_m),
        **scores,
    )


def summarise(rows: list[dict], keys: tuple[str, ...]) -> dict[str, float]:
    """Mean and worst of each key over samples, ignoring NaN; counts the undefined ones."""
    out: dict[str, float] = {}
    for key in keys:
        values = np.asarray([row[key] for row in rows if key in row], dtype=float)
        finite = values[np.isfinite(values)]
        out[f"{key}_mean"] = float(finite.mean()) if finite.size else math.nan
        out[f"{key}_max"] = float(finite.max()) if finite.size else math.nan
        undefined = int(values.size - finite.size)
        if undefined:
            out[f"{key}_undefined"] = undefined
    return out


def rmse(predicted: np.ndarray, truth: np.ndarray) -> float:
    predicted = np.asarray(predicted, dtype=float)
    truth = np.asarray(truth, dtype=float)
    if predicted.size == 0:
        return math.nan
    return float(np.sqrt(np.mean((predicted - truth) ** 2)))
