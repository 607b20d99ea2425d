"""The compiled voxeliser (defonet.geometry.kernels) against the numpy reference it replaces.

Fraction and binary grids must be bit-identical (the datasets' bytes depend on them); the TSDF
must be the exact distance (brute force) and never farther than the reference's, whose
candidate search can only miss a nearer triangle.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from defonet.geometry import kernels
from defonet.geometry.grid import GridSpec
from defonet.geometry.voxelize import rasterize_triangles, unsigned_distance_band, voxelize_mesh
from defonet.physics.mesh import box_surface_faces, surface_trimesh
from test_geometry_voxelize import brute_force_distance_vox

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


def lattice_body(nx, ny, nz, size_m, displace) -> trimesh.Trimesh:
    """The surface of a box's point lattice (as the FEM writes it), each point moved by
    `displace(x, y, z) -> (dx, dy, dz)`."""
    axes = [np.linspace(0.0, s, n) for s, n in zip(size_m, (nx, ny, nz))]
    x, y, z = (g.reshape(-1) for g in np.meshgrid(*axes, indexing="ij"))
    points = np.stack([x, y, z]) + np.stack(displace(x, y, z))
    return surface_trimesh(points, box_surface_faces(nx, ny, nz))


def bent_plank(sag_m=0.03, twist=0.0):
    """A 60 × 30 × 0.6 cm plank, sagging like a loaded bridge, its sections rotating (the FEM's
    x displacement) and optionally twisting."""
    def displace(x, y, z):
        s = np.sin(np.pi * x / 0.6)
        slope = np.pi / 0.6 * np.cos(np.pi * x / 0.6) * sag_m
        return (-(z - 0.003) * slope, 0 * y, -sag_m * s * (1 + twist * (y - 0.15) / 0.15))
    return lattice_body(31, 11, 3, (0.6, 0.3, 0.006), displace), GridSpec(
        64, (-0.02, -0.17, -0.05), 0.01)


def dented_foam():
    """A 40 × 40 × 8 cm foam block with a wheel's dent (~1.2 cm deep) and a slight bulge."""
    def displace(x, y, z):
        r2 = (x - 0.2) ** 2 / 0.03**2 + (y - 0.2) ** 2 / 0.015**2
        dent = -0.012 * np.exp(-r2) * (z / 0.08)
        return (0.002 * (x - 0.2) * np.exp(-r2), 0 * y, dent)
    return lattice_body(41, 41, 9, (0.4, 0.4, 0.08), displace), GridSpec(
        64, (-0.12, -0.12, -0.02), 0.01)


SCENES = {"bridge": bent_plank, "twisted bridge": lambda: bent_plank(0.05, 0.3),
          "foam": dented_foam}


@pytest.mark.parametrize("name", SCENES)
def test_fraction_and_binary_are_bit_identical_to_the_reference(name):
    mesh, grid = SCENES[name]()
    compiled = voxelize_mesh(mesh, grid, 3.0, engine="compiled")
    reference = voxelize_mesh(mesh, grid, 3.0, engine="reference")
    assert compiled.fraction.sum() > 100  # the body is on the grid
    assert np.array_equal(compiled.fraction, reference.fraction)
    assert np.array_equal(compiled.binary, reference.binary)
    # the TSDF's sign comes from the same inside test; its size is checked below
    assert np.array_equal(np.sign(compiled.tsdf), np.sign(reference.tsdf))
    assert np.max(np.abs(compiled.tsdf - reference.tsdf)) <= 0.1


@pytest.mark.parametrize("name", SCENES)
def test_band_distance_is_exact_and_never_farther_than_the_reference(name):
    mesh, grid = SCENES[name]()
    vertices, faces = grid.to_voxel(mesh.vertices), np.asarray(mesh.faces)
    compiled = unsigned_distance_band(vertices, faces, grid.resolution, 3.0, engine="compiled")
    reference = unsigned_distance_band(vertices, faces, grid.resolution, 3.0, engine="reference")
    assert (compiled < 3.0).sum() > 1000
    # The reference measures real triangles, so it is an upper bound of the true distance.
    assert np.all(compiled <= reference + 1e-5)
    close = np.abs(compiled - reference) > 1e-4
    assert close.mean() < 1e-3, f"{close.sum()} centres differ from the reference by > 1e-4"


def test_band_distance_matches_brute_force_on_a_small_grid():
    grid = GridSpec(20, (-0.05, -0.35, -0.35), 0.7 / 20)
    mesh = trimesh.creation.box(extents=(0.6, 0.3, 0.04))
    mesh.apply_translation((0.3, 0.0, -0.02))
    for _ in range(3):
        mesh = mesh.subdivide()
    vertices = mesh.vertices.copy()
    vertices[:, 2] -= 0.06 * np.sin(np.pi * vertices[:, 0] / 0.6)
    vertices_vox, faces = grid.to_voxel(vertices), np.asarray(mesh.faces)
    exact = np.minimum(brute_force_distance_vox(vertices_vox, faces, 20), 3.0)
    compiled = unsigned_distance_band(vertices_vox, faces, 20, 3.0, engine="compiled")
    assert np.max(np.abs(compiled - exact)) < 1e-9


def test_rasterised_hits_are_identical_on_lattice_aligned_and_random_triangles(rng):
    # Vertices on lattice points and on half-lattice lines exercise the tie rule; random ones
    # the general case.
    aligned = rng.integers(0, 12, size=(300, 3, 2)).astype(float) / 2
    random = rng.uniform(-2, 14, size=(300, 3, 2))
    for tris in (aligned, random):
        compiled = rasterize_triangles(tris, 12, 12, engine="compiled")
        reference = rasterize_triangles(tris, 12, 12, engine="reference")
        assert len(reference.i) > 100
        for field in ("triangle", "i", "j", "weights", "orientation"):
            assert np.array_equal(getattr(compiled, field), getattr(reference, field)), field


def test_an_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="engine"):
        rasterize_triangles(np.zeros((1, 3, 2)), 4, 4, engine="fast")


def test_a_long_coarse_box_gets_the_analytic_distance():
    # The bridge's unloaded plank: 12 triangles spanning 60 voxels. The reference's float32
    # point-triangle arithmetic loses ~0.14 voxel there (products of ~60² cancel); the compiled
    # kernel works in float64.
    from test_geometry_voxelize import box_mesh, box_sdf_vox

    grid = GridSpec(64, (-0.0225, -0.1725, -0.3165), 0.01)
    lower, upper = np.array([0.0, -0.15, -0.006]), np.array([0.6, 0.15, 0.0])
    analytic = box_sdf_vox(grid, lower, upper)
    band = np.abs(analytic) < 2.9
    errors = {engine: np.max(np.abs(voxelize_mesh(box_mesh(lower, upper), grid, 3.0,
                                                  engine=engine).tsdf[band] - analytic[band]))
              for engine in ("compiled", "reference")}
    assert errors["compiled"] < 1e-5
    assert errors["reference"] > 0.05  # what the kernel fixes (if this fails, update the note)
