"""Structured hexahedral meshes of boxes and their closed, outward-oriented surfaces.

Bodies here are axis-aligned boxes (planks, foam blocks), so every mesh is a tensor product of
three 1-D coordinate lists. Mesh lines are placed on the load patch's edges, so the pressure
covers whole facets exactly; nodes too close to a patch edge are dropped rather than leaving a
sliver element.

The surface is built from the lattice of degree-of-freedom points (corners, and for quadratic
elements also edge, face and cell midpoints), which sit on a tensor lattice for these meshes.
Building it ourselves, with the orientation of each of the six faces fixed by construction,
avoids scikit-fem's boundary facets, which are not consistently outward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import skfem
import trimesh

from defonet.errors import ConfigError


def axis_with_breaks(lower_m: float, upper_m: float, step_m: float, breaks_m=(),
                     min_gap_fraction: float = 0.35) -> np.ndarray:
    """Uniform coordinates with `step_m`, plus `breaks_m` as extra mesh lines.

    Uniform nodes closer than `min_gap_fraction · step` to a break are removed (not the ends),
    so no element is a sliver.
    """
    n = max(1, int(np.ceil((upper_m - lower_m) / step_m - 1e-9)))
    uniform = np.linspace(lower_m, upper_m, n + 1)
    gap = min_gap_fraction * (upper_m - lower_m) / n
    inner_breaks = [b for b in breaks_m if lower_m + gap < b < upper_m - gap]
    keep = [x for x in uniform[1:-1] if all(abs(x - b) >= gap for b in inner_breaks)]
    return np.unique(np.concatenate([[lower_m, upper_m], keep, inner_breaks]))


def graded_axis(lower_m: float, upper_m: float, fine_lower_m: float, fine_upper_m: float,
                fine_step_m: float, coarse_step_m: float, growth: float = 1.35,
                breaks_m=()) -> np.ndarray:
    """Coordinates fine (`fine_step_m`) inside [fine_lower, fine_upper], growing outward.

    The element size grows geometrically by `growth` per element until `coarse_step_m`, so a
    local load is resolved without paying for a fine mesh everywhere. `breaks_m` inside the
    fine region become mesh lines (the load patch's edges).
    """
    fine_lower_m = max(lower_m, fine_lower_m)
    fine_upper_m = min(upper_m, fine_upper_m)
    core = axis_with_breaks(fine_lower_m, fine_upper_m, fine_step_m, breaks_m)
    left = _grow(fine_lower_m, lower_m, fine_step_m, coarse_step_m, growth)
    right = _grow(fine_upper_m, upper_m, fine_step_m, coarse_step_m, growth)
    return np.unique(np.concatenate([left, core, right]))


def _grow(start_m: float, end_m: float, step_m: float, coarse_m: float, growth: float) -> np.ndarray:
    direction = np.sign(end_m - start_m)
    span = abs(end_m - start_m)
    if span < 1e-12:
        return np.array([start_m])
    points, position, step = [], 0.0, step_m
    while position + step < span - 0.5 * step:
        step = min(step * growth, coarse_m)
        position += step
        points.append(position)
    points.append(span)
    return start_m + direction * np.asarray(points)


@dataclass
class BrickMesh:
    """A tensor-product hexahedral mesh with a scalar element and its dof lattice."""

    mesh: skfem.MeshHex
    element: skfem.Element
    element_dofs: np.ndarray  # (n_local, n_elements) scalar dof numbers
    dof_points_m: np.ndarray  # (3, n_dofs) where each scalar dof interpolates
    lattice_axes_m: tuple[np.ndarray, np.ndarray, np.ndarray]
    lattice_dofs: np.ndarray  # (nx, ny, nz) scalar dof at each lattice point

    @property
    def n_dofs(self) -> int:
        return self.dof_points_m.shape[1]

    def surface_faces(self) -> np.ndarray:
        """Triangles (M, 3) of scalar dof numbers covering the box surface, outward."""
        return self.lattice_dofs.reshape(-1)[box_surface_faces(*self.lattice_dofs.shape)]


def brick_mesh(x_m: np.ndarray, y_m: np.ndarray, z_m: np.ndarray, quadratic: bool) -> BrickMesh:
    """Mesh the box spanned by the coordinate lists with Hex2 (quadratic) or Hex1 elements."""
    for name, axis in (("x", x_m), ("y", y_m), ("z", z_m)):
        if len(axis) < 2 or np.any(np.diff(axis) <= 0):
            raise ConfigError(f"mesh {name} coordinates must be increasing, got {axis!r}")
    mesh = skfem.MeshHex.init_tensor(np.asarray(x_m, float), np.asarray(y_m, float),
                                     np.asarray(z_m, float))
    element = skfem.ElementHex2() if quadratic else skfem.ElementHex1()
    # intorder=1: the basis is only used for dof numbering and dof locations here.
    basis = skfem.Basis(mesh, element, intorder=1)
    points = np.asarray(basis.doflocs)
    axes = tuple(_lattice_axis(points[d]) for d in range(3))
    index = [np.searchsorted(axes[d], points[d] - 1e-12 * (1 + abs(points[d]))) for d in range(3)]
    lattice = np.full(tuple(len(a) for a in axes), -1, dtype=np.int64)
    lattice[index[0], index[1], index[2]] = np.arange(points.shape[1])
    if np.any(lattice < 0):
        raise RuntimeError("dof points do not form a full tensor lattice")  # a bug, not a user error
    return BrickMesh(mesh, element, np.asarray(basis.element_dofs), points, axes, lattice)


def _lattice_axis(values: np.ndarray) -> np.ndarray:
    ordered = np.sort(values)
    tol = 1e-9 * max(1.0, float(np.ptp(ordered)))
    keep = np.concatenate([[True], np.diff(ordered) > tol])
    return ordered[keep]


def box_surface_faces(nx: int, ny: int, nz: int) -> np.ndarray:
    """Outward triangles on the boundary of an nx × ny × nz point lattice (C-order indices)."""

    def flat(i, j, k):
        return (np.asarray(i) * ny + np.asarray(j)) * nz + np.asarray(k)

    quads = []
    # Each face: the two in-plane axes in right-handed order for the +normal side.
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    for k, sign in ((nz - 1, 1), (0, -1)):
        q = [flat(i, j, k), flat(i + 1, j, k), flat(i + 1, j + 1, k), flat(i, j + 1, k)]
        quads.append(_orient(q, sign))
    j, k = np.meshgrid(np.arange(ny - 1), np.arange(nz - 1), indexing="ij")
    for i0, sign in ((nx - 1, 1), (0, -1)):
        q = [flat(i0, j, k), flat(i0, j + 1, k), flat(i0, j + 1, k + 1), flat(i0, j, k + 1)]
        quads.append(_orient(q, sign))
    k, i = np.meshgrid(np.arange(nz - 1), np.arange(nx - 1), indexing="ij")
    for j0, sign in ((ny - 1, 1), (0, -1)):
        q = [flat(i, j0, k), flat(i, j0, k + 1), flat(i + 1, j0, k + 1), flat(i + 1, j0, k)]
        quads.append(_orient(q, sign))
    quads = np.concatenate(quads, axis=0)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=0)


def _orient(corners: list, sign: int) -> np.ndarray:
    quad = np.stack([np.asarray(c).reshape(-1) for c in corners], axis=1)
    return quad if sign > 0 else quad[:, ::-1]


def surface_trimesh(points_m: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """A watertight surface from (3, n) points and triangles indexing them."""
    used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
    vertices = np.ascontiguousarray(points_m[:, used].T)
    return trimesh.Trimesh(vertices=vertices, faces=inverse.reshape(-1, 3), process=False)
