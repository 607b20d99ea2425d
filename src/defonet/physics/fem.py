"""FEM solves of a scene (scikit-fem meshes, our fast brick assembly) → a `Solution`.

Planks: linear elasticity on triquadratic hexes (`ElementHex2`), one layer through the
thickness — trilinear hexes shear-lock on thin plates (docs/physics.md) — solved directly with
SuperLU; CG stalls on thin quadratic plates. Small-strain foam under a pressure patch
(`PressurePatchFoamScene`, the linear reference): trilinear hexes graded towards the patch,
Jacobi-preconditioned CG.
A rigid wheel on foam (`WheelOnFoamScene`, the foam dataset's scene): the finite-strain
contact solver of `physics.contact`; `solve_wheel_path` returns one `Solution` per force of a
load path.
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
from defonet.physics.mesh import BrickMesh, box_surface_faces, brick_mesh, surface_trimesh
from defonet.physics.scenes import BridgeScene, PressurePatchFoamScene, WheelOnFoamScene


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
    #: largest strain: |small-strain component| on the dof lattice for the linear solves,
    #: largest |ln λ| of the principal stretches at the Gauss points for the wheel contact;
    #: beyond ~0.2 linear elasticity is no longer a faithful material model for foam
    max_strain: float = 0.0
    #: wheel contact only: the converged contact (an output of the solve)
    contact: dict | None = None


def solve(scene: BridgeScene | PressurePatchFoamScene | WheelOnFoamScene) -> Solution:
    if isinstance(scene, WheelOnFoamScene):
        return solve_wheel_path(scene, [scene.force_n])[0]
    # One BLAS thread: these small solves gain nothing from threads, and on a shared 2-core
    # machine threaded dot products in CG ran 15× slower; it also fixes the summation order.
    with single_blas_thread():
        return _solve(scene)


#: Deepest sink the wheel model holds for, as fractions of the wheel's radius (the vertical
#: contact gap stops describing a wheel the foam wraps round) and of the foam's thickness
#: (the foam would be crushed onto the floor).
MAX_SINK_OF_RADIUS = 0.8
MAX_SINK_OF_THICKNESS = 0.7


def solve_wheel_path(scene: WheelOnFoamScene, forces_n, progress=None) -> list[Solution]:
    """One load path: the wheel of `scene` pressed in to each force of `forces_n` (ascending,
    `scene.force_n` ignored); every converged step is returned as a `Solution`."""
    from defonet.physics.contact import ContactMesh, build_model
    from defonet.physics.hyperelastic import material_law
    from defonet.physics.wheels import get_wheel

    wheel = get_wheel(scene.wheel)
    mesh = ContactMesh(scene.fine_step_m, scene.coarse_step_m, scene.growth, scene.fine_depth_m)
    with single_blas_thread():
        model = build_model(scene.block(), wheel, material_law(scene.material,
                                                               scene.physics_model), mesh)
        max_sink = min(MAX_SINK_OF_RADIUS * wheel.max_sink_m,
                       MAX_SINK_OF_THICKNESS * scene.thickness_m)
        steps = model.path(forces_n, first_sink_m=scene.fine_step_m / 4, max_sink_m=max_sink,
                           progress=progress)
        return [_wheel_solution(model, step) for step in steps]


def _wheel_solution(model, step) -> Solution:
    """Mirror the half model (y ≥ 0) to the whole block and summarise it."""
    bricks = model.bricks
    x, y_half, z = bricks.lattice_axes_m
    ny = len(y_half)
    mirror = np.abs(np.arange(2 * ny - 1) - (ny - 1))  # full y index -> half y index
    y = np.concatenate([-y_half[:0:-1], y_half])
    displacement = np.stack([step.displacement_m[c][bricks.lattice_dofs][:, mirror] for c in range(3)])
    displacement[1][:, :ny - 1] *= -1  # uy is odd in y
    contact = {"force_n": step.force_n, "sink_m": step.sink_m,
               "contact_area_m2": step.contact_area_m2,
               "contact_length_m": step.contact_length_m,
               "contact_width_m": step.contact_width_m,
               "newton_iterations": step.newton_iterations,
               "min_volume_ratio": step.min_volume_ratio,
               "floor_reaction_n": step.floor_reaction_n, "model": model.law.name}
    return summarise_lattice((x, y, z), displacement, 0.0, step.seconds, 3 * bricks.n_dofs,
                             step.max_log_strain, contact)


def single_blas_thread():
    """Context limiting BLAS to one thread (a no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: only speed depends on it
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _solve(scene: BridgeScene | PressurePatchFoamScene) -> Solution:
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
    on_lattice = np.stack([displacement[c][bricks.lattice_dofs] for c in range(3)])
    return summarise_lattice(bricks.lattice_axes_m, on_lattice, scene.load_offset_y_m, seconds,
                             3 * bricks.n_dofs, lattice_max_strain(bricks, displacement))


def summarise_lattice(axes_m, displacement_m: np.ndarray, profile_y_m: float, seconds: float,
                      n_unknowns: int, max_strain: float, contact: dict | None = None) -> Solution:
    """A `Solution` from the displacement (3, nx, ny, nz) on a box's tensor lattice of points
    (the deformed surface, the top's largest sag and its place, the profile along x at y =
    `profile_y_m`)."""
    x_axis, y_axis, z_axis = axes_m
    grids = np.meshgrid(x_axis, y_axis, z_axis, indexing="ij")
    points = np.stack([g.reshape(-1) for g in grids])
    flat = displacement_m.reshape(3, -1)
    faces = box_surface_faces(*displacement_m.shape[1:])
    sag = -displacement_m[2][:, :, -1]
    ix, iy = np.unravel_index(int(np.argmax(sag)), sag.shape)
    jy = int(np.argmin(np.abs(y_axis - profile_y_m)))
    return Solution(
        deformed_mesh=surface_trimesh(points + flat, faces),
        undeformed_mesh=surface_trimesh(points, faces), displacement_m=flat, points_m=points,
        max_deflection_m=float(sag[ix, iy]),
        max_deflection_x_m=_parabolic_peak_x(x_axis, sag[:, iy], ix),
        max_deflection_y_m=float(y_axis[iy]), profile_x_m=np.asarray(x_axis, float).copy(),
        profile_m=sag[:, jy], n_unknowns=int(n_unknowns), seconds=seconds,
        max_strain=float(max_strain), contact=contact,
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
