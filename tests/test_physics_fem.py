"""The bridge FEM against closed-form Euler–Bernoulli theory and against stock scikit-fem."""

from __future__ import annotations

import numpy as np
import pytest

from defonet.physics import beam
from defonet.physics.assembly import assemble_stiffness, stock_stiffness
from defonet.physics.fem import solve
from defonet.physics.materials import Material, get_material
from defonet.physics.mesh import brick_mesh
from defonet.physics.scenes import BridgeScene

WIDTH_M = 0.3


def strip_scene(length_m, position_m, material="plywood", thickness_m=0.006, force_n=110.85,
                **kw):
    """A full-width 4 cm strip load: the case beam theory describes."""
    return BridgeScene(length_m, WIDTH_M, thickness_m, material, force_n, position_m,
                       load_patch_m=(0.04, WIDTH_M), **kw)


def beam_reference(scene):
    return beam.max_deflection_m(scene.length_m, scene.force_n, scene.load_position_m,
                                 scene.material.youngs_modulus_pa, scene.second_moment_m4,
                                 patch_length_m=scene.load_patch_m[0])


@pytest.mark.parametrize("quadratic", [False, True])
def test_fast_brick_assembly_equals_stock_assembly(quadratic):
    # Unequal element sizes on every axis, so the per-size scaling is exercised.
    bricks = brick_mesh(np.array([0.0, 0.1, 0.25]), np.array([0.0, 0.04, 0.1]),
                        np.array([-0.01, 0.0]) if quadratic else np.array([-0.02, -0.005, 0.0]),
                        quadratic=quadratic)
    material = get_material("aluminium")
    fast = assemble_stiffness(bricks, material.lame_lambda_pa, material.shear_modulus_pa)
    stock = stock_stiffness(bricks, material.lame_lambda_pa, material.shear_modulus_pa)
    assert fast.shape == stock.shape
    assert abs(fast - stock).max() <= 1e-12 * abs(stock).max()


@pytest.mark.parametrize(
    "length_m, position_m, material, thickness_m",
    [(0.6, 0.1, "plywood", 0.006), (0.6, 0.2, "plywood", 0.006), (0.6, 0.3, "plywood", 0.006),
     (0.6, 0.2, "aluminium", 0.005), (0.6, 0.3, "aluminium", 0.005),
     (1.3, 0.2, "plywood", 0.008), (1.3, 0.65, "aluminium", 0.008)],
)
def test_max_deflection_matches_euler_bernoulli(length_m, position_m, material, thickness_m):
    scene = strip_scene(length_m, position_m, material, thickness_m)
    solution = solve(scene)
    expected_m, expected_x_m = beam_reference(scene)
    # Within 3 %: the residual is the plate's Poisson effect — anticlastic curvature lets the free
    # edges, where the maximum is taken, sag ~2 % more (see the nu = 0 test below).
    assert solution.max_deflection_m == pytest.approx(expected_m, rel=0.03)
    # The maximum sits between the load and mid-span, where beam theory puts it.
    assert solution.max_deflection_x_m == pytest.approx(expected_x_m, abs=0.01 * length_m)


def test_without_poisson_effect_fem_matches_beam_theory_closely():
    # With nu = 0 a plate bends like a beam: the ~2 % gap above is the Poisson (plate) effect.
    no_poisson = Material("plywood_nu0", 5.8e9, 0.0, 550.0)
    scene = strip_scene(0.6, 0.3, no_poisson)
    expected_m, _ = beam_reference(scene)
    with_poisson = solve(strip_scene(0.6, 0.3, "plywood")).max_deflection_m
    without = solve(scene).max_deflection_m
    assert abs(without / expected_m - 1) < 0.005
    assert abs(without / expected_m - 1) < abs(with_poisson / expected_m - 1)


def test_deflection_is_linear_in_force_and_inverse_in_stiffness():
    base = solve(strip_scene(0.6, 0.2)).max_deflection_m
    double_force = solve(strip_scene(0.6, 0.2, force_n=2 * 110.85)).max_deflection_m
    plywood = get_material("plywood")
    stiffer = Material("plywood_x2", 2 * plywood.youngs_modulus_pa, plywood.poisson_ratio, 550.0)
    double_modulus = solve(strip_scene(0.6, 0.2, stiffer)).max_deflection_m
    assert double_force == pytest.approx(2 * base, rel=1e-9)
    assert double_modulus == pytest.approx(base / 2, rel=1e-9)


def test_mid_span_load_gives_symmetric_profile():
    solution = solve(strip_scene(0.6, 0.3))
    x, profile = solution.profile_x_m, solution.profile_m
    np.testing.assert_allclose(x[::-1], 0.6 - x, atol=1e-12)
    # Pin (ux held along the whole edge) and roller differ slightly for a plate: the pin resists
    # the anticlastic warping of its edge, so the mirror image agrees to 0.2 % of the peak.
    np.testing.assert_allclose(profile[::-1], profile, rtol=0, atol=2e-3 * profile.max())
    assert solution.max_deflection_x_m == pytest.approx(0.3, abs=1e-3)
    # Anticlastic bending (Poisson): the free edges sag a few per cent more than the centre line.
    assert profile.max() <= solution.max_deflection_m
    assert profile.max() > 0.9 * solution.max_deflection_m


def test_mesh_refinement_changes_result_by_under_one_percent():
    coarse = solve(strip_scene(0.6, 0.2, elements_along=20)).max_deflection_m
    fine = solve(strip_scene(0.6, 0.2, elements_along=40, elements_across=12)).max_deflection_m
    assert abs(fine / coarse - 1) < 0.01


def test_deformed_surface_is_closed_and_sags_under_the_load():
    scene = BridgeScene(0.6, WIDTH_M, 0.006, "plywood", 110.85, 0.2)  # default axle patch
    solution = solve(scene)
    mesh = solution.deformed_mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    # Linear kinematics: volume is preserved to first order in the strain (0.2 % here).
    assert mesh.volume == pytest.approx(0.6 * WIDTH_M * 0.006, rel=1e-2)
    assert solution.undeformed_mesh.volume == pytest.approx(0.6 * WIDTH_M * 0.006, rel=1e-9)
    lower, upper = mesh.bounds
    assert lower[2] == pytest.approx(-0.006 - solution.max_deflection_m, abs=2e-4)
    # Supports hold the bottom edges at z = -thickness.
    bottom_ends = (np.isclose(solution.points_m[0], 0) | np.isclose(solution.points_m[0], 0.6)) & \
        np.isclose(solution.points_m[2], -0.006)
    np.testing.assert_allclose(solution.displacement_m[2][bottom_ends], 0.0, atol=1e-15)
    assert solution.n_unknowns == solution.displacement_m.size
    # Bending strain of the robot-loaded plank: far inside the linear range, and ~ 6 δ t / L²
    # at the surface (the beam's curvature times half the thickness).
    bending_strain = 6 * solution.max_deflection_m * 0.006 / 0.6**2
    assert solution.max_strain < 0.01
    assert solution.max_strain == pytest.approx(bending_strain, rel=0.5)


def test_patch_load_off_mesh_lines_is_exact_and_matches_facet_assembly():
    from defonet.physics.assembly import patch_pressure_load_z, pressure_load_z

    # Patch edges on mesh lines: the lattice integration equals scikit-fem's facet assembly.
    bricks = brick_mesh(np.array([0.0, 0.1, 0.2, 0.3]), np.array([-0.1, 0.0, 0.1]),
                        np.array([-0.01, 0.0]), quadratic=True)
    facets = bricks.mesh.facets_satisfying(
        lambda x: (x[2] > -1e-9) & (x[0] > 0.1) & (x[0] < 0.2), boundaries_only=True)
    stock = pressure_load_z(bricks, facets, 1000.0)
    ours = patch_pressure_load_z(bricks, (0.1, 0.2, -0.1, 0.1), 1000.0)
    np.testing.assert_allclose(ours, stock, atol=1e-12 * abs(stock).max())
    # Off the mesh lines: total force and its moment (centre of pressure) are exact.
    patch = (0.137, 0.177, -0.05, 0.07)
    force = patch_pressure_load_z(bricks, patch, 1000.0)
    area = (patch[1] - patch[0]) * (patch[3] - patch[2])
    assert force.sum() == pytest.approx(-1000.0 * area, rel=1e-12)
    x = bricks.dof_points_m[0]
    assert (force[2::3] * x).sum() / force.sum() == pytest.approx((patch[0] + patch[1]) / 2,
                                                                  rel=1e-12)


def test_plank_solves_reuse_one_factorisation_across_load_positions():
    first = solve(strip_scene(0.6, 0.15))
    second = solve(strip_scene(0.6, 0.45))
    # Mirror-image loads on the same plank: mirror-image peaks (pin vs roller aside).
    assert second.max_deflection_m == pytest.approx(first.max_deflection_m, rel=2e-3)
    assert second.max_deflection_x_m == pytest.approx(0.6 - first.max_deflection_x_m, abs=2e-3)
    assert second.seconds < 0.2  # the factorisation is cached: a solve is a back-substitution
