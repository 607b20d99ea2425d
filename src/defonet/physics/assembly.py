"""Fast linear-elasticity assembly for meshes of axis-aligned bricks.

Stock `skfem.models.elasticity.linear_elasticity` loops in Python over every pair of basis
functions — minutes for a few hundred quadratic hexes. On a brick the element stiffness only
depends on the three edge lengths h = (hx, hy, hz): with the unit-cube integrals
G_pq[a, b] = ∫ ∂_p φ_a ∂_q φ_b dξ, the physical integral is V/(h_p h_q) · G_pq. So the G's are
computed once per element type and every element matrix is a small linear combination of them
(isotropic law: K[(a,i),(b,j)] = λ ∫∂_iφ_a ∂_jφ_b + μ δ_ij Σ_k ∫∂_kφ_a ∂_kφ_b + μ ∫∂_jφ_a ∂_iφ_b).

Global vector dofs are numbered 3·s + c (s = scalar dof, c = component); this matches
scikit-fem's `ElementVector` numbering, which the tests check against stock assembly.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.sparse as sp
import skfem

from defonet.physics.mesh import BrickMesh


@lru_cache(maxsize=8)
def _unit_cube_gradient_integrals(element_name: str) -> tuple[np.ndarray, np.ndarray]:
    """(G (3, 3, n, n), local corner pattern (3, 8)) on the unit cube for one element type."""
    element = getattr(skfem, element_name)()
    cube = skfem.MeshHex.init_tensor(np.array([0.0, 1.0]), np.array([0.0, 1.0]),
                                     np.array([0.0, 1.0]))
    basis = skfem.Basis(cube, element, intorder=6)
    grads = np.stack([basis.basis[a][0].grad[:, 0, :] for a in range(basis.Nbfun)])  # (n, 3, q)
    dx = basis.dx[0]
    g = np.einsum("apq,bsq,q->psab", grads, grads, dx)
    return g, np.asarray(cube.p[:, cube.t[:, 0]])


def brick_sizes_m(bricks: BrickMesh) -> np.ndarray:
    """(n_elements, 3) edge lengths; checks every element is a brick in the reference pose."""
    mesh = bricks.mesh
    corners = mesh.p[:, mesh.t]  # (3, 8, nel)
    lower = corners.min(axis=1)
    sizes = corners.max(axis=1) - lower
    _, pattern = _unit_cube_gradient_integrals(type(bricks.element).__name__)
    mapped = lower[:, None, :] + pattern[:, :, None] * sizes[:, None, :]
    if not np.allclose(mapped, corners, rtol=0, atol=1e-9 * float(sizes.max())):
        raise RuntimeError("mesh elements are not axis-aligned bricks in the reference pose")
    return sizes.T


def element_stiffness(sizes_m: np.ndarray, lame_lambda_pa: float, shear_modulus_pa: float,
                      element_name: str) -> np.ndarray:
    """(nel, 3n, 3n) element matrices, local vector dof order (a, i) → 3a + i."""
    g, _ = _unit_cube_gradient_integrals(element_name)
    n = g.shape[-1]
    volume = np.prod(sizes_m, axis=1)
    scale = volume[:, None, None] / (sizes_m[:, :, None] * sizes_m[:, None, :])  # (nel, 3, 3)
    sg = scale[:, :, :, None, None] * g[None]  # (nel, p, q, a, b)
    laplace = np.einsum("ekkab->eab", sg)
    k = np.zeros((len(sizes_m), n, 3, n, 3))
    # λ ∂_iφ_a ∂_jφ_b  and  μ ∂_jφ_a ∂_iφ_b
    k += lame_lambda_pa * np.transpose(sg, (0, 3, 1, 4, 2))
    k += shear_modulus_pa * np.transpose(sg, (0, 3, 2, 4, 1))
    for i in range(3):
        k[:, :, i, :, i] += shear_modulus_pa * laplace
    return k.reshape(len(sizes_m), 3 * n, 3 * n)


def assemble_stiffness(bricks: BrickMesh, lame_lambda_pa: float, shear_modulus_pa: float
                       ) -> sp.csr_matrix:
    """Global stiffness (3·n_dofs square, CSR) by scattering the brick element matrices."""
    sizes = brick_sizes_m(bricks)
    # Elements of equal size share one matrix: compute each distinct brick once.
    unique_sizes, which = np.unique(np.round(sizes, 12), axis=0, return_inverse=True)
    ke = element_stiffness(unique_sizes, lame_lambda_pa, shear_modulus_pa,
                           type(bricks.element).__name__)[which.reshape(-1)]
    local = (3 * bricks.element_dofs.T[:, :, None] + np.arange(3)).reshape(len(sizes), -1)
    rows = np.repeat(local, local.shape[1], axis=1).reshape(-1)
    cols = np.tile(local, (1, local.shape[1])).reshape(-1)
    size = 3 * bricks.n_dofs
    return sp.coo_matrix((ke.reshape(-1), (rows, cols)), shape=(size, size)).tocsr()


def stock_stiffness(bricks: BrickMesh, lame_lambda_pa: float, shear_modulus_pa: float
                    ) -> sp.csr_matrix:
    """scikit-fem's own assembly (slow for quadratic elements): the reference for tests."""
    from skfem.models.elasticity import linear_elasticity

    basis = skfem.Basis(bricks.mesh, skfem.ElementVector(bricks.element))
    return skfem.asm(linear_elasticity(lame_lambda_pa, shear_modulus_pa), basis).tocsr()


def pressure_load_z(bricks: BrickMesh, facets: np.ndarray, pressure_pa: float) -> np.ndarray:
    """Consistent nodal forces of a downward pressure on the given facets (vector dof order)."""
    basis = skfem.FacetBasis(bricks.mesh, bricks.element, facets=facets, intorder=4)

    @skfem.LinearForm
    def unit(v, w):
        return v

    scalar = skfem.asm(unit, basis)
    force = np.zeros(3 * bricks.n_dofs)
    force[2::3] = -pressure_pa * scalar
    return force


def _lagrange_1d(nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(n_nodes, len(x)) values of the 1-D Lagrange basis on `nodes` at `x`."""
    values = np.ones((len(nodes), len(x)))
    for a, xa in enumerate(nodes):
        for b, xb in enumerate(nodes):
            if a != b:
                values[a] *= (x - xb) / (xa - xb)
    return values


def patch_pressure_load_z(bricks: BrickMesh, patch_bounds_m: tuple[float, float, float, float],
                          pressure_pa: float) -> np.ndarray:
    """Consistent nodal forces of a downward pressure on a rectangle of the top face.

    The patch need not follow mesh lines: on each top facet the (bi)linear or biquadratic
    Lagrange basis is integrated over the facet ∩ patch rectangle with Gauss points, exact
    because the integrand is a polynomial there. This keeps the mesh independent of where the
    load sits, so one factorisation serves every load position.
    """
    x0, x1, y0, y1 = patch_bounds_m
    quadratic = _is_quadratic(bricks)
    order = 3 if quadratic else 2  # Gauss points per axis: exact for the facet's basis
    step = 2 if quadratic else 1  # lattice intervals per element edge
    gauss, weights = np.polynomial.legendre.leggauss(order)
    xs, ys = bricks.lattice_axes_m[0], bricks.lattice_axes_m[1]
    top = bricks.lattice_dofs[:, :, -1]
    force = np.zeros(3 * bricks.n_dofs)
    for i in range(0, len(xs) - 1, step):
        xa, xb = max(xs[i], x0), min(xs[i + step], x1)
        if xb <= xa:
            continue
        gx = (xa + xb) / 2 + (xb - xa) / 2 * gauss
        bx = _lagrange_1d(xs[i:i + step + 1], gx) * (weights * (xb - xa) / 2)
        for j in range(0, len(ys) - 1, step):
            ya, yb = max(ys[j], y0), min(ys[j + step], y1)
            if yb <= ya:
                continue
            gy = (ya + yb) / 2 + (yb - ya) / 2 * gauss
            by = _lagrange_1d(ys[j:j + step + 1], gy) * (weights * (yb - ya) / 2)
            local = bx.sum(axis=1)[:, None] * by.sum(axis=1)[None, :]
            dofs = top[i:i + step + 1, j:j + step + 1]
            np.add.at(force, 3 * dofs.reshape(-1) + 2, -pressure_pa * local.reshape(-1))
    return force


def _is_quadratic(bricks: BrickMesh) -> bool:
    return isinstance(bricks.element, skfem.ElementHex2)
