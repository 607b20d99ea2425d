"""Calibrated margins: split-conformal quantiles, their coverage, the three-way verdict, and
how a checkpoint carries (or lacks) its calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from defonet.errors import DataError, UserError
from defonet.evaluation.coverage import check_disjoint, coverage_summary, coverage_tables
from defonet.models.calibration import (
    Calibration,
    calibrate_scores,
    conformal_quantile,
    covered,
    minimum_samples,
    scores,
)
from defonet.planning.safety import SAFE, UNCERTAIN, UNSAFE, assess, blocks

ALPHA = 0.1


def test_quantile_uses_the_finite_sample_rank():
    errors = np.arange(1.0, 20.0)  # 1 .. 19
    # ⌈(19 + 1)(1 − 0.1)⌉ = 18: the 18th smallest, not the plain 90 % quantile (17.2)
    assert conformal_quantile(errors, ALPHA) == 18.0
    assert conformal_quantile(np.arange(1.0, 10.0), ALPHA) == 9.0  # n = 9: rank 9, the max
    assert conformal_quantile(np.arange(1.0, 9.0), ALPHA) == math.inf  # n = 8 cannot support it
    assert minimum_samples(ALPHA) == 9 and minimum_samples(0.2) == 4
    # order and sign do not matter; a NaN (unreadable prediction) ranks above everything
    assert conformal_quantile(-errors[::-1], ALPHA) == 18.0
    assert conformal_quantile([*range(1, 19), math.nan], ALPHA) == 18.0
    assert conformal_quantile([*range(1, 18), math.nan, math.nan], ALPHA) == math.inf


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("n_calibration", [19, 50])
def test_interval_covers_new_draws_at_the_nominal_level(seed, n_calibration):
    """Averaged over many calibrations, P(new error ≤ q) lies in [1 − α, 1 − α + 1/(n + 1)]
    (the conformal guarantee), within binomial tolerance."""
    rng = np.random.default_rng(seed)
    trials, draws = 400, 200
    hits = 0
    for _ in range(trials):
        q = conformal_quantile(np.abs(rng.standard_t(3, n_calibration)), ALPHA)
        hits += int(np.sum(np.abs(rng.standard_t(3, draws)) <= q))
    rate = hits / (trials * draws)
    # the spread across calibrations dominates: sd of the mean ≈ sqrt(α(1−α)/(n+2)/trials)
    tolerance = 4 * math.sqrt(ALPHA * (1 - ALPHA) / (n_calibration + 2) / trials)
    assert 1 - ALPHA - tolerance <= rate <= 1 - ALPHA + 1 / (n_calibration + 1) + tolerance


def test_relative_score_widens_with_the_prediction_and_still_covers():
    """Errors proportional to the sag: the relative score's interval grows with the predicted
    sag and covers ≥ 1 − α, where one absolute margin would be far too wide at small sags."""
    rng = np.random.default_rng(7)
    floor_m = 0.002

    def draw(n):
        truth = rng.uniform(0.0, 0.05, n)
        return truth + 0.2 * (truth + floor_m) * rng.standard_normal(n), truth

    predicted, truth = draw(200)
    relative = calibrate_scores(scores(predicted, truth, "relative", floor_m), ALPHA,
                                "relative", floor_m, "val", [f"s{i}" for i in range(200)])
    absolute = calibrate_scores(scores(predicted, truth, "absolute", floor_m), ALPHA,
                                "absolute", floor_m, "val", [f"s{i}" for i in range(200)])
    assert relative.half_width_m(0.04) > 5 * relative.half_width_m(0.002)
    assert absolute.half_width_m(0.04) == absolute.half_width_m(0.002)
    assert relative.half_width_m(0.002) < 0.5 * absolute.half_width_m(0.002)
    new_predicted, new_truth = draw(4000)
    for calibration in (relative, absolute):
        rate = float(np.mean(covered(calibration, new_predicted, new_truth)))
        assert rate >= 1 - ALPHA - 4 * math.sqrt(ALPHA * (1 - ALPHA) / 200)


@pytest.mark.parametrize("sag_mm, half_mm, status", [
    (10.0, 2.0, SAFE),        # 8-12 mm: all below 15 mm
    (14.0, 2.0, UNCERTAIN),   # 12-16 mm straddles
    (15.0, 0.0, UNSAFE),      # exactly at the clearance, no doubt: unsafe (as without interval)
    (16.0, 2.0, UNCERTAIN),   # 14-18 mm straddles although the point estimate is unsafe
    (20.0, 2.0, UNSAFE),      # 18-22 mm: all at or above
    (12.99, 2.0, SAFE),       # upper end 14.99 mm just below
    (17.0, 2.0, UNSAFE),      # lower end exactly 15 mm: at the clearance counts as unsafe
    (1.0, math.inf, UNCERTAIN),  # too few calibration samples: nothing is certain
])
def test_three_way_verdict(sag_mm, half_mm, status):
    verdict = assess(sag_mm / 1000, 0.015, half_mm / 1000, 0.9)
    assert verdict.status == status and verdict.label == status.upper()
    assert verdict.safe == (status == SAFE)
    assert verdict.calibrated and verdict.confidence == 0.9
    low, high = verdict.interval_m
    assert low == pytest.approx(max(sag_mm - half_mm, 0) / 1000)
    assert high == pytest.approx((sag_mm + half_mm) / 1000)
    assert "90% interval" in verdict.reason
    data = verdict.to_dict()
    assert data["status"] == status and data["confidence"] == 0.9


def test_verdict_without_interval_is_two_way_and_unknown_is_unsafe():
    assert assess(0.014).status == SAFE and assess(0.015).status == UNSAFE
    assert not assess(0.014).calibrated and assess(0.014).interval_m is None
    nan = assess(math.nan, 0.015, 0.001, 0.9)
    assert nan.status == UNSAFE and nan.interval_m is None
    with pytest.raises(UserError, match="half-width"):
        assess(0.01, 0.015, -0.001)


def test_planner_blocks_uncertain_unless_told_to_use_the_point_estimate():
    uncertain_but_nominally_safe = assess(0.013, 0.015, 0.004, 0.9)
    uncertain_and_nominally_unsafe = assess(0.016, 0.015, 0.004, 0.9)
    assert blocks(uncertain_but_nominally_safe) and blocks(uncertain_and_nominally_unsafe)
    assert not blocks(uncertain_but_nominally_safe, uncertain_is_obstacle=False)
    assert blocks(uncertain_and_nominally_unsafe, uncertain_is_obstacle=False)
    assert blocks(assess(0.02, 0.015, 0.001, 0.9), uncertain_is_obstacle=False)
    assert not blocks(assess(0.005, 0.015, 0.001, 0.9))


def _calibration(quantile=0.5, score="relative", floor_m=0.01, groups=None, group_by=None,
                 samples=("v0", "v1")) -> Calibration:
    return Calibration(alpha=ALPHA, score=score, scale_floor_m=floor_m, quantile=quantile,
                       n=len(samples), split="val", samples=tuple(samples), group_by=group_by,
                       groups=groups or {})


def test_calibration_round_trips_and_refuses_malformed_headers():
    calibration = _calibration(groups={"plywood": (0.8, 12)}, group_by="material")
    assert Calibration.from_dict(calibration.to_dict()) == calibration
    unbounded = _calibration(quantile=math.inf)
    assert unbounded.to_dict()["quantile"] is None  # strict JSON: +inf travels as null
    assert Calibration.from_dict(unbounded.to_dict()).quantile == math.inf
    for broken in ({**calibration.to_dict(), "alpha": 1.5},
                   {**calibration.to_dict(), "score": "vibes"},
                   {**calibration.to_dict(), "quantile": -1.0},
                   {k: v for k, v in calibration.to_dict().items() if k != "samples"}):
        with pytest.raises(UserError, match="calibration is malformed"):
            Calibration.from_dict(broken)


def test_group_margin_with_pooled_fallback():
    values = np.r_[np.full(10, 0.1), np.full(10, 1.0), [0.5, 0.5]]
    groups = ["aluminium"] * 10 + ["plywood"] * 10 + ["steel"] * 2
    calibration = calibrate_scores(values, ALPHA, "absolute", 0.0, "val",
                                   [f"s{i}" for i in range(22)], groups, "material")
    assert calibration.groups == {"aluminium": (0.1, 10), "plywood": (1.0, 10)}  # steel: n=2
    assert calibration.half_width_m(0.0, {"material": "aluminium"}) == 0.1
    assert calibration.half_width_m(0.0, {"material": "plywood"}) == 1.0
    assert calibration.half_width_m(0.0, {"material": "steel"}) == calibration.quantile == 1.0


def test_coverage_summary_counts_verdicts_and_unsafe_called_safe():
    calibration = _calibration(quantile=0.002, score="absolute", samples=("v0",))
    rows = [  # predicted, FEM (m); clearance 15 mm, half-width 2 mm
        {"sample": "t0", "predicted_max_m": 0.010, "fem_max_m": 0.011},  # safe, covered
        {"sample": "t1", "predicted_max_m": 0.014, "fem_max_m": 0.016},  # uncertain, covered
        {"sample": "t2", "predicted_max_m": 0.010, "fem_max_m": 0.020},  # safe, FEM unsafe!
        {"sample": "t3", "predicted_max_m": 0.030, "fem_max_m": 0.031},  # unsafe, covered
    ]
    summary = coverage_summary(calibration, rows, 0.015)
    assert summary["coverage"] == 0.75 and summary["n"] == 4
    assert summary["verdicts"] == {"safe": 2, "unsafe": 1, "uncertain": 1}
    assert summary["fem_unsafe"] == 3 and summary["fem_unsafe_called_safe"] == 1
    assert summary["width_at_clearance_cm"] == pytest.approx(0.4)


def test_coverage_refuses_samples_the_margin_was_measured_on():
    calibration = _calibration(samples=("s1", "s2"))
    check_disjoint(calibration, ["s3", "s4"], "gan")
    with pytest.raises(DataError, match="among its calibration samples"):
        check_disjoint(calibration, ["s2", "s3"], "gan")
    tables = coverage_tables({"gan": None}, {"gan": []}, 0.015)
    assert tables["gan"] == {"calibrated": False,
                             "note": "the checkpoint holds no calibration: no interval claimed"}


# -- a real checkpoint on a tiny dataset -----------------------------------------------------
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(dataset, uncalibrated checkpoint path): 16 train, 12 val, 10 test samples."""
    from defonet.data.dataset import open_dataset
    from factories import make_dataset, untrained_checkpoint

    folder = tmp_path_factory.mktemp("calibration")
    dataset = open_dataset(make_dataset(folder / "data", n_train=16, n_val=12, n_test=10))
    return dataset, untrained_checkpoint(folder / "generator.pt", dataset)


def test_calibration_comes_from_the_validation_split_only(tiny, tmp_path):
    from defonet.models.calibration import calibrate_on_split, readouts_m
    from defonet.models.checkpoint import load_generator, save_calibrated

    dataset, path = tiny
    loaded = load_generator(path)
    assert loaded.calibration is None
    calibration = calibrate_on_split(loaded, dataset, "val", 0.2, "relative", 1.0,
                                     forbidden_splits=("train", "test"))
    names = {s["name"]: s["split"] for s in dataset.samples_meta}
    assert {names[s] for s in calibration.samples} == {"val"} and calibration.n == 12
    for split in ("test", "train"):
        with pytest.raises(UserError, match="use the validation split"):
            calibrate_on_split(loaded, dataset, split, 0.2, "relative", 1.0,
                               forbidden_splits=("train", "test"))
    # the stored quantile is the conformal rank of the validation readout errors
    predicted, fem = readouts_m(loaded, dataset, dataset.indices("val"))
    floor_m = dataset.grid.pitch_m
    expected = np.sort(np.abs(predicted - fem) / (np.maximum(predicted, 0) + floor_m))[
        math.ceil(13 * 0.8) - 1]
    assert calibration.quantile == pytest.approx(expected)
    # written beside the weights; the weights and predictions are untouched
    out = save_calibrated(path, tmp_path / "calibrated.pt", calibration)
    again = load_generator(out)
    assert again.calibration == calibration
    grids = np.stack([dataset.arrays(i)["input"] for i in dataset.indices("test")[:2]])
    raw = dataset.condition_matrix(dataset.indices("test")[:2])
    assert np.array_equal(again.predict(grids, raw), loaded.predict(grids, raw))


def test_cli_calibrate_writes_a_new_checkpoint_and_refuses_mistakes(tiny, tmp_path, capsys):
    from defonet.models.checkpoint import load_generator
    from factories import make_dataset
    from predictor_support import run_cli

    dataset, path = tiny
    out = tmp_path / "calibrated.pt"
    base = ["calibrate", "--checkpoint", path, "--dataset", dataset.root, "--alpha", "0.2",
            "--score", "relative", "--scale-floor-voxels", "1"]
    code, stdout, _ = run_cli([*base, "--split", "val", "--out", out], capsys)
    assert code == 0 and "80% split-conformal margin" in stdout and "12 'val' samples" in stdout
    assert load_generator(out).calibration.n == 12
    before = out.read_bytes()
    for extra, message in [
        (["--split", "val", "--out", out], "exists"),
        (["--split", "test", "--out", tmp_path / "t.pt"], "use the validation split"),
        (["--split", "val", "--out", tmp_path / "n.pt", "--alpha", "1.5"], "--alpha"),
    ]:
        code, _, stderr = run_cli([*base, *extra], capsys)
        assert code == 2 and message in stderr and len(stderr.strip().splitlines()) == 1
    other = make_dataset(tmp_path / "other", n_train=4, n_val=2, seed=5)
    code, _, stderr = run_cli(["calibrate", "--checkpoint", path, "--dataset", other,
                               "--alpha", "0.2", "--score", "absolute", "--split", "val",
                               "--out", tmp_path / "o.pt"], capsys)
    assert code == 2 and "calibrate on its own dataset" in stderr
    assert out.read_bytes() == before and not (tmp_path / "t.pt").exists()


def test_predictor_gives_the_interval_or_says_it_has_none(tiny, tmp_path):
    from defonet.models.calibration import calibrate_on_split
    from defonet.models.checkpoint import load_generator, save_calibrated
    from defonet.predictor import NO_CALIBRATION_NOTE, Predictor

    dataset, path = tiny
    plain = Predictor.from_checkpoint(path, precision="fp32")
    condition = {"material": "plywood", "force_n": 80.0, "load_position_m": 0.1}
    verdict = plain.verdict(0.01, 0.015, condition)
    assert not verdict.calibrated and verdict.interval_m is None
    assert verdict.reason.endswith(NO_CALIBRATION_NOTE)
    calibration = calibrate_on_split(load_generator(path), dataset, "val", 0.2, "absolute", 1.0)
    calibrated = Predictor.from_checkpoint(
        save_calibrated(path, tmp_path / "c.pt", calibration), precision="fp32")
    verdict = calibrated.verdict(0.01, 0.015, condition)
    assert verdict.calibrated and verdict.confidence == pytest.approx(0.8)
    assert verdict.interval_m == pytest.approx((max(0.01 - calibration.quantile, 0),
                                                0.01 + calibration.quantile))
    estimate = calibrated.estimate(0.01, condition)
    assert estimate.half_width_m == calibration.quantile
