"""Material laws as functions of the deformation gradient: stress P(F) and tangent ∂P/∂F.

Both laws work on batches F (..., 3, 3) and return the first Piola–Kirchhoff stress P and the
tangent A_ijkl = ∂P_ij / ∂F_kl, which is all a total-Lagrangian Newton solver needs
(`physics.contact`). Both tangents have the form

    A_ijkl = c0 δ_ik δ_jl + c1 M_ij M_kl + c2 M_il M_kj

(linear: M = I, c0 = μ, c1 = λ, c2 = μ; hyperfoam: M = F^(−T)), so `stress_and_terms` returns
(P, M, c0, c1, c2) and the element stiffness becomes three batched outer products instead of a
dense 81-entry contraction per Gauss point; `tangent` expands the full A (for tests).

* `LinearElastic`: small-strain Hooke's law, P = λ tr(ε) I + 2 μ ε with ε = sym(F − I). The
  reference for the small-load limit and the landed model (`physics.model=linear`).
* `Hyperfoam`: the Ogden–Storåkers "hyperfoam" law with one term, the form finite-element codes
  use for highly compressible foams (Storåkers 1986, J. Mech. Phys. Solids 34:125; Abaqus
  Analysis User's Guide §22.5.2 "Hyperelastic behavior in elastomeric foams"):

      W = 2μ/α² [λ1^α + λ2^α + λ3^α − 3 + (J^(−αβ) − 1)/β],

  with α = 2, where the stretch sum is the invariant tr C and no eigen-decomposition is needed:

      W = μ/2 [tr C − 3 + (J^(−2β) − 1)/β],    P = μ (F − J^(−2β) F^(−T)).

  μ is the initial shear modulus and β = ν/(1 − 2ν) sets the initial Poisson ratio ν, so the
  law linearises exactly to `LinearElastic` with the same E, ν. J^(−2β) → ∞ as J → 0: the foam
  stiffens as its cells close, where Hooke's law would let it be crushed through. (β → 0, i.e.
  ν = 0, is the limit W = μ/2 [tr C − 3 − 2 ln J].)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from defonet.errors import ConfigError
from defonet.physics.materials import Material

_EYE = np.eye(3)
#: δ_ik δ_jl, the derivative of F with respect to itself
_IDENTITY4 = np.einsum("ik,jl->ijkl", _EYE, _EYE)


@dataclass(frozen=True)
class LinearElastic:
    lame_lambda_pa: float
    shear_modulus_pa: float
    name: str = "linear"

    def stress_and_terms(self, f: np.ndarray, jac: np.ndarray | None = None):
        lam, mu = self.lame_lambda_pa, self.shear_modulus_pa  # small strain: J is not used
        h = f - _EYE
        strain = 0.5 * (h + np.swapaxes(h, -1, -2))
        trace = np.trace(strain, axis1=-2, axis2=-1)[..., None, None]
        stress = lam * trace * _EYE + 2 * mu * strain
        ones = np.ones(f.shape[:-2])
        return stress, np.broadcast_to(_EYE, f.shape), mu * ones, lam * ones, mu * ones

    def tangent(self, f: np.ndarray) -> np.ndarray:
        return expand_tangent(*self.stress_and_terms(f)[1:])


@dataclass(frozen=True)
class Hyperfoam:
    """One-term Ogden–Storåkers foam with α = 2 (see the module docstring)."""

    shear_modulus_pa: float
    beta: float
    name: str = "hyperelastic"

    def stress_and_terms(self, f: np.ndarray, jac: np.ndarray | None = None):
        """`jac`: det F when the caller has it (the solver's inversion check computed it)."""
        mu, beta = self.shear_modulus_pa, self.beta
        jac = np.linalg.det(f) if jac is None else jac
        if np.any(jac <= 0):
            raise FloatingPointError("an element turned inside out (J <= 0)")
        f_inv_t = np.swapaxes(np.linalg.inv(f), -1, -2)
        scale = jac ** (-2 * beta)  # J^(−2β)
        stress = mu * (f - scale[..., None, None] * f_inv_t)
        # ∂J^(−2β)/∂F = −2β J^(−2β) F^(−T);  ∂F^(−T)_ij/∂F_kl = −F^(−T)_il F^(−T)_kj
        return (stress, f_inv_t, mu * np.ones_like(scale), 2 * beta * mu * scale, mu * scale)

    def tangent(self, f: np.ndarray) -> np.ndarray:
        return expand_tangent(*self.stress_and_terms(f)[1:])

    def uniaxial_nominal_stress_pa(self, stretch: float) -> tuple[float, float]:
        """Closed form for a bar compressed (or stretched) to `stretch` with free sides:
        (axial nominal stress, lateral stretch). Free sides mean P_lateral = 0, i.e.
        λ_lat² = J^(−2β) with J = λ λ_lat², so λ_lat = λ^(−β/(1+2β))."""
        lateral = stretch ** (-self.beta / (1 + 2 * self.beta))
        jac = stretch * lateral**2
        return self.shear_modulus_pa * (stretch - jac ** (-2 * self.beta) / stretch), lateral


def expand_tangent(m, c0, c1, c2) -> np.ndarray:
    """The full A_ijkl = c0 δ_ik δ_jl + c1 M_ij M_kl + c2 M_il M_kj (..., 3, 3, 3, 3)."""
    c = [np.asarray(v)[..., None, None, None, None] for v in (c0, c1, c2)]
    return (c[0] * _IDENTITY4 + c[1] * np.einsum("...ij,...kl->...ijkl", m, m)
            + c[2] * np.einsum("...il,...kj->...ijkl", m, m))


MODELS = ("hyperelastic", "linear")


def material_law(material: Material, model: str) -> LinearElastic | Hyperfoam:
    """The law for `material` under `physics.model` ("hyperelastic" or "linear")."""
    if model == "linear":
        return LinearElastic(material.lame_lambda_pa, material.shear_modulus_pa)
    if model == "hyperelastic":
        nu = material.poisson_ratio
        if nu < 0:
            raise ConfigError(f"material {material.name!r}: the hyperfoam law needs "
                              f"poisson_ratio >= 0, got {nu!r}")
        return Hyperfoam(material.shear_modulus_pa, nu / (1 - 2 * nu))
    raise ConfigError(f"physics.model must be one of {list(MODELS)}, got {model!r}")
