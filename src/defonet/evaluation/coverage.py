"""How well a checkpoint's calibrated interval holds on the test split.

The margin stored in a checkpoint (models.calibration) is split conformal: it promises that
the interval around a predicted max deflection holds the FEM's value for at least 1 − α of
new samples. This module measures that promise on the evaluated split — coverage beside the
nominal level, the interval's width — and what the three-way verdict does with it: how many
samples end safe, unsafe or uncertain, and whether any the FEM calls unsafe is called safe
(the one error a robot cannot afford).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from defonet.errors import DataError
from defonet.models.calibration import Calibration, covered
from defonet.planning.safety import SAFE, UNCERTAIN, UNSAFE, assess


def check_disjoint(calibration: Calibration, evaluated: Sequence[str], method: str) -> None:
    """Refuse to report coverage on samples the margin was measured on."""
    shared = sorted(set(calibration.samples) & set(evaluated))
    if shared:
        raise DataError(f"{method}: {len(shared)} evaluated samples ({', '.join(shared[:3])}"
                        f"{', ...' if len(shared) > 3 else ''}) are among its calibration "
                        f"samples ({calibration.split!r} split): coverage there proves nothing")


def coverage_summary(calibration: Calibration, rows: Sequence[Mapping],
                     clearance_m: float) -> dict:
    """Coverage, widths and verdict counts of one method's rows (scoring rows: sample,
    predicted_max_m, fem_max_m and the condition fields)."""
    predicted = np.asarray([r["predicted_max_m"] for r in rows], dtype=float)
    fem = np.asarray([r["fem_max_m"] for r in rows], dtype=float)
    half = np.asarray([calibration.half_width_m(p, r) for p, r in zip(predicted, rows,
                                                                       strict=True)])
    hits = covered(calibration, predicted, fem, list(rows))
    statuses = [assess(p, clearance_m, h, calibration.confidence).status
                for p, h in zip(predicted, half, strict=True)]
    fem_unsafe = [math.isfinite(f) and f >= clearance_m for f in fem]
    finite = half[np.isfinite(half)]
    return {
        "nominal": calibration.confidence, "coverage": float(np.mean(hits)) if len(hits) else None,
        "n": len(rows), "calibration_n": calibration.n, "calibration_split": calibration.split,
        "score": calibration.score, "quantile": calibration.quantile,
        "mean_width_cm": float(200 * finite.mean()) if finite.size else None,
        "median_width_cm": float(200 * np.median(finite)) if finite.size else None,
        "width_at_clearance_cm": 200 * calibration.half_width_m(clearance_m),
        "unbounded": int(np.sum(~np.isfinite(half))),
        "verdicts": {s: statuses.count(s) for s in (SAFE, UNSAFE, UNCERTAIN)},
        "fem_unsafe_called_safe": int(sum(u and s == SAFE for u, s in zip(
            fem_unsafe, statuses, strict=True))),
        "fem_safe_called_unsafe": int(sum((not u) and s == UNSAFE for u, s in zip(
            fem_unsafe, statuses, strict=True))),
        "fem_unsafe": int(sum(fem_unsafe)),
    }


def coverage_tables(calibrations: Mapping[str, Calibration | None],
                    rows: Mapping[str, Sequence[Mapping]], clearance_m: float) -> dict:
    """Per method: its coverage summary, or why there is none (an uncalibrated checkpoint)."""
    out = {}
    for method, calibration in calibrations.items():
        mine = rows.get(method, [])
        if calibration is None:
            out[method] = {"calibrated": False,
                           "note": "the checkpoint holds no calibration: no interval claimed"}
            continue
        check_disjoint(calibration, [r["sample"] for r in mine], method)
        out[method] = {"calibrated": True, **coverage_summary(calibration, mine, clearance_m)}
    return out
