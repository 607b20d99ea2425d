"""A rigid wheel pressed into a foam block: finite-strain FEM with frictionless contact.

The block (Hex1 bricks, total Lagrangian, 2 × 2 × 2 Gauss points) rests bonded on a rigid
floor. Only the half y ≥ 0 is meshed: the wheel sits on the plane y = 0 of mirror symmetry
(uy = 0 there). Faces where the block was cut out of a larger board are rollers (zero normal
displacement); faces that are the board's real edges are free.

Contact: the wheel's lowest point sits at depth δ below the undeformed top (z = 0). A top-face
node at (x, y) may not rise above the wheel's lower surface, uz ≤ gap(x, y) − δ, with the gap
measured vertically at the node's undeformed (x, y) — frictionless contact in the small-slip
approximation, valid while the sink stays well under the wheel's radius. An active set (a
primal–dual active-set Newton method) holds the nodes in contact: each Newton step solves for
the displacement AND for δ, so that the contact reactions add up to the target force
(force control); nodes that penetrate join the set, nodes the wheel would have to pull on
leave it. The contact patch is therefore an output.

A load path raises the force through a list of targets; every converged target is a sample,
and a step that Newton cannot converge is halved (adaptive load stepping).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from defonet.errors import DataError
from defonet.physics.mesh import BrickMesh, brick_mesh, graded_axis

_GAUSS_1D = np.array([-1.0, 1.0]) / np.sqrt(3.0)
_QUAD_XI = np.array([[a, b, c] for a in _GAUSS_1D for b in _GAUSS_1D for c in _GAUSS_1D])


class ConvergenceError(RuntimeError):
    """Newton did not converge for one load step (the caller cuts the step)."""


def jacobi_cg(matrix: sp.csr_matrix, rhs: np.ndarray, guess: np.ndarray | None, rtol: float,
              atol: float, maxiter: int) -> tuple[np.ndarray, bool]:
    """Jacobi-preconditioned conjugate gradients: (solution, converged).

    `scipy.sparse.linalg.cg(matrix, rhs, x0=guess, M=diags(1 / diagonal))` operation for
    operation, so the same iterates to the last bit (tests/test_physics_contact.py), without
    its LinearOperator layers around every product (a sixth of a foam sample's CG time)."""
    inverse_diagonal = 1.0 / matrix.diagonal()
    tolerance = max(float(atol), float(rtol) * float(np.linalg.norm(rhs)))
    x = np.zeros(len(rhs)) if guess is None else np.array(guess, dtype=float)
    r = rhs - matrix @ x if x.any() else rhs.copy()
    rho_prev, p = None, None
    for iteration in range(maxiter):
        if np.linalg.norm(r) < tolerance:
            return x, True
        z = inverse_diagonal * r
        z += 0.0  # as a sparse diagonal product, which sums into zeros: no −0.0
        rho = np.dot(r, z)
        if iteration > 0:
            p *= rho / rho_prev
            p += z
        else:
            p = z.copy()
        q = matrix @ p
        alpha = rho / np.dot(p, q)
        x += alpha * p
        r -= alpha * q
        rho_prev = rho
    return x, False


@dataclass(frozen=True)
class ContactMesh:
    """Mesh settings: element size at the contact, far away, and the growth between them."""

    fine_step_m: float
    coarse_step_m: float
    growth: float
    #: how far the fine zone reaches below the top face
    fine_depth_m: float
    #: how far it reaches along x and y from the contact point (None: the wheel's footprint)
    fine_reach_m: tuple[float, float] | None = None


@dataclass(frozen=True)
class Block:
    """The meshed half block in the contact frame (contact point at the origin, top at z = 0)."""

    x_m: tuple[float, float]
    y_max_m: float
    thickness_m: float
    #: which faces are the board's real (free) edges: x_lo, x_hi, y_hi
    free_faces: tuple[bool, bool, bool]
    #: the floor holds the bottom face in place ("bonded") or only vertically ("frictionless")
    floor: str = "bonded"


@dataclass
class ContactStep:
    """One converged load step of a path."""

    force_n: float
    sink_m: float  # δ, the depth of the wheel's lowest point below the undeformed top
    displacement_m: np.ndarray  # (3, n_dofs) on the half mesh
    contact_area_m2: float  # full (both halves)
    contact_length_m: float  # along x, through the wheel's centre line
    contact_width_m: float  # across, full
    newton_iterations: int
    max_log_strain: float  # largest |ln λ| of the principal stretches
    min_volume_ratio: float  # smallest J
    floor_reaction_n: float  # vertical force on the floor (full model): balances force_n
    seconds: float


@dataclass
class _State:
    u: np.ndarray
    delta: float
    active: np.ndarray  # (n_candidates,) bool


@dataclass
class ContactModel:
    """The assembled half model; `path` runs a load path on it."""

    bricks: BrickMesh
    law: object
    wheel: object
    block: Block
    gradients: np.ndarray = field(repr=False)  # (nel, q, a, 3)
    weights: np.ndarray = field(repr=False)  # (nel, q)
    local_dofs: np.ndarray = field(repr=False)  # (nel, 24)
    csr_indices: np.ndarray = field(repr=False)
    csr_indptr: np.ndarray = field(repr=False)
    csr_slot: np.ndarray = field(repr=False)  # COO entry -> CSR data position
    fixed: np.ndarray = field(repr=False)
    floor_z_dofs: np.ndarray = field(repr=False)
    candidate_z_dofs: np.ndarray = field(repr=False)  # top nodes under the wheel's footprint
    candidate_gap_m: np.ndarray = field(repr=False)
    candidate_area_m2: np.ndarray = field(repr=False)  # tributary area (half model)
    candidate_xy_m: np.ndarray = field(repr=False)
    max_newton: int = 30
    #: (c0, Σ_q w c0 g_a·g_b) of the last assembly: c0 is the shear modulus at every Gauss
    #: point for both laws, so this third of the tangent is the same every Newton iteration
    _laplacian: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def n_dofs(self) -> int:
        return 3 * self.bricks.n_dofs

    # -- assembly ---------------------------------------------------------------------------
    def deformation_gradients(self, u: np.ndarray) -> np.ndarray:
        nodal = u.reshape(-1, 3)[self.bricks.element_dofs.T]  # (nel, a, i)
        # F_ij = δ_ij + Σ_a u_ai ∂N_a/∂X_j at every Gauss point
        return np.eye(3) + np.matmul(nodal.transpose(0, 2, 1)[:, None], self.gradients)

    def internal_force(self, u: np.ndarray, with_tangent: bool = True,
                       gradients: tuple[np.ndarray, np.ndarray] | None = None):
        """(residual = internal nodal forces, tangent stiffness CSR or None, F per Gauss point).
        `gradients`: (F, det F) of `u` where the caller computed them already."""
        f, jac = gradients if gradients is not None else (self.deformation_gradients(u), None)
        stress, m, c0, c1, c2 = self.law.stress_and_terms(f, jac)
        g = self.gradients  # (e, q, a, j)
        w = self.weights[..., None, None]
        # r_ai = Σ_q w P_ij g_aj
        r_local = (np.matmul(g, np.swapaxes(stress, -1, -2)) * w).sum(axis=1)
        residual = np.bincount(self.local_dofs.reshape(-1), r_local.reshape(-1),
                               minlength=self.n_dofs)
        if not with_tangent:
            return residual, None, f
        # K[(a,i),(b,k)] = Σ_q w [c0 δ_ik g_a·g_b + c1 (Mg_a)_i (Mg_b)_k + c2 (Mg_b)_i (Mg_a)_k]
        nel, nq = self.weights.shape
        mg = np.matmul(g, np.swapaxes(m, -1, -2)).reshape(nel, nq, 24)  # (Mg_a)_i at 3a + i
        wq = self.weights
        k1 = np.matmul(np.swapaxes(mg * (wq * c1)[..., None], 1, 2), mg)  # (e, ai, bk)
        k2 = np.matmul(np.swapaxes(mg * (wq * c2)[..., None], 1, 2), mg)  # (e, ak, bi)
        gg = self._laplacian_term(c0)  # (e, a, b)
        k_local = k1.reshape(nel, 8, 3, 8, 3) + k2.reshape(nel, 8, 3, 8, 3).transpose(0, 1, 4, 3, 2)
        for i in range(3):  # the δ_ik term on its diagonal only (a product by δ adds zeros)
            k_local[:, :, i, :, i] += gg
        data = np.bincount(self.csr_slot, k_local.reshape(-1), minlength=len(self.csr_indices))
        stiffness = sp.csr_matrix((data, self.csr_indices, self.csr_indptr),
                                  shape=(self.n_dofs, self.n_dofs))
        return residual, stiffness, f

    def _laplacian_term(self, c0: np.ndarray) -> np.ndarray:
        """(e, a, b) Σ_q w c0 g_a·g_b, kept while c0 is unchanged (computed the same way, so
        the same numbers)."""
        if self._laplacian is not None and np.array_equal(self._laplacian[0], c0):
            return self._laplacian[1]
        g, wq = self.gradients, self.weights
        nel, nq = wq.shape
        gg_in = (g * (wq * c0)[..., None, None]).transpose(0, 2, 1, 3).reshape(nel, 8, -1)
        gg = np.matmul(gg_in, g.transpose(0, 1, 3, 2).reshape(nel, nq * 3, 8))
        self._laplacian = (np.array(c0), gg)
        return gg

    # -- one load step ----------------------------------------------------------------------
    def _solve(self, matrix: sp.csr_matrix, rhs: np.ndarray, rtol: float, atol: float,
               guess=None) -> np.ndarray:
        if not np.any(rhs):
            return np.zeros_like(rhs)
        solution, converged = jacobi_cg(matrix, rhs, guess, rtol=rtol, atol=atol,
                                        maxiter=20 * len(rhs))
        if not converged:
            raise ConvergenceError(f"CG did not converge in {20 * len(rhs)} iterations")
        return solution

    def step(self, state: _State, force_n: float | None) -> tuple[_State, int, np.ndarray]:
        """Newton from `state`: with force control to `force_n`, or with the wheel held at
        `state.delta` when `force_n` is None; (state, iterations, F at the Gauss points)."""
        u, delta, active = state.u.copy(), state.delta, state.active.copy()
        held = force_n is None
        scale = 1.0 if held else max(force_n, 1e-9)
        free_mask = np.ones(self.n_dofs, dtype=bool)
        free_mask[self.fixed] = False
        b = None
        gradients = None  # (F, det F) of the accepted trial: the next assembly's
        for iteration in range(1, self.max_newton + 1):
            residual, stiffness, f = self.internal_force(u, gradients=gradients)
            contact = self.candidate_z_dofs[active]
            changed = False
            if iteration > 1:
                # Primal–dual active set: release nodes the wheel would pull on, add the ones
                # that pass into it.
                # Tolerances (a millionth of the force, a ten-thousandth of the sink) keep a
                # node at the patch's rim from toggling in and out between iterations.
                pulled = residual[contact] > 1e-6 * scale
                penetration = u[self.candidate_z_dofs] - (self.candidate_gap_m - delta)
                entering = (~active) & (penetration > 1e-4 * max(delta, 1e-6))
                if pulled.any() or entering.any():
                    changed = True
                    active[np.flatnonzero(active)[pulled]] = False
                    active |= entering
                    if not active.any():
                        active[np.argmin(self.candidate_gap_m)] = True
                    contact = self.candidate_z_dofs[active]
            force_now = -float(residual[contact].sum())
            free = free_mask.copy()
            free[contact] = False
            free_idx = np.flatnonzero(free)
            balance = np.linalg.norm(residual[free_idx])
            if held:
                scale = max(abs(force_now), 1e-9)
            if (iteration > 1 and not changed and balance <= 1e-5 * scale
                    and (held or abs(force_now - force_n) <= 1e-5 * scale)):
                return _State(u, delta, active), iteration - 1, f
            k_free = stiffness[free_idx]
            k_ff = k_free[:, free_idx]
            k_fc = k_free[:, contact]
            k_c = stiffness[contact]
            k_cf, k_cc = k_c[:, free_idx], k_c[:, contact]
            ones = np.ones(len(contact))
            to_surface = (self.candidate_gap_m[active] - delta) - u[contact]
            # Inexact Newton: the correction to a relative 1e-6, never finer than needed for
            # the equilibrium tolerance; the unit-sink response only steers δ, so it is
            # solved coarsely and warm-started while the contact set keeps its size.
            a = self._solve(k_ff, -residual[free_idx] - k_fc @ to_surface, rtol=1e-6,
                            atol=1e-9 * scale)
            if held:
                d_delta, du_free = 0.0, a
            else:
                guess = b if (b is not None and len(b) == len(free_idx)) else None
                b = self._solve(k_ff, k_fc @ ones, rtol=1e-4, atol=0.0, guess=guess)
                force_lin = -float(residual[contact].sum() + (k_cf @ a).sum()
                                   + (k_cc @ to_surface).sum())
                schur = -float((k_cf @ b).sum() - k_cc.sum())
                if not schur > 0:
                    raise ConvergenceError("the contact stiffness is not positive")
                # Damped: while the contact set settles, δ moves by at most half itself.
                limit = delta + 1e-5
                d_delta = float(np.clip((force_n - force_lin) / schur, -limit, limit))
                du_free = a + d_delta * b
            du_contact = to_surface - d_delta
            # Backtrack while an element would turn inside out.
            for _ in range(8):
                trial = u.copy()
                trial[free_idx] += du_free
                trial[contact] += du_contact
                f_trial = self.deformation_gradients(trial)
                jac = np.linalg.det(f_trial)
                if np.all(jac > 0.02):
                    gradients = (f_trial, jac)
                    break
                du_free, du_contact, d_delta = du_free / 2, du_contact / 2, d_delta / 2
            else:
                raise ConvergenceError("every trial step inverts an element")
            u, delta = trial, delta + d_delta
            if not np.all(np.isfinite(u)):
                raise ConvergenceError("the displacement is not finite")
        raise ConvergenceError(f"Newton did not converge in {self.max_newton} iterations")

    # -- a load path ------------------------------------------------------------------------
    def initial_state(self, first_force_n: float, first_sink_m: float) -> tuple[_State, float]:
        """The wheel pressed in by `first_sink_m` (halved while that already takes more than
        half the first force): a start with a contact patch, whose stiffness can steer the
        force-controlled steps. (From a single touching node, force control overshoots.)"""
        sink = first_sink_m
        for _ in range(12):
            active = self.candidate_gap_m < sink
            active[np.argmin(self.candidate_gap_m)] = True
            state, _, _ = self.step(_State(np.zeros(self.n_dofs), sink, active), None)
            force = -2 * float(self.internal_force(state.u, False)[0][
                self.candidate_z_dofs[state.active]].sum())
            if force < 0.5 * first_force_n:
                return state, force
            sink /= 2
        raise ConvergenceError("no start below the first force")

    def path(self, forces_n, first_sink_m: float, max_cuts: int = 6,
             max_sink_m: float | None = None, progress=None) -> list[ContactStep]:
        """Converged steps at each force of `forces_n` (ascending), raising the load in turn.

        The path starts from the wheel pressed in by `first_sink_m` (`initial_state`); the
        load then grows in increments, each success letting the next grow 1.5×, each failure
        halving it, at most `max_cuts` times in a row."""
        forces = [float(f) for f in forces_n]
        if not forces or forces[0] <= 0 or any(b < a for a, b in zip(forces, forces[1:])):
            raise ValueError("forces_n must be positive and ascending")
        try:
            state, reached = self.initial_state(forces[0], first_sink_m)
        except (ConvergenceError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise DataError(f"the foam model found no start under this wheel ({exc})") from None
        increment = forces[0] - reached
        steps: list[ContactStep] = []
        for target in forces:
            began = time.perf_counter()
            iterations, cuts = 0, 0
            while reached < target:
                goal = min(target, reached + increment)
                try:
                    # The half model carries half the wheel's force.
                    new_state, its, f = self.step(self._predict(state, reached, goal), goal / 2)
                except (ConvergenceError, FloatingPointError, np.linalg.LinAlgError) as exc:
                    cuts += 1
                    if cuts > max_cuts:
                        raise DataError(
                            f"the foam cannot carry {target:.3g} N under this wheel: Newton "
                            f"failed after {max_cuts} step cuts ({exc})") from None
                    increment /= 2
                    continue
                iterations += its
                cuts = 0
                state, reached = new_state, goal
                increment *= 1.5
                if max_sink_m is not None and state.delta > max_sink_m:
                    raise DataError(
                        f"the foam cannot carry {target:.3g} N under this wheel: at "
                        f"{goal:.3g} N the wheel sinks {100 * state.delta:.2f} cm, past the "
                        f"{100 * max_sink_m:.2f} cm the model holds for (the foam would be "
                        "crushed through or wrap the wheel)")
            steps.append(self._summarise(state, target, iterations, f,
                                         time.perf_counter() - began))
            if progress is not None:
                progress(target)
        return steps

    def _predict(self, state: _State, force_n: float, goal_n: float) -> _State:
        """A start for the step to `goal_n`: the sink scaled as force^(1/1.35) (between a
        ball's Hertz exponent 1.5 and a cylinder's ~1.2) and the displacement with it."""
        if force_n <= 0 or state.delta <= 0:
            return state
        ratio = (goal_n / force_n) ** (1 / 1.35)
        delta = state.delta * ratio
        return _State(state.u * ratio, delta, state.active | (self.candidate_gap_m < delta))

    def _summarise(self, state: _State, force_n: float, iterations: int, f: np.ndarray,
                   seconds: float) -> ContactStep:
        residual, _, _ = self.internal_force(state.u, with_tangent=False)
        c = f.transpose(0, 1, 3, 2) @ f
        stretches = 0.5 * np.log(np.linalg.eigvalsh(c))
        active = state.active
        xy = self.candidate_xy_m[active]
        on_axis = np.abs(xy[:, 1]) < 1e-12
        length = float(np.ptp(xy[on_axis, 0])) if on_axis.any() else 0.0
        return ContactStep(
            force_n=float(force_n), sink_m=float(state.delta),
            displacement_m=state.u.reshape(-1, 3).T.copy(),
            contact_area_m2=2 * float(self.candidate_area_m2[active].sum()),
            contact_length_m=length, contact_width_m=2 * float(xy[:, 1].max()),
            newton_iterations=int(iterations), max_log_strain=float(np.abs(stretches).max()),
            min_volume_ratio=float(np.linalg.det(f).min()),
            floor_reaction_n=2 * float(residual[self.floor_z_dofs].sum()),
            seconds=float(seconds),
        )


# -- building the model ----------------------------------------------------------------------

def block_axes_m(block: Block, wheel, mesh: ContactMesh):
    """Mesh coordinates: fine under the wheel's footprint, graded outward (mesh line at 0)."""
    step_y = mesh.fine_step_m
    if mesh.fine_reach_m is None:
        reach_x, reach_y = wheel.footprint_half_m
        if wheel.edge_y_m is not None:
            # A whole number of fine elements across the wheel's half width.
            step_y = wheel.edge_y_m / np.ceil(wheel.edge_y_m / mesh.fine_step_m - 1e-9)
            reach_y = wheel.edge_y_m
        reach_y += step_y
    else:
        reach_x, reach_y = mesh.fine_reach_m
    x = graded_axis(block.x_m[0], block.x_m[1], -reach_x, reach_x, mesh.fine_step_m,
                    mesh.coarse_step_m, mesh.growth, (0.0,))
    y = graded_axis(0.0, block.y_max_m, 0.0, reach_y, step_y, mesh.coarse_step_m, mesh.growth)
    z = graded_axis(-block.thickness_m, 0.0, -mesh.fine_depth_m, 0.0, mesh.fine_step_m,
                    mesh.coarse_step_m, mesh.growth)
    return x, y, z


def build_model(block: Block, wheel, law, mesh: ContactMesh) -> ContactModel:
    bricks = brick_mesh(*block_axes_m(block, wheel, mesh), quadratic=False)
    gradients, weights = _reference_gradients(bricks)
    local = (3 * bricks.element_dofs.T[:, :, None] + np.arange(3)).reshape(-1, 24)
    indices, indptr, slot = _csr_pattern(local, 3 * bricks.n_dofs)
    fixed, floor_z = _supports(bricks, block)
    lattice = bricks.lattice_dofs
    xs, ys, _ = bricks.lattice_axes_m
    top = lattice[:, :, -1]
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    gap = wheel.gap_m(gx, gy)
    under = np.isfinite(gap)
    area = np.outer(_tributary(xs), _tributary(ys))
    return ContactModel(
        bricks=bricks, law=law, wheel=wheel, block=block, gradients=gradients, weights=weights,
        local_dofs=local, csr_indices=indices, csr_indptr=indptr, csr_slot=slot, fixed=fixed,
        floor_z_dofs=floor_z, candidate_z_dofs=3 * top[under] + 2, candidate_gap_m=gap[under],
        candidate_area_m2=area[under], candidate_xy_m=np.stack([gx[under], gy[under]], axis=1),
    )


def _tributary(axis: np.ndarray) -> np.ndarray:
    """Length each node of a 1-D axis stands for (half of each neighbouring interval)."""
    half = np.diff(axis) / 2
    return np.concatenate([[0.0], half]) + np.concatenate([half, [0.0]])


def _reference_gradients(bricks: BrickMesh) -> tuple[np.ndarray, np.ndarray]:
    """∂N_a/∂X_j at the 2³ Gauss points of every brick, and the quadrature weights."""
    corners = bricks.dof_points_m[:, bricks.element_dofs]  # (3, a, nel)
    lower, upper = corners.min(axis=1), corners.max(axis=1)
    sizes = (upper - lower).T  # (nel, 3)
    signs = np.where(corners > ((lower + upper) / 2)[:, None, :], 1.0, -1.0)
    signs = signs.transpose(2, 1, 0)  # (nel, a, 3)
    factors = 0.5 * (1 + signs[:, None, :, :] * _QUAD_XI[None, :, None, :])  # (nel, q, a, 3)
    grads = np.empty_like(factors)
    for j in range(3):
        others = [k for k in range(3) if k != j]
        grads[..., j] = (0.5 * signs[:, None, :, j] * factors[..., others[0]]
                         * factors[..., others[1]] * 2 / sizes[:, None, None, j])
    weights = np.repeat((np.prod(sizes, axis=1) / 8)[:, None], 8, axis=1)
    return grads, weights


def _csr_pattern(local: np.ndarray, size: int):
    """CSR structure of the global matrix and where each element entry lands in its data."""
    rows = np.repeat(local, local.shape[1], axis=1).reshape(-1)
    cols = np.tile(local, (1, local.shape[1])).reshape(-1)
    keys = rows.astype(np.int64) * size + cols
    unique, slot = np.unique(keys, return_inverse=True)
    indices = (unique % size).astype(np.int32)
    counts = np.bincount(unique // size, minlength=size)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    return indices, indptr, slot.reshape(-1)


def _supports(bricks: BrickMesh, block: Block) -> tuple[np.ndarray, np.ndarray]:
    """(fixed vector dofs, the floor's z dofs)."""
    lattice = bricks.lattice_dofs

    def dofs(selector, component):
        return 3 * lattice[selector].reshape(-1) + component

    floor = [dofs((slice(None), slice(None), 0), c) for c in range(3)]
    held = floor if block.floor == "bonded" else floor[2:]
    fixed = held + [dofs((slice(None), 0, slice(None)), 1)]  # the symmetry plane y = 0
    free_x_lo, free_x_hi, free_y_hi = block.free_faces
    if not free_x_lo:
        fixed.append(dofs((0, slice(None), slice(None)), 0))
    if not free_x_hi:
        fixed.append(dofs((-1, slice(None), slice(None)), 0))
    if not free_y_hi:
        fixed.append(dofs((slice(None), -1, slice(None)), 1))
    return np.unique(np.concatenate(fixed)), floor[2]
