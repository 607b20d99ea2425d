"""Margins from several seeds (`defonet.evaluation.ensemble`, `defonet compare-margins`): the
deep-ensemble spread is split conformal like the single-model margin, so it keeps the coverage
promise on new draws; where the seeds' disagreement tracks the error it is tighter than a
margin that cannot see it; and the comparison never runs on mismatched or uncalibrated
members."""

from __future__ import annotations

import json

import numpy as np
import pytest

from defonet.errors import UserError
from defonet.evaluation.ensemble import compare_margins, ensemble_margins, spread_m
from defonet.models.calibration import calibrate_scores

ALPHA = 0.1


def draws(rng, n: int, members: int = 3):
    """FEM sags and K member readouts whose error scale varies per sample (0.3 mm for most,
    6 mm for 30 %, unrelated to the sag) and shows in the members' disagreement, as a deep
    ensemble's does where the data say little."""
    fem_m = rng.uniform(0.0, 0.03, n)
    scale_m = np.where(rng.random(n) < 0.3, 0.006, 0.0003)
    readouts = fem_m + scale_m * rng.standard_normal((members, n))
    return readouts, fem_m


def calibration_like(score: str, floor_m: float = 0.0002):
    """A members' calibration: only its level, score, floor and split matter here."""
    return calibrate_scores([0.0] * 20, ALPHA, score, floor_m, "val",
                            [f"v{i}" for i in range(20)])


@pytest.mark.parametrize("score", ["absolute", "relative"])
def test_the_ensemble_margins_cover_new_draws_and_the_spread_is_tighter(score):
    # 3 sigma of the coverage over both draws: 400 calibration and 2000 test samples
    tolerance = 3 * np.sqrt(ALPHA * (1 - ALPHA) * (1 / 400 + 1 / 2000))
    for seed in range(4):
        rng = np.random.default_rng(seed)
        cal, cal_fem = draws(rng, 400)
        test, test_fem = draws(rng, 2000)
        mean, spread = ensemble_margins(calibration_like(score), cal, cal_fem, test, test_fem)
        assert (mean.name, spread.name) == ("ensemble mean", "ensemble spread")
        for margin in (mean, spread):
            assert margin.hits.mean() >= 1 - ALPHA - tolerance
        # the spread sees each sample's error scale; the mean's margin only the sag
        assert np.mean(spread.half_width_m) < 0.7 * np.mean(mean.half_width_m)


def test_the_spread_margin_is_the_conformal_rank_of_the_spread_scores():
    rng = np.random.default_rng(7)
    cal, cal_fem = draws(rng, 19, members=3)
    test, test_fem = draws(rng, 5, members=3)
    floor_m = 0.001
    _, spread = ensemble_margins(calibration_like("relative", floor_m), cal, cal_fem,
                                 test, test_fem)
    ranked = np.sort(np.abs(cal.mean(axis=0) - cal_fem) / (np.std(cal, axis=0, ddof=1) + floor_m))
    assert spread.quantile == pytest.approx(ranked[18 - 1])  # ceil(20 * 0.9) = 18
    assert np.allclose(spread.half_width_m, spread.quantile * (spread_m(test) + floor_m))


def test_too_few_calibration_samples_give_unbounded_margins_not_invented_ones():
    rng = np.random.default_rng(0)
    cal, cal_fem = draws(rng, 5)  # 90 % needs at least 9
    test, test_fem = draws(rng, 10)
    for margin in ensemble_margins(calibration_like("relative"), cal, cal_fem, test, test_fem):
        summary = margin.summary()
        assert summary["quantile"] is None and summary["mean_width_cm"] is None
        assert summary["unbounded"] == 10 and summary["coverage"] == 1.0


# -- real checkpoints on a tiny dataset ------------------------------------------------------
@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """(dataset, three calibrated checkpoints of different seeds, one uncalibrated)."""
    from defonet.data.dataset import open_dataset
    from defonet.models.calibration import calibrate_on_split
    from defonet.models.checkpoint import load_generator, save_calibrated
    from factories import make_dataset, untrained_checkpoint

    folder = tmp_path_factory.mktemp("ensemble")
    dataset = open_dataset(make_dataset(folder / "data", n_train=8, n_val=12, n_test=10))
    paths = []
    for seed in range(3):
        raw = untrained_checkpoint(folder / f"raw{seed}.pt", dataset, seed)
        calibration = calibrate_on_split(load_generator(raw), dataset, "val", 0.2, "relative",
                                         1.0, forbidden_splits=("train", "test"))
        paths.append(save_calibrated(raw, folder / f"seed{seed}.pt", calibration))
    return dataset, paths, folder / "raw0.pt"


def test_compare_margins_scores_each_seed_with_its_own_margin_and_the_ensemble(seeds):
    from defonet.models.calibration import covered, readouts_m
    from defonet.models.checkpoint import load_generator

    dataset, paths, _ = seeds
    members = [load_generator(p) for p in paths]
    result = compare_margins(members, dataset)
    assert (result["members"], result["calibration_n"], result["test_n"]) == (3, 12, 10)
    assert result["nominal"] == pytest.approx(0.8)
    single, mean, spread = result["rows"]
    assert [r["method"] for r in result["rows"]] == ["single model", "ensemble mean",
                                                     "ensemble spread"]
    test = dataset.indices("test")
    own = []
    for loaded in members:
        predicted, fem = readouts_m(loaded, dataset, test)
        own.append(covered(loaded.calibration, predicted, fem,
                           [dataset.samples_meta[i]["condition"] for i in test]).mean())
    assert [m["coverage"] for m in single["members"]] == pytest.approx(own)
    assert single["coverage"] == pytest.approx(np.mean(own))
    bounded = [r for r in result["rows"] if r["mean_width_cm"] is not None]
    assert result["tightest"] == min(bounded, key=lambda r: r["mean_width_cm"])["method"]


def test_compare_margins_refuses_members_it_cannot_compare(seeds):
    from defonet.models.calibration import calibrate_on_split
    from defonet.models.checkpoint import load_generator

    dataset, paths, uncalibrated = seeds
    members = [load_generator(p) for p in paths]
    with pytest.raises(UserError, match="at least 2 checkpoints"):
        compare_margins(members[:1], dataset)
    with pytest.raises(UserError, match="needs a calibration"):
        compare_margins([members[0], load_generator(uncalibrated)], dataset)
    other = load_generator(paths[1])
    other.calibration = calibrate_on_split(other, dataset, "val", 0.5, "relative", 1.0)
    with pytest.raises(UserError, match="calibrated differently"):
        compare_margins([members[0], other], dataset)


def test_cli_compare_margins_writes_both_reports_once(seeds, tmp_path, capsys):
    from predictor_support import run_cli

    dataset, paths, _ = seeds
    out = tmp_path / "margins.md"
    args = ["compare-margins", *[a for p in paths for a in ("--checkpoint", p)],
            "--dataset", dataset.root, "--out", out]
    code, stdout, _ = run_cli(args, capsys)
    assert code == 0 and "| ensemble spread |" in stdout
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["members"] == 3 and len(report["checkpoints"]) == 3
    assert "3 seeds, 80 % split-conformal" in out.read_text()
    before = out.read_bytes()
    for extra, message in [([], "exists"), (["--out", tmp_path / "m.txt"], "name it *.md")]:
        code, _, stderr = run_cli(args[:-2] + (extra or args[-2:]), capsys)
        assert code == 2 and message in stderr and len(stderr.strip().splitlines()) == 1
    code, _, stderr = run_cli(["compare-margins", "--checkpoint", paths[0], "--dataset",
                               dataset.root, "--out", tmp_path / "one.md"], capsys)
    assert code == 2 and "at least 2 checkpoints" in stderr
    assert out.read_bytes() == before and not (tmp_path / "one.md").exists()
