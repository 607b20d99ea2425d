"""A rigid wheel pressed into hyperelastic foam, against closed forms and its own limits.

Closed forms: the hyperfoam law's uniaxial stress–stretch curve, Hertz's sphere on a half
space, and the linear-elastic FEM of the same contact at small loads. Numerics: force balance
(contact reactions, and independently the floor's reaction) and mesh convergence.
"""

from __future__ import annotations

import numpy as np
import pytest

from defonet.errors import ConfigError, DataError
from defonet.physics.contact import Block, ContactMesh, build_model
from defonet.physics.fem import solve_wheel_path
from defonet.physics.hyperelastic import Hyperfoam, LinearElastic, material_law
from defonet.physics.materials import Material, get_material
from defonet.physics.scenes import WheelOnFoamScene
from defonet.physics.wheels import Ball, FlatPunch

FOAM = get_material("pu_foam_soft")


def foam_law() -> Hyperfoam:
    return material_law(FOAM, "hyperelastic")


def test_hyperfoam_tangent_is_the_derivative_of_its_stress():
    law = foam_law()
    rng = np.random.default_rng(0)
    f = np.eye(3) + 0.2 * rng.normal(size=(3, 3))
    df = rng.normal(size=(3, 3))
    eps = 1e-6
    numeric = (law.stress_and_terms((f + eps * df)[None])[0][0]
               - law.stress_and_terms((f - eps * df)[None])[0][0]) / (2 * eps)
    analytic = np.einsum("ijkl,kl->ij", law.tangent(f[None])[0], df)
    assert np.abs(numeric - analytic).max() <= 1e-6 * np.abs(analytic).max()


def test_hyperfoam_linearises_to_hookes_law_with_the_same_e_and_nu():
    f = np.eye(3)[None]
    hyper = material_law(FOAM, "hyperelastic").tangent(f)
    linear = material_law(FOAM, "linear").tangent(f)
    assert np.allclose(hyper, linear, rtol=1e-12, atol=1e-9 * FOAM.youngs_modulus_pa)


@pytest.mark.parametrize("stretch", [0.9, 0.7, 0.5])
def test_uniaxial_compression_matches_the_closed_form_stress_stretch_curve(stretch):
    """A block between a frictionless flat punch and a frictionless floor deforms
    homogeneously: the FEM's force per area must follow P(λ) = μ(λ − J^(−2β)/λ)."""
    law = foam_law()
    side_m = 0.01
    # A quarter of the block: symmetry planes x = 0 (roller) and y = 0, free outer faces.
    block = Block((0.0, side_m), side_m, side_m, (False, True, True), floor="frictionless")
    model = build_model(block, FlatPunch(2 * side_m, 2 * side_m), law,
                        ContactMesh(side_m / 2, side_m, 1.4, side_m))
    stress_pa, lateral = law.uniaxial_nominal_stress_pa(stretch)
    # The model mirrors y; the quarter carries half of the half block's force.
    force_n = -stress_pa * side_m * side_m * 2
    step = model.path([force_n / 3, 2 * force_n / 3, force_n], first_sink_m=1e-4)[-1]
    assert 1 - step.sink_m / side_m == pytest.approx(stretch, rel=0.01)
    ux = step.displacement_m[0][model.bricks.lattice_dofs[-1, 0, -1]]
    assert 1 + ux / side_m == pytest.approx(lateral, rel=0.01)
    assert step.floor_reaction_n == pytest.approx(force_n, rel=0.005)


def hertz_model(law, fine_step_m=0.0009, reach_m=0.0055):
    """A quarter block, 8 cm on each side, under a 25 mm ball; fine at the contact."""
    block = Block((0.0, 0.08), 0.08, 0.08, (False, True, True))
    return build_model(block, Ball(0.025), law, ContactMesh(fine_step_m, 0.025, 1.6, reach_m,
                                                            (reach_m, reach_m)))


def test_a_ball_on_a_thick_block_follows_hertz_and_sinks_sub_linearly():
    e, nu, radius = FOAM.youngs_modulus_pa, FOAM.poisson_ratio, 0.025
    model = hertz_model(foam_law())
    sinks_m = np.array([0.5e-3, 1e-3])
    forces_n = 4 / 3 * e / (1 - nu**2) * np.sqrt(radius) * sinks_m**1.5
    # The quarter model carries a quarter: `path` takes the half model's (mirrored) force.
    steps = model.path(forces_n / 2, first_sink_m=1e-4)
    for sink, step in zip(sinks_m, steps):
        assert step.sink_m == pytest.approx(sink, rel=0.05)
        area = 2 * step.contact_area_m2  # the mirrored half, mirrored again in x
        assert np.sqrt(area / np.pi) == pytest.approx(np.sqrt(radius * sink), rel=0.05)
        assert step.max_log_strain < 0.15
    # Sub-linear: the contact grows with the load (Hertz: δ ∝ F^(2/3)).
    exponent = np.log(steps[1].sink_m / steps[0].sink_m) / np.log(forces_n[1] / forces_n[0])
    assert 0.55 < exponent < 0.8


def castor_scene(**kwargs) -> WheelOnFoamScene:
    args = dict(board_length_m=0.4, board_width_m=0.4, thickness_m=0.08, material=FOAM,
                wheel="castor", force_n=1.0, contact_x_m=0.2)
    args.update(kwargs)
    return WheelOnFoamScene(**args)


def test_small_loads_match_the_linear_fem_of_the_same_contact():
    force_n = 0.005
    coarse = dict(fine_step_m=0.008, coarse_step_m=0.03)  # the same mesh for both laws
    hyper = solve_wheel_path(castor_scene(**coarse), [force_n])[0]
    linear = solve_wheel_path(castor_scene(physics_model="linear", **coarse), [force_n])[0]
    assert hyper.max_strain < 0.02 and linear.max_strain < 0.02
    assert hyper.max_deflection_m == pytest.approx(linear.max_deflection_m, rel=0.02)


@pytest.fixture(scope="module")
def castor_path():
    forces_n = [9.27, 16.6]  # the castor's share of the robot, unloaded and with 5 kg
    return forces_n, solve_wheel_path(castor_scene(), forces_n)


def test_contact_reactions_and_the_floor_balance_the_wheels_force(castor_path):
    forces_n, solutions = castor_path
    for force_n, solution in zip(forces_n, solutions):
        contact = solution.contact
        assert contact["force_n"] == pytest.approx(force_n, rel=1e-4)
        assert contact["floor_reaction_n"] == pytest.approx(force_n, rel=0.005)
        # The deepest point is under the wheel, and the patch grew with the load.
        assert solution.max_deflection_x_m == pytest.approx(0.0, abs=0.005)
        assert solution.max_deflection_m == pytest.approx(contact["sink_m"], rel=1e-6)
    first, second = (s.contact for s in solutions)
    assert second["contact_area_m2"] > 1.2 * first["contact_area_m2"]
    # Sub-linear in force: the patch grows, and the foam stiffens as it compresses.
    assert second["sink_m"] / first["sink_m"] < forces_n[1] / forces_n[0]


def test_the_sink_is_mesh_converged(castor_path):
    forces_n, solutions = castor_path
    fine = solve_wheel_path(castor_scene(fine_step_m=0.0035, coarse_step_m=0.015), forces_n)
    for coarse, refined in zip(solutions, fine):
        assert refined.n_unknowns > 1.5 * coarse.n_unknowns
        assert coarse.max_deflection_m == pytest.approx(refined.max_deflection_m, rel=0.02)


def test_a_wheel_that_misses_the_board_is_one_line():
    with pytest.raises(ConfigError, match="misses") as info:
        castor_scene(contact_x_m=0.01)
    assert "\n" not in str(info.value)


def test_a_force_the_foam_cannot_carry_is_one_line():
    with pytest.raises(DataError, match="cannot carry") as info:
        solve_wheel_path(castor_scene(thickness_m=0.04, fine_step_m=0.01, coarse_step_m=0.03),
                         [500.0])
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("material, culprit", [
    (lambda: Material("auxetic", 60e3, -0.2, 30.0), "poisson_ratio"),
    (lambda: Material("rubber", 60e3, 0.5, 30.0), "poisson_ratio"),
    (lambda: Material("nothing", 0.0, 0.3, 30.0), "youngs_modulus_pa"),
])
def test_a_non_physical_material_is_one_line(material, culprit):
    with pytest.raises(ConfigError, match=culprit) as info:
        castor_scene(material=material())
    assert "\n" not in str(info.value)


def test_linear_law_is_selectable_and_unknown_models_are_refused():
    assert isinstance(material_law(FOAM, "linear"), LinearElastic)
    with pytest.raises(ConfigError, match="physics.model"):
        castor_scene(physics_model="plastic")


@pytest.mark.parametrize("with_guess", [False, True])
def test_the_jacobi_cg_gives_scipys_iterates_to_the_last_bit(with_guess):
    """The solver's CG replaces scipy's `cg` with a Jacobi preconditioner without changing a
    bit of the solution (so the foam dataset stays byte-identical), and finds it."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from defonet.physics.contact import jacobi_cg

    rng = np.random.default_rng(3)
    n = 400
    lower = sp.random(n, n, density=0.01, random_state=rng)
    matrix = (lower @ lower.T + sp.diags(rng.uniform(0.5, 2.0, n))).tocsr()
    rhs = rng.normal(size=n)
    rhs[::7] = 0.0  # exact zeros, where a product could leave −0.0
    guess = rng.normal(size=n) if with_guess else None
    ours, converged = jacobi_cg(matrix, rhs, guess, rtol=1e-6, atol=1e-12, maxiter=20 * n)
    theirs, info = spla.cg(matrix, rhs, x0=guess, M=sp.diags(1.0 / matrix.diagonal()),
                           rtol=1e-6, atol=1e-12, maxiter=20 * n)
    assert converged and info == 0
    assert ours.tobytes() == theirs.tobytes()
    assert np.linalg.norm(matrix @ ours - rhs) <= 1e-6 * np.linalg.norm(rhs)
    _, stopped = jacobi_cg(matrix, rhs, guess, rtol=1e-12, atol=0.0, maxiter=3)
    assert not stopped
