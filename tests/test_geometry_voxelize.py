"""Voxelisation: volume, position, binary rule, TSDF and tie breaking against analytic boxes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from defonet.errors import UserError
from defonet.geometry.grid import GridSpec
from defonet.geometry.readout import surface_heights_voxels
from defonet.geometry.voxelize import rasterize_triangles, voxelize_mesh


def box_mesh(lower, upper) -> trimesh.Trimesh:
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    box = trimesh.creation.box(extents=upper - lower)
    box.apply_translation((lower + upper) / 2)
    return box


def box_sdf_vox(grid: GridSpec, lower, upper) -> np.ndarray:
    """Analytic signed distance (voxel units) of every voxel centre to an axis-aligned box."""
    c = np.stack(np.meshgrid(*[grid.centres_m(a) for a in range(3)], indexing="ij"), axis=-1)
    centre = (np.asarray(lower) + np.asarray(upper)) / 2
    half = (np.asarray(upper) - np.asarray(lower)) / 2
    q = np.abs(c - centre) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0)
    return (outside + inside) / grid.pitch_m


GRID = GridSpec(32, (-0.1, -0.2, -0.2), 0.4 / 32)


@pytest.mark.parametrize("trial", range(2))
def test_plank_sized_box_volume_and_centroid_match_analytic(rng, trial):
    # the dataset's scale: 64³ voxels of 1 cm, a plank of 0.3–0.6 m × 0.2–0.3 m × 4–30 mm
    grid = GridSpec(64, (-0.0225, -0.3225, -0.3225), 0.01)
    size = rng.uniform([0.3, 0.2, 0.004], [0.6, 0.3, 0.03])
    centre = rng.uniform(-0.01, 0.01, 3) + np.array([0.3, 0.0, 0.0])
    grids = voxelize_mesh(box_mesh(centre - size / 2, centre + size / 2), grid)
    assert grids.fraction.sum() * grid.pitch_m**3 == pytest.approx(np.prod(size), rel=0.005)
    centres = np.stack(np.meshgrid(*[grid.centres_m(a) for a in range(3)], indexing="ij"), -1)
    centroid = (grids.fraction[..., None] * centres).sum(axis=(0, 1, 2)) / grids.fraction.sum()
    assert np.all(np.abs(centroid - centre) / grid.pitch_m < 0.1)


@pytest.mark.parametrize("rays", [2, 4, 8])
def test_volume_error_is_bounded_by_the_ray_spacing(rng, rays):
    # z is integrated exactly; x and y are sampled every 1/rays voxel, so each horizontal extent
    # of L voxels is measured to within one ray spacing: relative error <= 1/(rays*L) per axis.
    for _ in range(3):
        size = rng.uniform([0.1, 0.08, 0.01], [0.3, 0.2, 0.08])
        centre = rng.uniform(-0.03, 0.03, 3) + np.array([0.1, 0.0, 0.0])
        grids = voxelize_mesh(
            box_mesh(centre - size / 2, centre + size / 2), GRID, rays_per_voxel=rays
        )
        bound = sum(1.0 / (rays * size[a] / GRID.pitch_m) for a in (0, 1))
        volume = grids.fraction.sum() * GRID.pitch_m**3
        assert abs(volume / np.prod(size) - 1) <= bound * 1.01


def test_volume_is_exact_when_the_sides_sit_between_rays(rng):
    # x, y faces halfway between rays (ray spacing 1/8 voxel): only z is left, and it is exact
    grid = GridSpec(16, (0.0, 0.0, 0.0), 1.0 / 16)
    step = grid.pitch_m / 8
    lower = np.array([9 * step, 20 * step, 0.123456])
    upper = np.array([70 * step, 95 * step, 0.654321])
    grids = voxelize_mesh(box_mesh(lower, upper), grid)
    assert grids.fraction.sum() * grid.pitch_m**3 == pytest.approx(np.prod(upper - lower), rel=1e-6)


def test_binary_is_exactly_the_voxels_the_box_overlaps(rng):
    lower = np.array([0.013, -0.071, -0.0333])
    upper = np.array([0.241, 0.052, 0.0111])
    grids = voxelize_mesh(box_mesh(lower, upper), GRID)
    lo = np.floor(GRID.to_voxel(lower)).astype(int)
    hi = np.ceil(GRID.to_voxel(upper)).astype(int)
    expected = np.zeros(GRID.shape, bool)
    expected[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
    assert np.array_equal(grids.binary, expected)
    assert np.all(grids.fraction[~expected] == 0)
    assert np.all(
        grids.fraction[lo[0] + 1 : hi[0] - 1, lo[1] + 1 : hi[1] - 1, lo[2] + 1 : hi[2] - 1] > 0.999
    )


def test_tsdf_matches_analytic_distance_inside_band():
    lower = np.array([0.021, -0.083, -0.0417])
    upper = np.array([0.233, 0.061, 0.0205])
    grids = voxelize_mesh(box_mesh(lower, upper), GRID, truncation_voxels=3.0)
    analytic = box_sdf_vox(GRID, lower, upper)
    band = np.abs(analytic) < 2.9
    assert band.sum() > 1000
    assert np.max(np.abs(grids.tsdf[band] - analytic[band])) < 0.05
    assert np.all(np.abs(grids.tsdf[~band]) > 2.85)
    assert grids.tsdf.min() >= -3.0 and grids.tsdf.max() <= 3.0


def test_inverted_mesh_gives_the_same_grids():
    mesh = box_mesh([0.0, -0.05, -0.02], [0.2, 0.07, 0.03])
    inverted = mesh.copy()
    inverted.invert()
    a, b = voxelize_mesh(mesh, GRID), voxelize_mesh(inverted, GRID)
    assert np.allclose(a.fraction, b.fraction) and np.array_equal(a.binary, b.binary)
    assert np.allclose(a.tsdf, b.tsdf)


@pytest.mark.parametrize("offset_vox", [0.05, 0.3, 0.62, 0.9])
def test_board_thinner_than_a_voxel_is_never_empty_and_tsdf_locates_it(offset_vox):
    grid = GridSpec(16, (0.0, 0.0, 0.0), 1.0 / 16)
    thickness_vox = 0.35
    bottom_vox = 7.0 + offset_vox
    top_vox = bottom_vox + thickness_vox
    mesh = box_mesh([0.25, 0.25, bottom_vox * grid.pitch_m], [0.75, 0.75, top_vox * grid.pitch_m])
    grids = voxelize_mesh(mesh, grid)
    assert grids.binary.any() and grids.fraction.max() < 0.5
    assert grids.fraction.sum() * grid.pitch_m**3 == pytest.approx(mesh.volume, rel=1e-6)
    heights = surface_heights_voxels(grids.tsdf, "tsdf")
    interior = heights[5:11, 5:11]
    assert np.max(np.abs(interior - top_vox)) < 0.05


def test_faces_on_voxel_centre_and_boundary_planes_are_exact():
    grid = GridSpec(16, (0.0, 0.0, 0.0), 1.0 / 16)
    p = grid.pitch_m
    # z faces exactly on voxel-centre planes (k + 0.5): half voxels at both ends.
    on_centres = voxelize_mesh(box_mesh([3 * p, 3 * p, 2.5 * p], [9 * p, 8 * p, 5.5 * p]), grid)
    column = on_centres.fraction[5, 5]
    assert np.allclose(column[[2, 5]], 0.5) and np.allclose(column[[3, 4]], 1.0)
    assert np.array_equal(np.nonzero(on_centres.binary[5, 5])[0], [2, 3, 4, 5])
    assert np.all(np.abs(on_centres.tsdf[5, 5, [2, 5]]) < 1e-6)
    # all faces exactly on voxel boundaries: whole voxels, no neighbour touched.
    on_bounds = voxelize_mesh(box_mesh([3 * p, 3 * p, 2 * p], [9 * p, 8 * p, 6 * p]), grid)
    expected = np.zeros(grid.shape, bool)
    expected[3:9, 3:8, 2:6] = True
    assert np.array_equal(on_bounds.binary, expected)
    assert np.allclose(on_bounds.fraction[expected], 1.0) and np.all(
        on_bounds.fraction[~expected] == 0
    )


def test_rays_on_shared_edges_count_exactly_once():
    # Box corners on the ray lattice (rays at (i + 0.5) / 4 voxel): the rays along its sides and
    # along each face's diagonal lie exactly on triangle edges. Half-open tie breaking must give
    # the exact ray-count volume.
    grid = GridSpec(16, (0.0, 0.0, 0.0), 1.0 / 16)
    ray = grid.pitch_m / 4
    lower = np.array([8.5 * ray, 12.5 * ray, 0.2])
    upper = lower + np.array([24 * ray, 24 * ray, 0.3])
    grids = voxelize_mesh(box_mesh(lower, upper), grid, rays_per_voxel=4)
    assert grids.fraction.sum() * grid.pitch_m**3 == pytest.approx(np.prod(upper - lower), rel=1e-6)
    assert grids.fraction.max() <= 1.0 + 1e-12


def test_rasterizer_assigns_each_point_of_a_triangle_fan_once():
    # Eight triangles around a vertex that sits on a lattice point; every lattice point of the
    # covered square belongs to exactly one triangle.
    centre = np.array([4.0, 4.0])
    angles = np.arange(8) * np.pi / 4
    ring = centre + 4 * np.stack(
        [np.sign(np.round(np.cos(angles), 6)), np.sign(np.round(np.sin(angles), 6))], axis=1
    )
    tris = np.stack([np.repeat(centre[None], 8, 0), ring, np.roll(ring, -1, axis=0)], axis=1)
    hits = rasterize_triangles(tris, 9, 9)
    counts = np.zeros((9, 9), int)
    np.add.at(counts, (hits.i, hits.j), 1)
    # half-open square: the lower/left boundary is in, the upper/right one out
    assert np.all(counts[:8, :8] == 1) and counts[8].sum() == 0 and counts[:, 8].sum() == 0
    assert np.allclose(hits.weights.sum(axis=1), 1.0)


def test_bad_arguments_are_user_errors():
    mesh = box_mesh([0, 0, 0], [0.1, 0.1, 0.1])
    with pytest.raises(UserError, match="truncation"):
        voxelize_mesh(mesh, GRID, truncation_voxels=0)
    with pytest.raises(UserError, match="rays_per_voxel"):
        voxelize_mesh(mesh, GRID, rays_per_voxel=0)


def brute_force_distance_vox(vertices_vox, faces, resolution):
    """Reference: exact distance of every voxel centre to every triangle (tiny grids only)."""
    from defonet.geometry.voxelize import _closest_point_distance

    centres = np.argwhere(np.ones((resolution,) * 3, bool)) + 0.5
    tri = vertices_vox[faces]
    best = np.full(len(centres), np.inf)
    for a, b, c in tri:
        n = len(centres)
        best = np.minimum(
            best,
            _closest_point_distance(
                centres,
                np.repeat(a[None], n, 0),
                np.repeat(b[None], n, 0),
                np.repeat(c[None], n, 0),
            ),
        )
    return best.reshape((resolution,) * 3)


def test_tsdf_of_a_bent_fine_mesh_matches_brute_force():
    grid = GridSpec(20, (-0.05, -0.35, -0.35), 0.7 / 20)
    mesh = box_mesh([0.0, -0.15, -0.04], [0.6, 0.15, 0.0])
    for _ in range(3):
        mesh = mesh.subdivide()
    vertices = mesh.vertices.copy()
    vertices[:, 2] -= 0.06 * np.sin(np.pi * vertices[:, 0] / 0.6)  # a smooth sag, ~1.7 voxels
    mesh = trimesh.Trimesh(vertices, mesh.faces, process=False)
    grids = voxelize_mesh(mesh, grid, truncation_voxels=3.0)
    reference = brute_force_distance_vox(grid.to_voxel(mesh.vertices), np.asarray(mesh.faces), 20)
    band = reference < 2.95
    assert np.max(np.abs(np.abs(grids.tsdf[band]) - reference[band])) < 0.02
    # the sign says inside/outside: compare with the analytic body away from the surface
    x, y, z = grid.to_metres(np.argwhere(band) + 0.5).T
    top = -0.06 * np.sin(np.pi * x / 0.6)
    inside = (x > 0) & (x < 0.6) & (np.abs(y) < 0.15) & (z < top) & (z > top - 0.04)
    clear = reference[band] > 0.1
    assert np.array_equal((grids.tsdf[band] < 0)[clear], inside[clear])
