"""Closed-form estimate of a foam layer's sink under a uniformly loaded rectangle.

Steinbrenner's layered Boussinesq method (Steinbrenner 1934; Bowles, Foundation Analysis and
Design, §5-6): the settlement at the corner of a B × L rectangle (B ≤ L) carrying pressure q on
an elastic layer of thickness H over a rigid base is

    s = q B / E · [(1 − ν²) F1 + (1 − ν − 2ν²) F2],   M = L/B, N = H/B,

with F1, F2 below. The centre of a rectangle is the shared corner of four quarter rectangles.
It neglects the lateral edges of the block and the base's shear restraint, so FEM agrees with
it to a few per cent, not exactly.
"""

from __future__ import annotations

import math


def _steinbrenner_f1(m: float, n: float) -> float:
    r_mn = math.sqrt(m * m + n * n + 1)
    a0 = m * math.log((1 + math.sqrt(m * m + 1)) * math.sqrt(m * m + n * n)
                      / (m * (1 + r_mn)))
    a1 = math.log((m + math.sqrt(m * m + 1)) * math.sqrt(1 + n * n) / (m + r_mn))
    return (a0 + a1) / math.pi


def _steinbrenner_f2(m: float, n: float) -> float:
    return n / (2 * math.pi) * math.atan(m / (n * math.sqrt(m * m + n * n + 1)))


def corner_settlement_m(pressure_pa: float, width_m: float, length_m: float, layer_m: float,
                        youngs_modulus_pa: float, poisson_ratio: float) -> float:
    b, l_ = sorted((width_m, length_m))
    m, n = l_ / b, layer_m / b
    nu = poisson_ratio
    factor = (1 - nu * nu) * _steinbrenner_f1(m, n) + (1 - nu - 2 * nu * nu) * _steinbrenner_f2(m, n)
    return pressure_pa * b / youngs_modulus_pa * factor


def layered_centre_sink_m(force_n: float, patch_m: tuple[float, float], layer_m: float,
                          youngs_modulus_pa: float, poisson_ratio: float) -> float:
    """Sink under the centre of a uniformly loaded rectangular patch on a layer of foam."""
    along, across = patch_m
    pressure = force_n / (along * across)
    return 4 * corner_settlement_m(pressure, along / 2, across / 2, layer_m, youngs_modulus_pa,
                                   poisson_ratio)
