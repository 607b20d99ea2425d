"""Baselines the GAN is judged against, all scored through the same metrics.

- no deformation: the full *undeformed* body stands in for the prediction. It scores the shape
  completion part of the task (input view -> full body) and gets zero deflection, so any
  deflection skill of a model shows as the margin over it.
- autoencoder alone: the same generator trained with beta = 1 (no adversarial term); it is a
  second checkpoint and is evaluated exactly like the GAN (see `evaluate.py`).
- Euler-Bernoulli: the closed-form simply supported beam from the known geometry in a bridge
  sample's meta; it predicts the max deflection and its location, not a grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Where the autoencoder-alone checkpoint of experiment `name` lives (trained with loss.beta=1).
AUTOENCODER_CHECKPOINT = "models/{experiment}_ae/generator.pt"

EB_KEYS = ("length_m", "force_n", "load_position_m", "youngs_modulus_pa", "second_moment_m4")


def autoencoder_checkpoint_path(experiment: str, root: str | Path = ".") -> Path:
    return Path(root) / AUTOENCODER_CHECKPOINT.format(experiment=experiment)


def no_deformation_grids(arrays: dict[str, np.ndarray], kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(values, binary) of the undeformed body in the readout `kind` ("tsdf" or "fraction")."""
    values = arrays["undeformed_tsdf"] if kind == "tsdf" else arrays["undeformed_fraction"]
    return values, arrays["undeformed_binary"]


@dataclass(frozen=True)
class BeamPrediction:
    max_deflection_m: float
    max_x_m: float


def has_beam_geometry(meta: dict) -> bool:
    return meta.get("scene", "bridge") == "bridge" and all(
        isinstance(meta.get(key), (int, float)) for key in EB_KEYS
    )


def _patch_length_m(meta: dict) -> float:
    patch = meta.get("load_patch_m")
    if isinstance(patch, (list, tuple)) and patch and isinstance(patch[0], (int, float)):
        return max(float(patch[0]), 0.0)
    return 0.0


def euler_bernoulli_profile_m(meta: dict, x_m: np.ndarray) -> np.ndarray:
    """Beam deflection (positive down) at world x from a bridge's meta; 0 off the span.

    A load spread over a contact patch (`meta["load_patch_m"]`, along the span first) is
    superposed as the simulator's own beam check does; without one it is a point load.
    """
    from defonet.physics.beam import patch_load_deflection_m, simply_supported_deflection_m

    x_m = np.asarray(x_m, dtype=float)
    length_m = float(meta["length_m"])
    on_span = (x_m >= 0.0) & (x_m <= length_m)
    args = (length_m, float(meta["force_n"]), float(meta["load_position_m"]))
    stiffness = (float(meta["youngs_modulus_pa"]), float(meta["second_moment_m4"]))
    patch_m = _patch_length_m(meta)
    profile = np.zeros_like(x_m)
    if patch_m > 0:
        profile[on_span] = patch_load_deflection_m(x_m[on_span], *args, patch_m, *stiffness)
    else:
        profile[on_span] = simply_supported_deflection_m(x_m[on_span], *args, *stiffness)
    return profile


def euler_bernoulli_prediction(meta: dict, samples: int = 2001) -> BeamPrediction:
    """Max deflection and its x from the beam formula (NaN for a sample without beam geometry)."""
    if not has_beam_geometry(meta):
        return BeamPrediction(math.nan, math.nan)
    x_m = np.linspace(0.0, float(meta["length_m"]), samples)
    profile = euler_bernoulli_profile_m(meta, x_m)
    peak = int(np.argmax(profile))
    return BeamPrediction(float(profile[peak]), float(x_m[peak]))
