"""Calibrated margins for the max-deflection readout: split conformal prediction.

A trained generator's max-deflection readout is off the FEM by some amount nobody can see
from one prediction. Split conformal prediction turns held-out errors into a margin with a
guarantee that needs no model of the errors: if the calibration samples and a new sample are
exchangeable, the interval `predicted ± q·scale` holds the FEM's value with probability
≥ 1 − α, where q is the ⌈(n + 1)(1 − α)⌉-th smallest of the n calibration scores
(error / scale; docs/calibration.md).
Fewer than ⌈1/α⌉ − 1 samples cannot support the level: q is then infinite and every verdict
is "uncertain", which is the honest answer.

The calibration samples are the validation split (never the test split, whose coverage the
evaluation reports); their names travel with the margin so an evaluation can prove the two
are disjoint. The score is relative by default (`SCORES` says why). Optionally the margin is
per group (e.g. per material), falling back to the
pooled one where a group is too small to support the level on its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from defonet.errors import UserError
from defonet.outputs import finite_or_none  # null = +inf (too few samples)

#: The conformity scores: `absolute` |ŷ − y| (a constant half-width q), or `relative`
#: |ŷ − y| / (max(ŷ, 0) + floor) (half-width q·(max(ŷ, 0) + floor)). The readout's error grows
#: with the deflection (a 5 cm sag is missed by centimetres, a 2 mm one by a millimetre), so
#: a constant margin sized by the largest loads is far too wide at the clearance; the floor (a
#: voxel by default) keeps a margin where the predicted sag is nil. Both keep the guarantee:
#: the scale is a fixed function of the prediction.
SCORES = ("absolute", "relative")


def conformal_quantile(errors: Sequence[float], alpha: float) -> float:
    """The split-conformal quantile of non-negative scores at miscoverage `alpha`.

    The ⌈(n + 1)(1 − α)⌉-th smallest score (the finite-sample correction: with n scores the
    plain (1 − α) quantile under-covers); +inf when that rank exceeds n. A non-finite score
    (a prediction with no readable surface) ranks above every finite one."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    values = np.sort(np.where(np.isfinite(errors), np.abs(errors), np.inf))
    n = len(values)
    rank = math.ceil((n + 1) * (1.0 - alpha) - 1e-12)  # 1e-12: (n+1)(1-α) exact in decimals
    if rank > n or n == 0:
        return math.inf
    return float(values[rank - 1])


def minimum_samples(alpha: float) -> int:
    """The fewest calibration samples that give a finite quantile at `alpha`."""
    return math.ceil((1.0 - alpha) / alpha - 1e-12)


@dataclass(frozen=True)
class Calibration:
    """A margin for a checkpoint's max-deflection readout, stored in its header."""

    alpha: float
    score: str  # one of SCORES
    scale_floor_m: float  # the relative score's floor (unused by the absolute one)
    quantile: float  # pooled over every calibration sample; metres for `absolute`
    n: int
    split: str
    samples: tuple[str, ...]
    group_by: str | None = None
    #: group value -> (quantile, n); only groups large enough for a finite quantile
    groups: dict[str, tuple[float, int]] = field(default_factory=dict)

    @property
    def confidence(self) -> float:
        return 1.0 - self.alpha

    def quantile_for(self, condition: Mapping | None = None) -> float:
        """The quantile for one prediction: its group's, else the pooled one."""
        if self.group_by and condition is not None:
            key = condition.get(self.group_by)
            if key is not None and str(key) in self.groups:
                return self.groups[str(key)][0]
        return self.quantile

    def half_width_m(self, deflection_m: float, condition: Mapping | None = None) -> float:
        """The interval's half-width around a predicted max deflection (+inf if unbounded)."""
        quantile = self.quantile_for(condition)
        if self.score == "absolute":
            return quantile
        if not math.isfinite(deflection_m):
            return math.inf
        return quantile * scale_m(deflection_m, self.scale_floor_m) if math.isfinite(
            quantile) else math.inf

    def to_dict(self) -> dict:
        return {"method": "split_conformal", "alpha": self.alpha, "score": self.score,
                "scale_floor_m": self.scale_floor_m, "quantile": finite_or_none(self.quantile),
                "n": self.n, "split": self.split, "samples": list(self.samples),
                "group_by": self.group_by,
                "groups": {k: {"quantile": finite_or_none(q), "n": n}
                           for k, (q, n) in self.groups.items()}}

    @classmethod
    def from_dict(cls, data: Mapping) -> Calibration:
        try:
            if data.get("method") != "split_conformal":
                raise ValueError(f"unknown calibration method {data.get('method')!r}")
            alpha = float(data["alpha"])
            if not 0.0 < alpha < 1.0:
                raise ValueError(f"alpha {alpha} outside (0, 1)")
            score = str(data["score"])
            if score not in SCORES:
                raise ValueError(f"unknown score {score!r}")
            groups = {str(k): (_quantile_from_json(v["quantile"]), int(v["n"]))
                      for k, v in dict(data.get("groups") or {}).items()}
            return cls(alpha=alpha, score=score, scale_floor_m=float(data["scale_floor_m"]),
                       quantile=_quantile_from_json(data["quantile"]), n=int(data["n"]),
                       split=str(data["split"]), samples=tuple(str(s) for s in data["samples"]),
                       group_by=data.get("group_by"), groups=groups)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise UserError(f"the checkpoint's calibration is malformed: {exc}") from None


def scale_m(deflection_m, floor_m: float):
    """The relative score's scale: the predicted sag (never below 0) plus the floor."""
    return np.maximum(deflection_m, 0.0) + floor_m


def scores(predicted_m, fem_m, score: str, floor_m: float) -> np.ndarray:
    """Conformity scores of predictions against the FEM (non-finite where either is)."""
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {score!r}")
    predicted = np.asarray(predicted_m, dtype=float)
    errors = np.abs(predicted - np.asarray(fem_m, dtype=float))
    return errors if score == "absolute" else errors / scale_m(predicted, floor_m)


def _quantile_from_json(value) -> float:
    if value is None:
        return math.inf
    value = float(value)
    if not value >= 0:
        raise ValueError(f"a quantile must be >= 0, got {value}")
    return value


def calibrate_scores(sample_scores: Sequence[float], alpha: float, score: str,
                     scale_floor_m: float, split: str, samples: Sequence[str],
                     group_values: Sequence[str] | None = None,
                     group_by: str | None = None) -> Calibration:
    """A Calibration from per-sample conformity scores (and, optionally, their groups)."""
    values = np.asarray(sample_scores, dtype=float)
    groups: dict[str, tuple[float, int]] = {}
    if group_by is not None and group_values is not None:
        keys = np.asarray([str(v) for v in group_values])
        for key in sorted(set(keys.tolist())):
            mine = values[keys == key]
            quantile = conformal_quantile(mine, alpha)
            if math.isfinite(quantile):  # a too-small group falls back to the pooled margin
                groups[key] = (quantile, int(len(mine)))
    return Calibration(alpha=float(alpha), score=score, scale_floor_m=float(scale_floor_m),
                       quantile=conformal_quantile(values, alpha), n=int(len(values)),
                       split=str(split), samples=tuple(samples), group_by=group_by,
                       groups=groups)


def readouts_m(loaded, dataset, indices: Sequence[int], batch_size: int = 8,
               ) -> tuple[np.ndarray, np.ndarray]:
    """(predicted, FEM) max deflection (m) of a loaded generator on dataset samples, the
    prediction read with the same rule as training and evaluation
    (`geometry.readout.max_deflection` against the undeformed grid of the model's readout
    kind). NaN where unknown."""
    from defonet.geometry.readout import max_deflection

    kind = loaded.readout_kind
    undeformed_key = "undeformed_tsdf" if kind == "tsdf" else "undeformed_fraction"
    predicted, fem = [], []
    for start in range(0, len(indices), batch_size):
        batch = list(indices[start:start + batch_size])
        arrays = [dataset.arrays(i) for i in batch]
        outputs = loaded.predict(np.stack([a["input"] for a in arrays]),
                                 dataset.condition_matrix(batch))
        for index, sample, output in zip(batch, arrays, outputs, strict=True):
            fem.append(float(dataset.samples_meta[index].get("meta", {}).get(
                "max_deflection_m", math.nan)))
            predicted.append(max_deflection(sample[undeformed_key], output, dataset.grid,
                                            kind).max_m)
    return np.asarray(predicted, dtype=float), np.asarray(fem, dtype=float)


def calibrate_on_split(loaded, dataset, split: str, alpha: float, score: str,
                       scale_floor_voxels: float, group_by: str | None = None,
                       forbidden_splits: Sequence[str] = ()) -> Calibration:
    """Calibrate a loaded generator on one split of its dataset."""
    if split in forbidden_splits:
        raise UserError(f"calibration split {split!r} is refused: a margin must come from "
                        f"samples the model neither trains nor is tested on (not "
                        f"{' or '.join(forbidden_splits)}); use the validation split")
    indices = dataset.indices(split)
    if not indices:
        raise UserError(f"dataset {dataset.root} has no {split!r} samples to calibrate on")
    floor_m = float(scale_floor_voxels) * dataset.grid.pitch_m
    names = [dataset.samples_meta[i]["name"] for i in indices]
    groups = None  # checked before the network runs: a typo fails fast
    if group_by is not None:
        groups = [_group_value(dataset.samples_meta[i], group_by) for i in indices]
    predicted, fem = readouts_m(loaded, dataset, indices)
    return calibrate_scores(scores(predicted, fem, score, floor_m), alpha, score, floor_m,
                            split, names, groups, group_by)


def describe(calibration: Calibration) -> str:
    """One line: level, score, quantile (and the half-width it gives at 1 cm), sample count."""
    def quantile_text(quantile: float) -> str:
        if not math.isfinite(quantile):
            return "unbounded (too few samples for the level)"
        if calibration.score == "absolute":
            return f"±{quantile * 100:.3f} cm"
        at_cm = quantile * scale_m(0.01, calibration.scale_floor_m) * 100
        return f"q={quantile:.3f} (±{at_cm:.3f} cm at a 1 cm sag)"

    line = (f"{100 * calibration.confidence:.0f}% split-conformal margin, {calibration.score} "
            f"score, {quantile_text(calibration.quantile)} from {calibration.n} "
            f"{calibration.split!r} samples")
    for key, (quantile, n) in calibration.groups.items():
        line += f"; {calibration.group_by}={key}: {quantile_text(quantile)} (n={n})"
    return line


def trained_split(loaded) -> str:
    """The split a checkpoint was trained on (recorded since calibration exists; older
    checkpoints were all trained on "train")."""
    return str(loaded.extra.get("train_split", "train"))


def _group_value(entry: Mapping, group_by: str) -> str:
    value = entry.get("condition", {}).get(group_by, entry.get("meta", {}).get(group_by))
    if value is None:
        raise UserError(f"calibration group_by={group_by!r}: sample {entry.get('name')!r} "
                        f"has no such condition or meta field")
    return str(value)


def covered(calibration: Calibration, predicted_m, fem_m, conditions=None) -> np.ndarray:
    """Per sample: does the interval around the prediction hold the FEM value?"""
    predicted = np.asarray(predicted_m, dtype=float)
    fem = np.asarray(fem_m, dtype=float)
    conditions = conditions if conditions is not None else [None] * len(predicted)
    half = np.asarray([calibration.half_width_m(p, c) for p, c in zip(predicted, conditions,
                                                                       strict=True)])
    return within(predicted, fem, half)


def within(predicted_m, fem_m, half_width_m) -> np.ndarray:
    """Per sample: is the FEM value inside predicted ± half-width? (An unreadable prediction
    or FEM value is outside every interval but an unbounded one.)"""
    error = np.abs(np.asarray(predicted_m, dtype=float) - np.asarray(fem_m, dtype=float))
    return np.where(np.isfinite(error), error, np.inf) <= half_width_m
