"""Mesh → voxel grids: volume fraction, conservative binary occupancy and a TSDF.

All three come from one fast numpy column caster instead of `trimesh.contains` (which needs
rtree and takes seconds per 64³ grid):

* Rays run along +z through a lattice of S × S points per (x, y) column (S = 8 by default).
  Every triangle is rasterised onto that lattice in 2-D; a lattice point that lies exactly on
  a shared edge or vertex is assigned to exactly one triangle by "simulation of simplicity"
  (the point is treated as displaced by (ε, ε²)), so faces that coincide with lattice lines
  neither vanish nor count twice.
* Each hit changes the winding number by ±1 (the sign of the face's projected area), so along a
  ray the inside length below any height is a sum of ramps; its differences per voxel are the
  ray's exact (analytic) z-overlap with the body. Averaging the S × S rays of a column gives the
  volume fraction; a face lying exactly on a voxel-centre or voxel-boundary plane is exact too,
  because no centre test is involved.
* Binary rule (stated for reports): a voxel is occupied when the body overlaps it with positive
  volume along any of its S × S rays (contact on a face alone does not count). A body thinner
  than a voxel is therefore never empty, even though its fraction never reaches 0.5; a body
  narrower than the ray spacing, which no ray hits, falls back to the voxels of its vertices.
* TSDF (KinectFusion-style, in voxel units): the exact Euclidean distance from each voxel
  centre to the nearest triangle, evaluated only within the truncation band around each
  triangle, signed by the winding number at the centre (+ outside, − inside), clipped to
  ±truncation. Its zero crossing keeps the surface's position inside a voxel (docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from defonet.errors import UserError
from defonet.geometry import kernels
from defonet.geometry.grid import GridSpec

#: Default number of rays per voxel side for the volume fraction (8 × 8 rays per column).
#: z is integrated exactly; x and y are sampled, so a box's volume is off by up to ~1/(S·L) per
#: horizontal axis of L voxels. Measured on 20 random plank-sized boxes at 64³ (1 cm voxels):
#: S = 8 → volume error ≤ 0.48 % (mean 0.16 %), centroid ≤ 0.057 voxel; S = 4 → ≤ 0.92 %
#: (mean 0.36 %), ≤ 0.115 voxel, at about half the fraction's cost.
DEFAULT_RAYS_PER_VOXEL = 8
#: Below this fraction a voxel counts as untouched (cancellation residue of the ramp sums).
_FRACTION_EPS = 1e-9


ENGINES = ("auto", "compiled", "reference")


def _use_compiled(engine: str) -> bool:
    if engine not in ENGINES:
        raise ValueError(f"voxeliser engine must be one of {ENGINES}, got {engine!r}")
    if engine == "compiled" and not kernels.AVAILABLE:
        raise UserError("the compiled voxeliser needs numba: pip install 'defonet[train]'")
    return engine == "compiled" or (engine == "auto" and kernels.AVAILABLE)


@dataclass
class VoxelGrids:
    """The three grids of one body on one `GridSpec` (arrays indexed [ix, iy, iz])."""

    fraction: np.ndarray  # float32, volume fraction in [0, 1]
    binary: np.ndarray  # bool, any positive overlap (see module docstring)
    tsdf: np.ndarray  # float32, voxel units, + outside, − inside, clipped to ±truncation
    truncation_voxels: float


@dataclass
class RasterHits:
    """Triangle × lattice-point incidences from `rasterize_triangles`."""

    triangle: np.ndarray  # (M,) triangle index
    i: np.ndarray  # (M,) lattice index along the first axis
    j: np.ndarray  # (M,) lattice index along the second axis
    weights: np.ndarray  # (M, 3) barycentric weights of the triangle's vertices
    orientation: np.ndarray  # (M,) +1 counter-clockwise in (i, j), −1 clockwise


def _canonical_edges(v0: np.ndarray, v1: np.ndarray):
    """Per directed edge v0→v1 (one per triangle), its canonical form for exact tie breaking.

    The edge function cross(b − a, p − a) is set up with (a, b) in a canonical vertex order, so
    both triangles sharing an edge evaluate bit-identical values (then flipped by `direction`,
    which is exact). `tie` is the sign the function takes when p lies exactly on the edge and is
    displaced by (ε, ε²) ("simulation of simplicity").
    Returns (a_x, a_y, d_x, d_y, direction, tie), each (T,).
    """
    swap = (v0[:, 0] > v1[:, 0]) | ((v0[:, 0] == v1[:, 0]) & (v0[:, 1] > v1[:, 1]))
    lo = np.where(swap[:, None], v1, v0)
    d = np.where(swap[:, None], v0, v1) - lo
    direction = np.where(swap, -1.0, 1.0)
    tie = np.where(d[:, 1] != 0, -np.sign(d[:, 1]), np.sign(d[:, 0])) * direction
    return lo[:, 0], lo[:, 1], d[:, 0], d[:, 1], direction, tie


def rasterize_triangles(tri_ij: np.ndarray, n_i: int, n_j: int,
                        engine: str = "auto") -> RasterHits:
    """All integer lattice points (i, j), 0 ≤ i < n_i, 0 ≤ j < n_j, inside each 2-D triangle.

    `tri_ij` is (T, 3, 2) in lattice units. Triangles with zero area (e.g. vertical faces seen
    along z) are skipped: a ray parallel to a face never crosses it. Points on shared edges or
    vertices go to exactly one triangle of a consistently triangulated surface.
    `engine`: "compiled" (`defonet.geometry.kernels`, bit-identical hits), "reference" (numpy)
    or "auto" (compiled where numba is installed).
    """
    if _use_compiled(engine):
        return RasterHits(*kernels.rasterize(tri_ij, n_i, n_j))
    tri_ij = np.asarray(tri_ij, dtype=np.float64)
    a, b, c = tri_ij[:, 0], tri_ij[:, 1], tri_ij[:, 2]
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    lo = np.ceil(tri_ij.min(axis=1)).astype(np.int64)
    hi = np.floor(tri_ij.max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array([n_i - 1, n_j - 1]))
    span = np.clip(hi - lo + 1, 0, None)
    span[area2 == 0] = 0
    counts = span[:, 0] * span[:, 1]
    total = int(counts.sum())
    if total == 0:
        empty = np.zeros(0, dtype=np.int64)
        return RasterHits(empty, empty, empty, np.zeros((0, 3)), np.zeros(0))
    tri = np.repeat(np.arange(len(tri_ij)), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(total) - np.repeat(starts, counts)
    width = span[tri, 0]
    i = lo[tri, 0] + local % width
    j = lo[tri, 1] + local // width
    orient = np.sign(area2)
    # Per triangle and edge k (opposite vertex k) the canonical edge function as a*x + b*y + c,
    # times its direction and the triangle's orientation, so "inside" is value > 0. Both
    # triangles sharing an edge use bit-identical (a, b, c), hence ties resolve consistently.
    coef = np.empty((len(tri_ij), 3, 3))
    tie = np.empty((len(tri_ij), 3))
    for k in range(3):
        ax, ay, dx, dy, direction, tie_k = _canonical_edges(
            tri_ij[:, (k + 1) % 3], tri_ij[:, (k + 2) % 3]
        )
        flip = direction * orient
        coef[:, k, 0] = -dy * flip
        coef[:, k, 1] = dx * flip
        coef[:, k, 2] = (dy * ax - dx * ay) * flip
        tie[:, k] = tie_k * orient
    # Elementwise, in a fixed order (not a dot product whose summation order could vary).
    c = coef[tri]
    value = c[:, :, 0] * i[:, None].astype(np.float64) + c[:, :, 1] * j[:, None] + c[:, :, 2]
    inside = np.all((value > 0) | ((value == 0) & (tie[tri] > 0)), axis=1)
    keep = np.nonzero(inside)[0]
    tri_in = tri[keep]
    # value * orientation / area2 = value / |area2|: the barycentric weight of vertex k
    weights = value[keep] / np.abs(area2[tri_in, None])
    weights /= weights.sum(axis=1, keepdims=True)
    return RasterHits(tri_in, i[keep], j[keep], weights, orient[tri_in])


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(faces) == 0:
        raise UserError("mesh to voxelise has no triangles")
    return vertices, faces


def _column_hits(
    vertices_vox: np.ndarray, faces: np.ndarray, resolution: int, rays: int, offset: float,
    engine: str = "auto",
):
    """Hits of +z rays at lattice points x = (i + offset) / rays (voxel units) with the mesh.

    Returns (ray_i, ray_j, z_vox, winding_delta) with one entry per hit.
    """
    tri_ij = vertices_vox[faces][:, :, :2] * rays - offset
    hits = rasterize_triangles(tri_ij, resolution * rays, resolution * rays, engine)
    if _use_compiled(engine):
        z = kernels.hit_heights(hits.triangle, hits.weights, vertices_vox[faces][:, :, 2])
    else:
        z = np.einsum("mk,mk->m", hits.weights, vertices_vox[faces[hits.triangle], 2])
    # A face seen counter-clockwise from above has an upward normal (outward-oriented mesh):
    # moving up through it leaves the body.
    return hits.i, hits.j, z, -hits.orientation


def _column_ramp_sums(
    column: np.ndarray,
    z: np.ndarray,
    delta: np.ndarray,
    n_columns: int,
    resolution: int,
    weight: float,
) -> np.ndarray:
    """Per column, the inside length (voxel units) of its rays within each voxel, times weight.

    The inside length below height t along a ray is sum(delta_h * max(t - z_h, 0)) over its
    hits h; its per-voxel differences are accumulated as a difference array and summed up.
    """
    stride = resolution + 1
    below = z < 0
    within = (z >= 0) & (z < resolution)
    k = np.floor(z[within]).astype(np.int64)
    f = z[within] - k
    flat = np.concatenate(
        [column[below] * stride, column[within] * stride + k, column[within] * stride + k + 1]
    )
    amount = np.concatenate([delta[below], delta[within] * (1.0 - f), delta[within] * f])
    ramps = np.bincount(flat, weights=amount * weight, minlength=n_columns * stride)
    return np.cumsum(ramps.reshape(n_columns, stride), axis=1)[:, :resolution]


def volume_fraction(
    vertices_vox: np.ndarray,
    faces: np.ndarray,
    resolution: int,
    rays_per_voxel: int = DEFAULT_RAYS_PER_VOXEL,
    engine: str = "auto",
) -> np.ndarray:
    """Volume fraction per voxel by S × S supersampled column rays with analytic z-overlap."""
    s = int(rays_per_voxel)
    ri, rj, z, delta = _column_hits(vertices_vox, faces, resolution, s, 0.5, engine)
    column = (ri // s) * resolution + rj // s
    ramp_sums = kernels.ramp_sums if _use_compiled(engine) else _column_ramp_sums
    fraction = ramp_sums(column, z, delta, resolution * resolution, resolution, 1.0 / (s * s))
    # An inward-oriented mesh gives negative lengths everywhere: fix the orientation globally.
    if fraction.sum() < 0:
        fraction = -fraction
    return np.clip(fraction, 0.0, 1.0).reshape((resolution,) * 3)


def inside_voxel_centres(
    vertices_vox: np.ndarray, faces: np.ndarray, resolution: int, engine: str = "auto"
) -> np.ndarray:
    """Whether each voxel centre lies inside the body (non-zero winding on the centre ray)."""
    ri, rj, z, delta = _column_hits(vertices_vox, faces, resolution, 1, 0.5, engine)
    ray_id = ri * resolution + rj
    rays, inverse = np.unique(ray_id, return_inverse=True)
    steps = np.zeros((len(rays), resolution + 1))
    # Winding just above a hit changes by delta; a centre at k + 0.5 sees hits with z < k + 0.5.
    k = np.clip(np.floor(z + 0.5).astype(np.int64), 0, resolution)
    np.add.at(steps, (inverse, k), delta)
    winding = np.cumsum(steps, axis=1)[:, :resolution]
    if winding.sum() < 0:
        winding = -winding
    inside = np.zeros((resolution * resolution, resolution), dtype=bool)
    inside[rays] = winding > 0.5
    return inside.reshape(resolution, resolution, resolution)


def _closest_point_distance(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Euclidean distance from points p to triangles (a, b, c), row-wise (Ericson, RTCD §5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[:, None] + ac * w[:, None]  # interior of the face
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    regions = [
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        a + ab * t_ab[:, None],
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        a + ac * t_ac[:, None],
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
        b + (c - b) * t_bc[:, None],
        (d6 >= 0) & (d5 <= d6),
        c,
        (d3 >= 0) & (d4 <= d3),
        b,
        (d1 <= 0) & (d2 <= 0),
        a,
    ]
    # Later regions (vertices) take precedence over earlier ones (edges), as in Ericson's order.
    for mask, point in zip(regions[0::2], regions[1::2]):
        closest = np.where(mask[:, None], point, closest)
    return np.linalg.norm(p - closest, axis=1)


def _surface_samples(tri: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on every triangle, no point of a triangle farther than `spacing` from one of them.

    A triangle with longest edge e is cut into n = ceil(e / spacing) parts per edge and sampled
    at the barycentric lattice; returns (points (P, 3), triangle index (P,)).
    """
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    parts = np.maximum(np.ceil(edges / spacing), 1).astype(np.int64)
    points, owners = [], []
    for n in np.unique(parts):
        members = np.nonzero(parts == n)[0]
        u, v = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = u + v <= n
        bary = np.stack([n - u[keep] - v[keep], u[keep], v[keep]], axis=1) / n  # (Q, 3)
        pts = np.einsum("qk,tkd->tqd", bary, tri[members])
        points.append(pts.reshape(-1, 3))
        owners.append(np.repeat(members, len(bary)))
    return np.concatenate(points), np.concatenate(owners)


def unsigned_distance_band(
    vertices_vox: np.ndarray,
    faces: np.ndarray,
    resolution: int,
    band_voxels: float,
    candidates: int = 8,
    sample_spacing_voxels: float = 1.0,
    engine: str = "auto",
) -> np.ndarray:
    """Distance (voxel units) from each voxel centre to the mesh within `band_voxels`.

    Centres farther than the band keep `band_voxels`. Compiled engine: exact, every centre
    against every triangle whose bounding box it is within the band of (`candidates` and
    `sample_spacing_voxels` unused). Reference engine: for a centre in the band, the triangles
    owning its `candidates` nearest surface samples are measured exactly (point–triangle
    distance) and the smallest wins; the nearest triangle is among them unless more than
    `candidates` samples of other triangles lie closer than `sample_spacing_voxels` beyond the
    true distance, and even then the error is below `sample_spacing_voxels`. It computes in
    float32, which on long coarse triangles (an unloaded plank's 12-triangle box, 60 voxels
    long) is off by up to 0.14 voxel; against the exact compiled engine it differed by up to
    0.09 voxel on a loaded 64³ bridge mesh and 2e-6 on a wheel-on-foam mesh.
    """
    tri = vertices_vox[faces]
    if _use_compiled(engine):
        return kernels.distance_band(tri, resolution, band_voxels)
    from scipy import ndimage
    from scipy.spatial import cKDTree

    distance = np.full((resolution,) * 3, float(band_voxels))
    samples, owner = _surface_samples(tri, sample_spacing_voxels)
    cell = np.floor(samples).astype(np.int64)
    ok = np.all((cell >= -1) & (cell <= resolution), axis=1)
    near = np.zeros((resolution + 2,) * 3, dtype=bool)
    near[tuple((cell[ok] + 1).T)] = True
    reach = 2 * int(np.ceil(band_voxels + sample_spacing_voxels)) + 1
    band = ndimage.maximum_filter(near, size=reach, mode="constant")[1:-1, 1:-1, 1:-1]
    centres_idx = np.argwhere(band)
    if len(centres_idx) == 0:
        return distance
    centres = centres_idx + 0.5
    if len(tri) <= int(candidates):
        # Few triangles (a box): measure every one, exactly.
        c_idx = np.repeat(np.arange(len(centres)), len(tri))
        t_idx = np.tile(np.arange(len(tri)), len(centres))
    else:
        k = min(int(candidates), len(samples))
        _, nearest = cKDTree(samples, leafsize=64).query(centres, k=k)
        owners = np.sort(owner[nearest].reshape(len(centres), k), axis=1)
        distinct = np.ones(owners.shape, dtype=bool)
        distinct[:, 1:] = owners[:, 1:] != owners[:, :-1]
        c_idx, t_idx = np.nonzero(distinct)[0], owners[distinct]
    # float32 is exact enough in voxel units (grids of ≤ a few hundred voxels) and faster.
    tri32, centres32 = tri.astype(np.float32), centres.astype(np.float32)
    d = _closest_point_distance(centres32[c_idx], tri32[t_idx, 0], tri32[t_idx, 1], tri32[t_idx, 2])
    best = np.full(len(centres), np.inf)
    np.minimum.at(best, c_idx, d.astype(np.float64))
    distance[tuple(centres_idx.T)] = np.minimum(best, band_voxels)
    return distance


def _vertex_voxels(vertices_vox: np.ndarray, resolution: int) -> np.ndarray:
    occupied = np.zeros((resolution,) * 3, dtype=bool)
    idx = np.floor(vertices_vox).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < resolution), axis=1)
    idx = idx[ok]
    occupied[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return occupied


def voxelize_mesh(
    mesh,
    grid: GridSpec,
    truncation_voxels: float = 3.0,
    rays_per_voxel: int = DEFAULT_RAYS_PER_VOXEL,
    engine: str = "auto",
) -> VoxelGrids:
    """Fraction, conservative binary and TSDF grids of a closed triangle mesh on `grid`.

    The mesh should be closed (watertight); its orientation may be outward or inward. Parts
    outside the grid are cut off. `engine` picks the compiled kernels or the numpy reference
    (see `rasterize_triangles`): identical fraction and binary grids; the reference's TSDF is
    off by up to ~0.14 voxel from its float32 arithmetic (see `unsigned_distance_band`).
    """
    if not truncation_voxels > 0:
        raise UserError(f"truncation_voxels must be positive, got {truncation_voxels!r}")
    if int(rays_per_voxel) != rays_per_voxel or rays_per_voxel < 1:
        raise UserError(f"rays_per_voxel must be a positive integer, got {rays_per_voxel!r}")
    vertices, faces = _mesh_arrays(mesh)
    vertices_vox = grid.to_voxel(vertices)
    r = grid.resolution
    fraction = volume_fraction(vertices_vox, faces, r, int(rays_per_voxel), engine)
    fraction[fraction <= _FRACTION_EPS] = 0.0
    binary = fraction > 0
    if not binary.any():
        # A body narrower than the ray spacing: fall back to the voxels holding its vertices.
        binary = _vertex_voxels(vertices_vox, r)
    distance = unsigned_distance_band(vertices_vox, faces, r, float(truncation_voxels),
                                      engine=engine)
    inside = inside_voxel_centres(vertices_vox, faces, r, engine)
    tsdf = np.where(inside, -distance, distance)
    return VoxelGrids(
        fraction=fraction.astype(np.float32),
        binary=binary,
        tsdf=np.clip(tsdf, -truncation_voxels, truncation_voxels).astype(np.float32),
        truncation_voxels=float(truncation_voxels),
    )
