"""Grid readouts: the top-surface height of a body per (x, y) column, and the deflection.

Deflection = undeformed top height − deformed top height (positive = sagging down), per column,
over the *interior* columns: those where both grids hold the body in the column and in its four
neighbours. A column at the body's rim is left out because its readout mixes in the side face
(a TSDF centre 0.2 voxel inside an end face measures its distance to that face, and a rim
voxel's fraction measures partial coverage in x, y rather than fill height).

Three readouts of the top surface, in voxel units above the grid's bottom face (voxel k spans
[k, k + 1), its centre is k + 0.5); `surface_heights_m` itself keeps every column:

* ``"tsdf"``: the topmost zero crossing of the TSDF along z, extrapolated from the first
  centre a above the surface and the one above it: top = c_a − d_a / (d_{a+1} − d_a) (exact
  for a planar top face; the slope term is cos θ of a tilted face). Both centres are outside,
  so they measure the top face: interpolating with the centre inside the body would be wrong
  for a body thinner than ~2 voxels, whose inside centres are nearer the bottom face. A board
  thinner than a voxel may hold no centre at all, so its TSDF never turns negative; then a is
  the first centre above it among the topmost centre j with d_j < 0.5 and j + 1.
* ``"fraction"``: the topmost voxel with a value above `occupied_threshold` (default 0.02),
  read as filled from its bottom when the voxel below is occupied (top = k + f) and as centred
  in the voxel otherwise (top = k + 0.5 + f / 2). Exact for a slab spanning a voxel boundary.
* ``"binary"``: the top face of the topmost occupied voxel (quantised to whole voxels).

`max_deflection_voxels_torch` computes the same numbers on batched torch tensors (for training
validation); the tests hold the two implementations equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from defonet.errors import UserError
from defonet.geometry.grid import GridSpec

KINDS = ("tsdf", "fraction", "binary")
DEFAULT_THRESHOLD = {"fraction": 0.02, "binary": 0.5, "tsdf": 0.0}
#: Bounds on the TSDF's change per voxel along z (1 for a horizontal surface, cos θ for a slope).
SLOPE_LIMITS = (0.3, 1.0)
#: A TSDF centre closer than this to a surface (voxels) marks a thin body between centres.
THIN_BODY_DISTANCE_VOXELS = 0.5


@dataclass
class Deflection:
    max_m: float  # largest deflection over the columns, metres (NaN if no common column)
    max_voxels: float
    x_m: float  # centre of the column where it occurs
    y_m: float
    profile_m: np.ndarray  # (R,) per x: the largest deflection across y (NaN where undefined)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise UserError(f"readout kind must be one of {list(KINDS)}, got {kind!r}")


def _topmost(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the topmost True along the last axis (0 where none), and whether there is one.

    Each column's z bits packed into 64-bit words (`np.packbits`, little bit order: bit k of
    word w is z = 64 w + k); the topmost True is then the highest set bit of the highest
    non-zero word, read exactly by `np.frexp` from each 32-bit half (a 32-bit integer is exact
    in float64). At 64³: 0.05 + 0.02 ms, against 0.05 + 0.15 ms for a max of mask · rank over
    z (a reduction along a 64-element axis is numpy's slow case)."""
    r = mask.shape[-1]
    packed = np.packbits(mask, axis=-1, bitorder="little")
    n_words = -(-r // 64)
    if packed.shape[-1] != 8 * n_words:
        packed = np.concatenate(
            [packed, np.zeros(packed.shape[:-1] + (8 * n_words - packed.shape[-1],), np.uint8)],
            axis=-1)
    words = np.ascontiguousarray(packed).view("<u8")  # (..., n_words)
    if n_words == 1:
        word, base = words[..., 0], 0
    else:  # the highest non-zero word of each column (0 where none)
        nonzero = words != 0
        index = n_words - 1 - np.argmax(nonzero[..., ::-1], axis=-1)
        word = np.take_along_axis(words, index[..., None], axis=-1)[..., 0]
        base = 64 * index
    high = (word >> np.uint64(32)).astype(np.float64)
    low = (word & np.uint64(0xFFFFFFFF)).astype(np.float64)
    # frexp(v) = (m, e) with v = m · 2^e, 0.5 ≤ m < 1: the highest set bit of v is e − 1
    bit = np.where(high > 0, 31 + np.frexp(high)[1], np.frexp(low)[1] - 1)
    has = word != 0
    return np.where(has, base + bit, 0).astype(np.intp), has


def _take(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    return np.take_along_axis(values, index[..., None], axis=-1)[..., 0]


def _take_f64(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    return _take(values, index).astype(np.float64)


def _tsdf_heights_vox(f: np.ndarray) -> np.ndarray:
    """`f` in its own dtype: the thresholds (0, 0.5) are exact in float32, and only the few
    values read per column go to float64, so a float32 grid gives the same heights as its
    float64 copy, without making one (a 2 MB copy at 64³, ~0.1 ms plus its page faults)."""
    r = f.shape[-1]
    k, has_inside = _topmost(f <= 0)
    j, has_near = _topmost(f < THIN_BODY_DISTANCE_VOXELS)
    j1 = np.minimum(j + 1, r - 1)
    from_j = j + 0.5 - _take_f64(f, j)
    from_j1 = np.where(j < r - 1, j1 + 0.5 - _take_f64(f, j1), -np.inf)
    thin_above = np.where(from_j1 > from_j, j1, j)
    # The first centre above the surface: above the topmost inside centre, or the thin body's.
    above = np.where(has_inside & (k >= j - 1), np.minimum(k + 1, r - 1), thin_above)
    f_above = _take_f64(f, above)
    f_next = _take_f64(f, np.minimum(above + 1, r - 1))
    slope = np.where(
        above < r - 1, np.clip(f_next - f_above, SLOPE_LIMITS[0], SLOPE_LIMITS[1]), 1.0
    )
    height = above + 0.5 - f_above / slope
    return np.where(has_inside | has_near, height, np.nan)


def _fraction_heights_vox(v: np.ndarray, threshold: float) -> np.ndarray:
    occupied = v > threshold
    k, has = _topmost(occupied)
    f = np.clip(_take(v, k), 0.0, 1.0)
    filled_below = (k > 0) & _take(occupied, np.maximum(k - 1, 0))
    height = np.where(filled_below, k + f, k + 0.5 + f / 2)
    return np.where(has, height, np.nan)


def _binary_heights_vox(v: np.ndarray, threshold: float) -> np.ndarray:
    k, has = _topmost(v > threshold)
    return np.where(has, k + 1.0, np.nan)


def surface_heights_voxels(
    values: np.ndarray, kind: str, occupied_threshold: float | None = None
) -> np.ndarray:
    """Top-surface height per column in voxel units above the grid bottom, shape values[..., 0]."""
    _check_kind(kind)
    threshold = DEFAULT_THRESHOLD[kind] if occupied_threshold is None else occupied_threshold
    if kind == "tsdf":
        values = np.asarray(values)
        return _tsdf_heights_vox(values if values.dtype.kind == "f" else values.astype(np.float64))
    values = np.asarray(values, dtype=np.float64)
    if kind == "fraction":
        return _fraction_heights_vox(values, threshold)
    return _binary_heights_vox(values, threshold)


def surface_heights_m(
    values: np.ndarray, grid: GridSpec, kind: str, occupied_threshold: float | None = None
) -> np.ndarray:
    """World z (metres) of the body's top surface per (x, y) column, NaN where it is empty."""
    values = np.asarray(values)
    if values.shape != grid.shape:
        raise UserError(f"grid values have shape {values.shape}, the grid is {grid.shape}")
    return (
        grid.origin_m[2] + surface_heights_voxels(values, kind, occupied_threshold) * grid.pitch_m
    )


def interior_columns(defined: np.ndarray) -> np.ndarray:
    """Columns defined together with their four neighbours (last two axes are x, y)."""
    inner = defined.copy()
    inner[..., 1:, :] &= defined[..., :-1, :]
    inner[..., :-1, :] &= defined[..., 1:, :]
    inner[..., :, 1:] &= defined[..., :, :-1]
    inner[..., :, :-1] &= defined[..., :, 1:]
    inner[..., 0, :] = inner[..., -1, :] = inner[..., :, 0] = inner[..., :, -1] = False
    return inner


# A single column's height can be off by a voxel where a predicted surface is ragged; the max
# over ~4000 columns then reports that outlier instead of the body's sag. A 3×3 median ignores
# isolated columns and moves a smooth sag's peak by ~curvature/2 (< 0.01 voxel on our planks).
DEFAULT_SMOOTHING_VOXELS = 1


#: A sorting network for 9 values (25 compare-exchanges; checked on all 2⁹ 0/1 inputs by the
#: tests): the 3×3 window's order statistics as elementwise min/max over whole sag maps.
SORT9 = ((0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (0, 3),
         (3, 6), (0, 3), (1, 4), (4, 7), (1, 4), (2, 5), (5, 8), (2, 5), (1, 3), (5, 7),
         (2, 6), (4, 6), (2, 4), (2, 3), (5, 6))


def median_smoothed(sag: np.ndarray, radius: int) -> np.ndarray:
    """NaN-aware (2r+1)² median of a (..., X, Y) sag map; undefined columns stay NaN.

    Equal to `np.nanmedian` over each window (the mean of the two middle values for an even
    count). Only the box around the defined columns is filtered (everything outside it is NaN
    and stays so; a plank's sag map fills under half of the grid). The windows are sorted with
    NaN last: for the 3×3 window by `SORT9` on the nine shifted maps, the median then picked
    by `np.choose` (0.14 ms for a 64² map, against 0.35 ms for sorting its 4096 rows of 9),
    else by one `np.sort` of all windows (`np.nanmedian` falls back to a per-window loop when
    windows hold NaN, ~10 ms for a 64² map).
    """
    if radius <= 0:
        return sag
    defined = ~np.isnan(sag)
    along_x = defined.any(axis=-1).reshape(-1, sag.shape[-2]).any(axis=0)
    along_y = defined.any(axis=-2).reshape(-1, sag.shape[-1]).any(axis=0)
    smoothed = np.full(sag.shape, np.nan, dtype=sag.dtype if sag.dtype.kind == "f" else float)
    if not along_x.any():
        return smoothed
    (x0, x1), (y0, y1) = ((int(np.argmax(a)), len(a) - int(np.argmax(a[::-1])))
                          for a in (along_x, along_y))
    box = (..., slice(x0, x1), slice(y0, y1))
    smoothed[box] = np.where(defined[box], _median_of_windows(sag[box], defined[box], radius),
                             np.nan)
    return smoothed


def _median_of_windows(sag: np.ndarray, defined: np.ndarray, radius: int) -> np.ndarray:
    """The NaN-aware median of every (2r+1)² window of a NaN-padded (..., X, Y) map (NaN where
    a window holds no defined value)."""
    width = 2 * radius + 1
    pad = [(0, 0)] * (sag.ndim - 2) + [(radius, radius), (radius, radius)]
    padded = np.pad(sag, pad, constant_values=np.nan)
    if width == 3:
        ordered = _sorted_3x3_windows(padded)
        count = _window_sums(defined, radius)
        low = np.choose(np.maximum(count - 1, 0) // 2, ordered)
        high = np.choose(count // 2, ordered)
    else:
        from numpy.lib.stride_tricks import sliding_window_view

        windows = sliding_window_view(padded, (width, width), axis=(-2, -1))
        ordered = np.sort(windows.reshape(*windows.shape[:-2], width * width), axis=-1)
        count = np.sum(~np.isnan(ordered), axis=-1)
        low = np.take_along_axis(ordered, np.maximum(count - 1, 0)[..., None] // 2,
                                 axis=-1)[..., 0]
        high = np.take_along_axis(ordered, (count // 2)[..., None], axis=-1)[..., 0]
    return np.where(count > 0, (low + high) / 2, np.nan)


def max_of_median_smoothed(sag: np.ndarray, radius: int) -> tuple[float, int, int] | None:
    """(value, ix, iy) of the largest `median_smoothed(sag, radius)` on an (X, Y) map, at the
    first column holding it in C order (`np.nanargmax`'s); None where every column is NaN.

    The same numbers as filtering the whole map, with medians taken only where one can reach
    the maximum: the median at the raw maximum's column is a lower bound T, and a window's
    median is ≥ T only if at least half of its defined values are (its upper middle value
    is). A plank's sag map leaves a few dozen such columns of ~1800 (0.31 against 0.43 ms
    for the whole map and its argmax, on a 2-core AVX2 EPYC)."""
    defined = ~np.isnan(sag)
    if not defined.any():
        return None
    padded = np.pad(sag, radius, constant_values=np.nan)
    count = _window_sums(defined, radius)
    top = np.nanargmax(sag)
    bound = _medians_at(padded, count, np.array([top]), radius)[0]
    candidates = np.flatnonzero(defined & (2 * _window_sums(sag >= bound, radius) >= count))
    medians = _medians_at(padded, count, candidates, radius)
    best = int(np.argmax(medians))  # the first of equal maxima, as candidates are in C order
    ix, iy = np.unravel_index(candidates[best], sag.shape)
    return float(medians[best]), int(ix), int(iy)


def _medians_at(padded: np.ndarray, count: np.ndarray, columns: np.ndarray,
                radius: int) -> np.ndarray:
    """NaN-aware window medians at the flat `columns` of a map padded by `radius` with NaN,
    `count` its defined values per window (the mean of the two middle ones for an even count,
    as `median_smoothed`)."""
    width = 2 * radius + 1
    cx, cy = np.unravel_index(columns, count.shape)
    offsets = np.arange(width)
    windows = padded[(cx[:, None] + offsets)[:, :, None], (cy[:, None] + offsets)[:, None, :]]
    ordered = np.sort(windows.reshape(len(columns), -1), axis=-1)  # NaN last
    n = count.reshape(-1)[columns][:, None]
    low = np.take_along_axis(ordered, np.maximum(n - 1, 0) // 2, axis=-1)[:, 0]
    high = np.take_along_axis(ordered, n // 2, axis=-1)[:, 0]
    return (low + high) / 2


def _window_sums(mask: np.ndarray, radius: int) -> np.ndarray:
    """Per column of a (..., X, Y) mask, how many True the (2r+1)² window centred on it holds
    (outside the map counts none): a box sum, one axis at a time."""
    pad = [(0, 0)] * (mask.ndim - 2) + [(radius, radius), (radius, radius)]
    padded = np.pad(mask, pad).astype(np.int16)
    x, y = mask.shape[-2:]
    rows = sum(padded[..., k:k + x, :] for k in range(2 * radius + 1))
    return sum(rows[..., k:k + y] for k in range(2 * radius + 1))


def _sorted_3x3_windows(padded: np.ndarray) -> list[np.ndarray]:
    """The nine values of every 3×3 window of a NaN-padded (..., X+2, Y+2) map, ascending per
    position, NaN (as +inf) last."""
    x, y = padded.shape[-2] - 2, padded.shape[-1] - 2
    planes = [np.where(np.isnan(p), np.inf, p)
              for p in (padded[..., i:i + x, j:j + y] for i in range(3) for j in range(3))]
    for a, b in SORT9:
        planes[a], planes[b] = np.minimum(planes[a], planes[b]), np.maximum(planes[a], planes[b])
    return planes


def max_deflection(
    undeformed: np.ndarray,
    deformed: np.ndarray,
    grid: GridSpec,
    kind: str,
    occupied_threshold: float | None = None,
    smoothing_voxels: int = DEFAULT_SMOOTHING_VOXELS,
) -> Deflection:
    """Largest (undeformed − deformed) top height over the interior columns of both grids,
    after a (2s+1)² median filter of the sag map (s = `smoothing_voxels`, 0 = none)."""
    before = surface_heights_m(undeformed, grid, kind, occupied_threshold)
    after = surface_heights_m(deformed, grid, kind, occupied_threshold)
    sag = np.where(
        interior_columns(np.isfinite(before) & np.isfinite(after)), before - after, np.nan
    )
    sag = median_smoothed(sag, smoothing_voxels)
    r = grid.resolution
    with np.errstate(all="ignore"):
        profile = np.where(
            np.isnan(sag).all(axis=1),
            np.nan,
            np.nanmax(np.where(np.isnan(sag), -np.inf, sag), axis=1),
        )
    if np.isnan(sag).all():
        return Deflection(float("nan"), float("nan"), float("nan"), float("nan"), profile)
    ix, iy = np.unravel_index(np.nanargmax(sag), (r, r))
    max_m = float(sag[ix, iy])
    return Deflection(
        max_m,
        max_m / grid.pitch_m,
        float(grid.centres_m(0)[ix]),
        float(grid.centres_m(1)[iy]),
        profile,
    )


# ------------------------------------------------------------------------------------ torch
def _topmost_torch(mask):
    import torch

    # int16 multiply + max is ~40x faster on CPU than where/argmax over the z axis
    index = torch.arange(1, mask.shape[-1] + 1, device=mask.device, dtype=torch.int16)
    top = (mask.to(torch.int16) * index).amax(dim=-1).long() - 1
    return top.clamp(min=0), top >= 0


def _heights_torch(values, kind: str, threshold: float):
    import torch

    # float32 keeps heights to ~1e-5 voxel on grids up to a few hundred voxels
    v = values if values.dtype == torch.float64 else values.to(torch.float32)
    r = v.shape[-1]

    def take(x, index):
        return torch.gather(x, -1, index.unsqueeze(-1)).squeeze(-1)

    if kind == "tsdf":
        k, has_inside = _topmost_torch(v <= 0)
        j, has_near = _topmost_torch(v < THIN_BODY_DISTANCE_VOXELS)
        j1 = torch.clamp(j + 1, max=r - 1)
        from_j = j + 0.5 - take(v, j)
        from_j1 = torch.where(
            j < r - 1, j1 + 0.5 - take(v, j1), torch.full_like(from_j, -float("inf"))
        )
        thin_above = torch.where(from_j1 > from_j, j1, j)
        above = torch.where(has_inside & (k >= j - 1), torch.clamp(k + 1, max=r - 1), thin_above)
        f_above = take(v, above)
        f_next = take(v, torch.clamp(above + 1, max=r - 1))
        slope = torch.where(
            above < r - 1, torch.clamp(f_next - f_above, *SLOPE_LIMITS), torch.ones_like(f_above)
        )
        height = above + 0.5 - f_above / slope
        return torch.where(has_inside | has_near, height, torch.full_like(height, float("nan")))
    occupied = v > threshold
    k, has = _topmost_torch(occupied)
    if kind == "fraction":
        f = torch.clamp(take(v, k), 0.0, 1.0)
        filled_below = (k > 0) & take(occupied, torch.clamp(k - 1, min=0))
        height = torch.where(filled_below, k + f, k + 0.5 + f / 2)
    else:
        height = (k + 1).to(v.dtype)
    return torch.where(has, height, torch.full_like(height, float("nan")))


def _median_smoothed_torch(sag, radius: int):
    import torch
    import torch.nn.functional as F

    if radius <= 0:
        return sag
    width = 2 * radius + 1
    padded = F.pad(sag.unsqueeze(1), (radius,) * 4, value=float("nan"))
    windows = F.unfold(padded, width).reshape(sag.shape[0], width * width, *sag.shape[1:])
    smoothed = torch.nanmedian(windows, dim=1).values
    return torch.where(torch.isnan(sag), sag, smoothed)


def max_deflection_voxels_torch(
    undeformed, deformed, kind: str, occupied_threshold: float | None = None,
    smoothing_voxels: int = DEFAULT_SMOOTHING_VOXELS,
):
    """Max deflection in voxels per sample of (B, R, R, R) tensors → (B,) float tensor.

    NaN for a sample without an interior column in both grids (e.g. an empty prediction).
    No gradient flows (argmax readout); runs on the tensors' device.
    """
    import torch

    _check_kind(kind)
    threshold = DEFAULT_THRESHOLD[kind] if occupied_threshold is None else occupied_threshold
    with torch.no_grad():
        sag = _heights_torch(undeformed, kind, threshold) - _heights_torch(
            deformed, kind, threshold
        )
        defined = ~torch.isnan(sag)
        inner = defined.clone()
        inner[:, 1:, :] &= defined[:, :-1, :]
        inner[:, :-1, :] &= defined[:, 1:, :]
        inner[:, :, 1:] &= defined[:, :, :-1]
        inner[:, :, :-1] &= defined[:, :, 1:]
        inner[:, 0, :] = False
        inner[:, -1, :] = False
        inner[:, :, 0] = False
        inner[:, :, -1] = False
        sag = torch.where(inner, sag, torch.full_like(sag, float("nan")))
        sag = _median_smoothed_torch(sag, smoothing_voxels)
        flat = sag.reshape(sag.shape[0], -1)
        defined = inner.reshape(sag.shape[0], -1)
        best = torch.where(defined, flat, torch.full_like(flat, -float("inf"))).amax(dim=1)
        best = torch.where(defined.any(dim=1), best, torch.full_like(best, float("nan")))
    return best.to(torch.float32)
