"""Compiled kernels for the voxeliser's two hot loops (numba; optional).

The numpy voxeliser (`defonet.geometry.voxelize`) is the reference. These kernels compute the
same quantities in loops instead of large temporary arrays, which makes a dataset sample ~5×
cheaper (docs/architecture.md, "FEM data engine cost"):

* `rasterize` is the reference rasteriser operation for operation: the same canonical edge
  functions evaluated with the same float64 expressions in the same order, the same
  "simulation of simplicity" tie rule, and hits emitted in the reference's order (triangle,
  then row j, then column i). Its hits are bit-identical, so the volume fraction and binary
  grids built from them are too (tests/test_voxelize_kernels.py).
* `distance_band` is *exact* where the reference is nearly so: every voxel centre within the
  band of a triangle's bounding box is measured against that triangle, instead of the reference's
  candidate triangles from a k-nearest surface-sample search. The two agree to float32 rounding
  where the reference found the nearest triangle (every plank tested) and differ by < 0.01
  voxel where it did not (foam, measured).

Without numba the reference runs (same results for the rasteriser, slower); `AVAILABLE` says
which. Compiled code is cached on disk (numba `cache=True`) so only a fresh install pays the
few seconds of compilation.
"""

from __future__ import annotations

import math

import numpy as np

try:  # the `train` extra installs numba; the predictor core works without it
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

AVAILABLE = numba is not None


def _jit(fn):
    if numba is None:
        return fn
    # No fastmath: the rasteriser must round exactly like the numpy reference (no FMA, no
    # reassociation).
    return numba.njit(cache=True, nogil=True)(fn)


@_jit
def _edge_coefficients(tri_ij, t, orient, coef, tie):
    """Per edge k (opposite vertex k) of triangle t: a·i + b·j + c > 0 inside, and its tie sign.

    Mirrors voxelize._canonical_edges + the coefficient block of voxelize.rasterize_triangles.
    """
    for k in range(3):
        v0x, v0y = tri_ij[t, (k + 1) % 3, 0], tri_ij[t, (k + 1) % 3, 1]
        v1x, v1y = tri_ij[t, (k + 2) % 3, 0], tri_ij[t, (k + 2) % 3, 1]
        swap = (v0x > v1x) or (v0x == v1x and v0y > v1y)
        if swap:
            ax, ay, dx, dy, direction = v1x, v1y, v0x - v1x, v0y - v1y, -1.0
        else:
            ax, ay, dx, dy, direction = v0x, v0y, v1x - v0x, v1y - v0y, 1.0
        if dy != 0:
            tie_k = -np.sign(dy) * direction
        else:
            tie_k = np.sign(dx) * direction
        flip = direction * orient
        coef[k, 0] = -dy * flip
        coef[k, 1] = dx * flip
        coef[k, 2] = (dy * ax - dx * ay) * flip
        tie[k] = tie_k * orient


@_jit
def _bounds(tri_ij, t, n_i, n_j):
    """Lattice bounding box (i0, i1, j0, j1, inclusive) and twice the signed area of triangle t."""
    ax, ay = tri_ij[t, 0, 0], tri_ij[t, 0, 1]
    bx, by = tri_ij[t, 1, 0], tri_ij[t, 1, 1]
    cx, cy = tri_ij[t, 2, 0], tri_ij[t, 2, 1]
    area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    i0 = max(int(math.ceil(min(ax, bx, cx))), 0)
    j0 = max(int(math.ceil(min(ay, by, cy))), 0)
    i1 = min(int(math.floor(max(ax, bx, cx))), n_i - 1)
    j1 = min(int(math.floor(max(ay, by, cy))), n_j - 1)
    return i0, i1, j0, j1, area2


@_jit
def _raster_pass(tri_ij, n_i, n_j, out_tri, out_i, out_j, out_w, out_orient, fill):
    """Count (fill=False) or write (fill=True) the lattice hits of all triangles; returns the count."""
    coef = np.empty((3, 3))
    tie = np.empty(3)
    value = np.empty(3)
    m = 0
    for t in range(tri_ij.shape[0]):
        i0, i1, j0, j1, area2 = _bounds(tri_ij, t, n_i, n_j)
        if area2 == 0 or i1 < i0 or j1 < j0:
            continue
        orient = np.sign(area2)
        _edge_coefficients(tri_ij, t, orient, coef, tie)
        for j in range(j0, j1 + 1):
            fj = float(j)
            for i in range(i0, i1 + 1):
                fi = float(i)
                inside = True
                for k in range(3):
                    v = coef[k, 0] * fi + coef[k, 1] * fj + coef[k, 2]
                    value[k] = v
                    if not (v > 0 or (v == 0 and tie[k] > 0)):
                        inside = False
                        break
                if not inside:
                    continue
                if fill:
                    a = abs(area2)
                    w0, w1, w2 = value[0] / a, value[1] / a, value[2] / a
                    s = w0 + w1 + w2
                    out_tri[m], out_i[m], out_j[m] = t, i, j
                    out_w[m, 0], out_w[m, 1], out_w[m, 2] = w0 / s, w1 / s, w2 / s
                    out_orient[m] = orient
                m += 1
    return m


def rasterize(tri_ij: np.ndarray, n_i: int, n_j: int):
    """(triangle, i, j, weights, orientation) of every lattice point inside each triangle.

    The contract of `voxelize.rasterize_triangles`, in the same order; see the module docstring.
    """
    tri_ij = np.ascontiguousarray(tri_ij, dtype=np.float64)
    none_i, none_w = np.zeros(0, np.int64), np.zeros((0, 3))
    total = _raster_pass(tri_ij, n_i, n_j, none_i, none_i, none_i, none_w, np.zeros(0), False)
    out_tri, out_i, out_j = (np.empty(total, np.int64) for _ in range(3))
    out_w, out_orient = np.empty((total, 3)), np.empty(total)
    _raster_pass(tri_ij, n_i, n_j, out_tri, out_i, out_j, out_w, out_orient, True)
    return out_tri, out_i, out_j, out_w, out_orient


@_jit
def _hit_heights(hit_tri, weights, face_z):
    z = np.empty(hit_tri.shape[0])
    for m in range(hit_tri.shape[0]):
        t = hit_tri[m]
        z[m] = weights[m, 0] * face_z[t, 0] + weights[m, 1] * face_z[t, 1] + weights[m, 2] * face_z[t, 2]
    return z


def hit_heights(hit_tri: np.ndarray, weights: np.ndarray, face_z: np.ndarray) -> np.ndarray:
    """z of each hit: its barycentric weights times its face's vertex heights (T, 3)."""
    return _hit_heights(hit_tri, np.ascontiguousarray(weights),
                        np.ascontiguousarray(face_z, dtype=np.float64))


@_jit
def _ramp_sums(column, z, delta, n_columns, resolution, weight):
    stride = resolution + 1
    ramps = np.zeros(n_columns * stride)
    # Three passes in the reference's order (rays entering below the grid, then the lower and
    # the upper voxel of each hit inside it), so every bin sums its terms in the same order.
    for m in range(z.shape[0]):
        if z[m] < 0:
            ramps[column[m] * stride] += delta[m] * weight
    for m in range(z.shape[0]):
        if 0 <= z[m] < resolution:
            k = int(math.floor(z[m]))
            ramps[column[m] * stride + k] += (delta[m] * (1.0 - (z[m] - k))) * weight
    for m in range(z.shape[0]):
        if 0 <= z[m] < resolution:
            k = int(math.floor(z[m]))
            ramps[column[m] * stride + k + 1] += (delta[m] * (z[m] - k)) * weight
    out = np.empty((n_columns, resolution))
    for c in range(n_columns):
        acc = 0.0
        for k in range(resolution):
            acc += ramps[c * stride + k]
            out[c, k] = acc
    return out


def ramp_sums(column, z, delta, n_columns: int, resolution: int, weight: float) -> np.ndarray:
    """`voxelize._column_ramp_sums`, summed in the same order (bit-identical)."""
    return _ramp_sums(np.ascontiguousarray(column, dtype=np.int64), np.ascontiguousarray(z),
                      np.ascontiguousarray(delta, dtype=np.float64), int(n_columns),
                      int(resolution), float(weight))


@_jit
def _point_triangle_distance(px, py, pz, a, b, c):
    """Euclidean distance from p to triangle (a, b, c) (Ericson, RTCD §5.1.5), float64."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0 and d2 <= 0:
        qx, qy, qz = a[0], a[1], a[2]
        return math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
    bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0 and d4 <= d3:
        return math.sqrt(bpx * bpx + bpy * bpy + bpz * bpz)
    cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0 and d5 <= d6:
        return math.sqrt(cpx * cpx + cpy * cpy + cpz * cpz)
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        t = d1 / (d1 - d3)
        qx, qy, qz = a[0] + t * abx, a[1] + t * aby, a[2] + t * abz
        return math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        t = d2 / (d2 - d6)
        qx, qy, qz = a[0] + t * acx, a[1] + t * acy, a[2] + t * acz
        return math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        qx = b[0] + t * (c[0] - b[0])
        qy = b[1] + t * (c[1] - b[1])
        qz = b[2] + t * (c[2] - b[2])
        return math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
    denom = va + vb + vc
    if denom == 0:  # a degenerate (zero-area) triangle: its vertex a
        return math.sqrt(apx * apx + apy * apy + apz * apz)
    v, w = vb / denom, vc / denom
    qx = a[0] + abx * v + acx * w
    qy = a[1] + aby * v + acy * w
    qz = a[2] + abz * v + acz * w
    return math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)


@_jit
def _gap(x, low, high):
    """Distance from x to the interval [low, high] (0 inside)."""
    if x < low:
        return low - x
    if x > high:
        return x - high
    return 0.0


@_jit
def _distance_band(tri, resolution, band, distance):
    box_lo = np.empty(3)
    box_hi = np.empty(3)
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    for t in range(tri.shape[0]):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        for d in range(3):
            box_lo[d] = min(a[d], b[d], c[d])
            box_hi[d] = max(a[d], b[d], c[d])
            # centres x = i + 0.5 within `band` of the triangle's extent along axis d
            lo[d] = max(int(math.ceil(box_lo[d] - band - 0.5)), 0)
            hi[d] = min(int(math.floor(box_hi[d] + band - 0.5)), resolution - 1)
        for ix in range(lo[0], hi[0] + 1):
            gx = _gap(ix + 0.5, box_lo[0], box_hi[0])
            for iy in range(lo[1], hi[1] + 1):
                gy = _gap(iy + 0.5, box_lo[1], box_hi[1])
                for iz in range(lo[2], hi[2] + 1):
                    gz = _gap(iz + 0.5, box_lo[2], box_hi[2])
                    best = distance[ix, iy, iz]
                    # The distance to the bounding box is a lower bound: skip the exact test
                    # when it cannot beat the best so far.
                    if gx * gx + gy * gy + gz * gz >= best * best:
                        continue
                    dist = _point_triangle_distance(ix + 0.5, iy + 0.5, iz + 0.5, a, b, c)
                    if dist < best:
                        distance[ix, iy, iz] = dist


def distance_band(tri: np.ndarray, resolution: int, band_voxels: float) -> np.ndarray:
    """Exact distance (voxel units) from every voxel centre to triangles `tri` (T, 3, 3),
    capped at `band_voxels` (centres farther than the band keep it)."""
    distance = np.full((resolution,) * 3, float(band_voxels))
    _distance_band(np.ascontiguousarray(tri, dtype=np.float64), int(resolution),
                   float(band_voxels), distance)
    return distance
