"""Margins from several seeds: each seed's own split-conformal margin against two margins of
the seeds' ensemble, on the same calibration and test samples.

With K trained seeds there are three ways to put an interval on a max-deflection readout, all
split conformal at the members' level 1 − α (so their coverage promise is the same and their
widths can be compared):

- **single model**: one seed and the margin stored in its checkpoint (what `defonet predict`
  uses), summarised over the K seeds;
- **ensemble mean**: the mean of the K readouts, with the members' score (relative:
  q·(sag + floor)) calibrated afresh on the mean's errors;
- **ensemble spread** (a deep ensemble): the mean ± q·(σ + floor), σ the seeds' standard
  deviation. The seeds disagree most where the data say least, so the interval widens where
  the error is large and narrows where the seeds agree.

The calibration samples are the members' own calibration split (the validation split); the
test split is never among them (`coverage.check_disjoint`). Which margin is tighter at the
same level is what `compare_margins` reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from defonet.data.dataset import TEST_SPLIT
from defonet.errors import UserError
from defonet.evaluation.coverage import check_disjoint
from defonet.models.calibration import (
    Calibration,
    conformal_quantile,
    covered,
    readouts_m,
    scale_m,
    scores,
    within,
)
from defonet.outputs import finite_or_none  # null = +inf (too few samples)


def spread_m(member_readouts_m: np.ndarray) -> np.ndarray:
    """Per sample, the standard deviation (m) of K members' readouts (K × n; ddof 1)."""
    return np.std(member_readouts_m, axis=0, ddof=1)


def spread_scores(mean_m, spread, fem_m, floor_m: float) -> np.ndarray:
    """|mean − FEM| / (σ + floor): the deep-ensemble conformity score."""
    return np.abs(np.asarray(mean_m) - np.asarray(fem_m)) / (np.asarray(spread) + floor_m)


@dataclass(frozen=True)
class Margin:
    """One method's intervals on the test split."""

    name: str
    quantile: float  # of its score on the calibration samples (+inf: too few for the level)
    half_width_m: np.ndarray  # per test sample
    hits: np.ndarray  # per test sample: the interval holds the FEM value

    def summary(self) -> dict:
        finite = self.half_width_m[np.isfinite(self.half_width_m)]
        return {"method": self.name, "quantile": finite_or_none(self.quantile),
                "coverage": float(np.mean(self.hits)),
                "mean_width_cm": float(200 * finite.mean()) if finite.size else None,
                "median_width_cm": float(200 * np.median(finite)) if finite.size else None,
                "unbounded": int(np.sum(~np.isfinite(self.half_width_m)))}


def ensemble_margins(calibration: Calibration, cal_readouts_m: np.ndarray, cal_fem_m,
                     test_readouts_m: np.ndarray, test_fem_m) -> list[Margin]:
    """The ensemble mean's and the ensemble spread's margins at the members' level, score and
    floor, from K × n_cal and K × n_test member readouts."""
    alpha, floor_m = calibration.alpha, calibration.scale_floor_m
    cal_mean, test_mean = cal_readouts_m.mean(axis=0), test_readouts_m.mean(axis=0)
    q_mean = conformal_quantile(scores(cal_mean, cal_fem_m, calibration.score, floor_m), alpha)
    half_mean = (np.full(test_mean.shape, q_mean) if calibration.score == "absolute"
                 else q_mean * scale_m(test_mean, floor_m))
    q_spread = conformal_quantile(spread_scores(cal_mean, spread_m(cal_readouts_m), cal_fem_m,
                                                floor_m), alpha)
    half_spread = q_spread * (spread_m(test_readouts_m) + floor_m)
    return [Margin("ensemble mean", q_mean, half_mean, within(test_mean, test_fem_m, half_mean)),
            Margin("ensemble spread", q_spread, half_spread,
                   within(test_mean, test_fem_m, half_spread))]


def member_margin(calibration: Calibration, readout_m, fem_m, conditions) -> Margin:
    """One seed with the margin stored in its checkpoint."""
    half = np.asarray([calibration.half_width_m(p, c)
                       for p, c in zip(readout_m, conditions, strict=True)])
    return Margin("single model", calibration.quantile, half,
                  covered(calibration, readout_m, fem_m, conditions))


def compare_margins(members: Sequence, dataset) -> dict:
    """Every margin of K loaded, calibrated generators (one per seed, same dataset) on the
    dataset's test split; the members' calibrations must agree on level, score, floor and
    samples."""
    if len(members) < 2:
        raise UserError(f"an ensemble needs at least 2 checkpoints, got {len(members)}")
    calibrations = [m.calibration for m in members]
    if any(c is None for c in calibrations):
        raise UserError("every checkpoint needs a calibration (train with calibration.alpha "
                        "set, or `defonet calibrate`): an ensemble margin is compared with "
                        "each member's own")
    first = calibrations[0]
    for other in calibrations[1:]:
        if ((other.alpha, other.score, other.scale_floor_m, other.samples)
                != (first.alpha, first.score, first.scale_floor_m, first.samples)):
            raise UserError("the checkpoints were calibrated differently (level, score, floor "
                            "or samples): calibrate them alike to compare margins")
    names = {entry["name"]: i for i, entry in enumerate(dataset.samples_meta)}
    missing = [s for s in first.samples if s not in names]
    if missing:
        raise UserError(f"the calibration samples ({missing[0]!r}, ...) are not in dataset "
                        f"{dataset.root}: use the dataset the checkpoints were trained on")
    cal = [names[s] for s in first.samples]
    test = dataset.indices(TEST_SPLIT)
    if not test:
        raise UserError(f"dataset {dataset.root} has no test split")
    check_disjoint(first, [dataset.samples_meta[i]["name"] for i in test], "the ensemble")
    cal_readouts, test_readouts = [], []
    for loaded in members:
        predicted, cal_fem = readouts_m(loaded, dataset, cal)
        cal_readouts.append(predicted)
        predicted, test_fem = readouts_m(loaded, dataset, test)
        test_readouts.append(predicted)
    cal_readouts, test_readouts = np.stack(cal_readouts), np.stack(test_readouts)
    conditions = [dataset.samples_meta[i].get("condition", {}) for i in test]
    singles = [member_margin(c, r, test_fem, conditions).summary()
               for c, r in zip(calibrations, test_readouts, strict=True)]
    ensemble = [m.summary() for m in ensemble_margins(first, cal_readouts, cal_fem,
                                                      test_readouts, test_fem)]
    single = {"method": "single model", "members": singles}
    for key in ("coverage", "mean_width_cm", "median_width_cm"):
        values = [s[key] for s in singles if s[key] is not None]
        single[key] = float(np.mean(values)) if values else None
        single[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    rows = [single, *ensemble]
    bounded = [r for r in rows if r["mean_width_cm"] is not None]
    return {"nominal": first.confidence, "score": first.score, "members": len(members),
            "calibration_split": first.split, "calibration_n": first.n, "test_n": len(test),
            "rows": rows,
            "tightest": min(bounded, key=lambda r: r["mean_width_cm"])["method"] if bounded
            else None}


def margins_table(result: dict) -> list[str]:
    """The comparison as Markdown lines: what was compared, the table, the tightest."""
    def cm(value):
        return "unbounded" if value is None else f"{value:.2f}"

    lines = [f"{result['members']} seeds, {100 * result['nominal']:.0f} % split-conformal "
             f"margins ({result['score']} score) calibrated on the same "
             f"{result['calibration_n']} {result['calibration_split']!r} samples, measured on "
             f"the {result['test_n']} test samples.", "",
             "| margin | test coverage | mean width (cm) | median width (cm) |",
             "|---|---|---|---|"]
    for row in result["rows"]:
        if row["method"] == "single model":
            spread = (f" ± {100 * row['coverage_std']:.1f}" if row.get("coverage_std") is not None
                      else "")
            width = ("" if row.get("mean_width_cm_std") is None
                     else f" ± {row['mean_width_cm_std']:.2f}")
            lines.append(f"| single model (each seed's own; mean over seeds) | "
                         f"{100 * row['coverage']:.1f} %{spread} | {cm(row['mean_width_cm'])}"
                         f"{width} | {cm(row['median_width_cm'])} |")
        else:
            lines.append(f"| {row['method']} | {100 * row['coverage']:.1f} % | "
                         f"{cm(row['mean_width_cm'])} | {cm(row['median_width_cm'])} |")
    if result["tightest"] is not None:
        lines += ["", f"Tightest at the same nominal level: **{result['tightest']}** (by mean "
                  "width; read its coverage beside it: a margin that covers less than the "
                  "level on the test split is not tighter for free)."]
    return lines


def margins_markdown(result: dict, title: str) -> str:
    return "\n".join([f"# {title}", "", *margins_table(result)]) + "\n"
