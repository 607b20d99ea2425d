"""Linear-elastic FEM solve of a scene (scikit-fem meshes, our fast brick assembly).

Planks: triquadratic hexes (`ElementHex2`), one layer through the thickness — trilinear hexes
shear-lock on thin plates (DESIGN §4) — solved directly with SuperLU; CG stalls on thin
quadratic plates. Foam blocks: trilinear hexes on a mesh graded towards the wheel patch,
solved with Jacobi-preconditioned CG, which beats direct solvers on bulky 3-D meshes.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh

from defonet.physics.assembly import assemble_stiffness, patch_pressure_load_z
from defonet.physics.mesh import BrickMesh, brick_mesh, surface_trimesh
from defonet.physics.scenes import BridgeScene, FoamScene


class SolverError(RuntimeError):
    """The linear solver did not converge (a bug or an ill-posed scene, not a user error)."""


@dataclass
class Solution:
    deformed_mesh: trimesh.Trimesh
    undeformed_mesh: trimesh.Trimesh
    #: (3, n_points) displacement at the dof points `points_m` (metres)
    displacement_m: np.ndarray
    points_m: np.ndarray
    #: largest downward displacement of the top surface (positive = down) and where it is
    max_deflection_m: float
    max_deflection_x_m: float
    max_deflection_y_m: float
    #: top-surface deflection along x through the load centre line: (x_m, deflection_m)
    profile_x_m: np.ndarray
    profile_m: np.ndarray
    n_unknowns: int
    seconds: float
    #: largest |small-strain component| on the dof lattice: beyond ~0.2 linear elasticity is
    #: no longer a faithful material model (DESIGN §4), so datasets record and report it
    max_strain: float = 0.0


def solve(scene: BridgeScene | FoamScene) -> Solution:
    # One BLAS thread: these small solves gain nothing from threads, and on a shared 2-core
    # machine threaded dot products in CG ran 15× slower; it also fixes the summation order.
    with single_blas_thread():
        return _solve(scene)


def single_blas_thread():
    """Context limiting BLAS to one thread (a no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: only speed depends on it
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _solve(scene: BridgeScene | FoamScene) -> Solution:
    start = time.perf_counter()
    material = scene.material
    if isinstance(scene, BridgeScene):
        # The plank's mesh does not depend on the load position, so its LU factorisation is
        # reused across samples of the same plank (the first one pays for it).
        axes = tuple(tuple(float(v) for v in axis) for axis in scene.mesh_axes_m())
        bricks, free, factor = _plank_factorisation(axes, material.lame_lambda_pa,
                                                    material.shear_modulus_pa)
        force = patch_pressure_load_z(bricks, scene.patch_bounds_m(), _pressure_pa(scene))
        u = np.zeros_like(force)
        u[free] = factor.solve(force[free])
    else:
        bricks = brick_mesh(*scene.mesh_axes_m(), quadratic=False)
        stiffness = assemble_stiffness(bricks, material.lame_lambda_pa, material.shear_modulus_pa)
        force = patch_pressure_load_z(bricks, scene.patch_bounds_m(), _pressure_pa(scene))
        u = _solve_constrained(stiffness, force, _foam_floor(bricks), direct=False)
    displacement = u.reshape(-1, 3).T
    return _summarise(scene, bricks, displacement, time.perf_counter() - start)


@lru_cache(maxsize=8)
def _plank_factorisation(axes: tuple, lame_lambda_pa: float, shear_modulus_pa: float):
    """(mesh, free dofs, SuperLU factor of the constrained stiffness) for one plank."""
    bricks = brick_mesh(*(np.asarray(a) for a in axes), quadratic=True)
    stiffness = assemble_stiffness(bricks, lame_lambda_pa, shear_modulus_pa)
    free = np.setdiff1d(np.arange(stiffness.shape[0]), _bridge_supports(bricks))
    return bricks, free, spla.splu(stiffness[free][:, free].tocsc())


def _pressure_pa(scene) -> float:
    along, across = scene.load_patch_m
    return scene.force_n / (along * across)


def _lattice_vector_dofs(bricks: BrickMesh, selector, components) -> np.ndarray:
    scalar = bricks.lattice_dofs[selector].reshape(-1)
    return np.concatenate([3 * scalar + c for c in components])


def _bridge_supports(bricks: BrickMesh) -> np.ndarray:
    ny = bricks.lattice_dofs.shape[1]
    pin = _lattice_vector_dofs(bricks, (0, slice(None), 0), (0, 2))
    roller = _lattice_vector_dofs(bricks, (-1, slice(None), 0), (2,))
    # One uy restraint on the pin line removes the last rigid-body motion (sliding across).
    lateral = _lattice_vector_dofs(bricks, (0, ny // 2, 0), (1,))
    return np.unique(np.concatenate([pin, roller, lateral]))


def _foam_floor(bricks: BrickMesh) -> np.ndarray:
    return _lattice_vector_dofs(bricks, (slice(None), slice(None), 0), (0, 1, 2))


def _solve_constrained(stiffness: sp.csr_matrix, force: np.ndarray, fixed: np.ndarray,
                       direct: bool) -> np.ndarray:
    free = np.setdiff1d(np.arange(stiffness.shape[0]), fixed)
    k_ff = stiffness[free][:, free].tocsc() if direct else stiffness[free][:, free].tocsr()
    f_f = force[free]
    u = np.zeros_like(force)
    if not np.any(f_f):
        return u
    if direct:
        u[free] = spla.spsolve(k_ff, f_f)
    else:
        jacobi = sp.diags(1.0 / k_ff.diagonal())
        solution, info = spla.cg(k_ff, f_f, M=jacobi, rtol=1e-8, maxiter=20000)
        if info != 0:
            raise SolverError(f"CG did not converge (info={info})")
        u[free] = solution
    return u


def _summarise(scene, bricks: BrickMesh, displacement: np.ndarray, seconds: float) -> Solution:
    points = bricks.dof_points_m
    faces = bricks.surface_faces()
    deformed = surface_trimesh(points + displacement, faces)
    undeformed = surface_trimesh(points, faces)
    top = bricks.lattice_dofs[:, :, -1]  # (nx, ny) dofs of the top face
    sag = -displacement[2][top]
    ix, iy = np.unravel_index(int(np.argmax(sag)), sag.shape)
    x_axis = bricks.lattice_axes_m[0]
    jy = int(np.argmin(np.abs(bricks.lattice_axes_m[1] - scene.load_offset_y_m)))
    profile = sag[:, jy]
    x_peak = _parabolic_peak_x(x_axis, sag[:, iy], ix)
    return Solution(
        deformed_mesh=deformed, undeformed_mesh=undeformed, displacement_m=displacement,
        points_m=points, max_deflection_m=float(sag[ix, iy]), max_deflection_x_m=x_peak,
        max_deflection_y_m=float(bricks.lattice_axes_m[1][iy]), profile_x_m=x_axis.copy(),
        profile_m=profile, n_unknowns=3 * bricks.n_dofs, seconds=seconds,
        max_strain=lattice_max_strain(bricks, displacement),
    )


def lattice_max_strain(bricks: BrickMesh, displacement_m: np.ndarray) -> float:
    """Max |ε_ij| from finite differences of the displacement over the dof lattice."""
    axes = bricks.lattice_axes_m
    fields = [displacement_m[c][bricks.lattice_dofs] for c in range(3)]
    grad = [[np.gradient(fields[i], axes[j], axis=j) for j in range(3)] for i in range(3)]
    largest = 0.0
    for i in range(3):
        for j in range(i, 3):
            strain = 0.5 * (grad[i][j] + grad[j][i])
            largest = max(largest, float(np.max(np.abs(strain))))
    return largest


def _parabolic_peak_x(x_m: np.ndarray, values: np.ndarray, i: int) -> float:
    """Sub-node location of the maximum: vertex of the parabola through i−1, i, i+1."""
    if i == 0 or i == len(x_m) - 1:
        return float(x_m[i])
    xs, ys = x_m[i - 1:i + 2], values[i - 1:i + 2]
    a, b, _ = np.polyfit(xs, ys, 2)
    if a >= 0:
        return float(x_m[i])
    return float(np.clip(-b / (2 * a), xs[0], xs[-1]))
