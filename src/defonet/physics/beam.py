"""Closed-form Euler–Bernoulli results for a simply supported span (the FEM's reference)."""

from __future__ import annotations

import numpy as np


def rectangular_second_moment_m4(width_m: float, thickness_m: float) -> float:
    """Second moment of area of a rectangular section about its horizontal centroidal axis."""
    return width_m * thickness_m**3 / 12.0


def simply_supported_deflection_m(x_m, length_m: float, force_n: float, load_position_m: float,
                                  youngs_modulus_pa: float, second_moment_m4: float) -> np.ndarray:
    """Deflection (positive = down) of a simply supported beam under a point load at `a`.

    Standard result (e.g. Roark's Formulas, table 8.1 case 1e): with b = L − a,
    w(x) = F b x (L² − b² − x²) / (6 L E I) for x ≤ a, and the mirror image for x > a.
    """
    x = np.asarray(x_m, dtype=float)
    a = float(load_position_m)
    b = length_m - a
    ei = youngs_modulus_pa * second_moment_m4
    left = force_n * b * x * (length_m**2 - b**2 - x**2) / (6 * length_m * ei)
    xr = length_m - x
    right = force_n * a * xr * (length_m**2 - a**2 - xr**2) / (6 * length_m * ei)
    return np.where(x <= a, left, right)


def patch_load_deflection_m(x_m, length_m: float, force_n: float, load_position_m: float,
                            patch_length_m: float, youngs_modulus_pa: float,
                            second_moment_m4: float, n_points: int = 64) -> np.ndarray:
    """Deflection under a load spread uniformly over `patch_length_m` centred at the position.

    Superposes the point-load solution over the patch with the midpoint rule (converges as
    1/n², so 64 points are exact to plotting precision).
    """
    half = patch_length_m / 2
    offsets = (np.arange(n_points) + 0.5) / n_points * patch_length_m - half
    x = np.asarray(x_m, dtype=float)
    total = np.zeros_like(x)
    for offset in offsets:
        total += simply_supported_deflection_m(x, length_m, force_n / n_points,
                                               load_position_m + offset, youngs_modulus_pa,
                                               second_moment_m4)
    return total


def max_deflection_m(length_m: float, force_n: float, load_position_m: float,
                     youngs_modulus_pa: float, second_moment_m4: float,
                     patch_length_m: float = 0.0, n_samples: int = 2001) -> tuple[float, float]:
    """(max deflection, its x) for a point or patch load, by dense sampling of the curve."""
    x = np.linspace(0.0, length_m, n_samples)
    if patch_length_m > 0:
        w = patch_load_deflection_m(x, length_m, force_n, load_position_m, patch_length_m,
                                    youngs_modulus_pa, second_moment_m4)
    else:
        w = simply_supported_deflection_m(x, length_m, force_n, load_position_m,
                                          youngs_modulus_pa, second_moment_m4)
    i = int(np.argmax(w))
    return float(w[i]), float(x[i])
