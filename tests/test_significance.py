"""Seed aggregation and the significance of "A beats B", on hand-made errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from defonet.evaluation.significance import (
    bootstrap_difference,
    comparison_line,
    mean_std,
    seed_level_line,
    welch_test,
)


def test_mean_std_is_the_sample_std_over_finite_values():
    assert mean_std([1.0, 2.0, 4.0]) == {"mean": pytest.approx(7 / 3),
                                         "std": pytest.approx(np.std([1, 2, 4], ddof=1)),
                                         "n": 3}
    assert mean_std([0.5]) == {"mean": 0.5, "std": 0.0, "n": 1}
    assert mean_std([1.0, math.nan, None, 3.0])["n"] == 2
    assert math.isnan(mean_std([])["mean"])


def test_a_clear_gap_is_significant_and_named():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.6, 40)  # per-sample difficulty, shared by both methods
    a = base + rng.normal(0, 0.02, (3, 40))
    b = base + 0.3 + rng.normal(0, 0.02, (3, 40))
    result = bootstrap_difference(a, b)
    assert result["difference"] == pytest.approx(-0.3, abs=0.02)
    assert result["low"] < result["difference"] < result["high"] < 0 and result["significant"]
    line = comparison_line("beta=1.0", "beta=0.95", result)
    assert "significant: beta=1.0 has the lower error" in line and "3 and 3 seeds × 40" in line


def test_a_gap_smaller_than_the_seed_spread_is_not_significant():
    """Seeds that scatter by ±0.2 voxel hide a 0.05 voxel gap in the means."""
    rng = np.random.default_rng(1)
    base = rng.uniform(0.2, 0.6, 40)
    a = base + np.c_[[-0.2, 0.0, 0.2]] + rng.normal(0, 0.02, (3, 40))
    b = base + 0.05 + np.c_[[0.2, -0.2, 0.0]] + rng.normal(0, 0.02, (3, 40))
    result = bootstrap_difference(a, b)
    assert result["difference"] == pytest.approx(-0.05, abs=0.01)
    assert result["low"] < 0 < result["high"] and not result["significant"]
    assert "not significant" in comparison_line("a", "b", result)


def test_pairing_over_samples_removes_the_samples_spread():
    """The same hard and easy samples for both methods: a constant 0.05 gap is significant
    although the samples' errors range over 1 voxel."""
    base = np.linspace(0.0, 1.0, 40)
    result = bootstrap_difference(np.tile(base, (3, 1)), np.tile(base + 0.05, (3, 1)))
    assert result["difference"] == pytest.approx(-0.05)
    assert result["high"] == pytest.approx(-0.05) and result["significant"]


def test_pairing_over_seeds_removes_the_seeds_spread():
    """Each seed's B is its A plus 0.03 (B fine-tuned from A): seeds scattering by ±0.2 hide
    the gap from independent resampling, not from resampling the pairs together."""
    rng = np.random.default_rng(2)
    a = rng.uniform(0.2, 0.6, 40) + np.c_[[-0.2, 0.0, 0.2, 0.1, -0.1]] + rng.normal(0, 0.01,
                                                                                 (5, 40))
    b = a + 0.03
    independent = bootstrap_difference(a, b)
    paired = bootstrap_difference(a, b, paired=True)
    assert independent["difference"] == paired["difference"] == pytest.approx(-0.03)
    assert not independent["significant"]
    assert paired["significant"] and paired["high"] == pytest.approx(-0.03)
    assert "over 5 paired seeds" in comparison_line("a", "b", paired)
    with pytest.raises(ValueError, match="one shape"):
        bootstrap_difference(a, b[:4], paired=True)


def test_errors_on_other_samples_are_refused():
    with pytest.raises(ValueError, match="same samples"):
        bootstrap_difference(np.zeros((3, 40)), np.zeros((3, 39)))


def test_welch_test_over_seed_values_matches_the_textbook_formula():
    """Three seeds a side, well apart (surface ratios 1.3-1.75 against 2.26-2.67): the t
    statistic with the Welch-Satterthwaite degrees of freedom, two-sided."""
    from scipy import stats

    a, b = [1.32, 1.52, 1.75], [2.30, 2.67, 2.26]
    va, vb = np.var(a, ddof=1) / 3, np.var(b, ddof=1) / 3
    t = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / 2 + vb ** 2 / 2)
    result = welch_test(a, b)
    assert result["difference"] == pytest.approx(np.mean(a) - np.mean(b))
    assert result["p"] == pytest.approx(2 * stats.t.sf(abs(t), df))
    assert result["p"] < 0.05 and result["significant"]
    line = seed_level_line("test/surface_ratio", "beta=0.95", "beta=1.0", result)
    assert "3 and 3 seeds" in line and "significant at 5 %" in line


def test_welch_test_keeps_overlap_and_too_few_seeds_from_counting():
    overlapping = welch_test([0.5, 0.7, 0.9], [0.6, 0.8, 1.0])
    assert overlapping["p"] > 0.05 and not overlapping["significant"]
    assert "not significant" in seed_level_line("m", "a", "b", overlapping)
    for a, b in (([0.5], [0.6, 0.8]), ([0.5, 0.5], [0.5, 0.5]), ([0.5, math.nan], [0.6, 0.7])):
        result = welch_test(a, b)
        assert result["p"] is None and not result["significant"]
        assert "not testable" in seed_level_line("m", "a", "b", result)


def test_the_paired_t_test_is_the_one_sample_test_of_the_differences():
    from scipy import stats

    from defonet.evaluation.significance import paired_t_test

    a = [0.90, 0.92, 0.88, 0.95, 0.91]
    b = [0.87, 0.90, 0.86, 0.91, 0.90]
    result = paired_t_test(a, b)
    differences = np.subtract(a, b)
    assert result["difference"] == pytest.approx(differences.mean())
    assert result["p"] == pytest.approx(stats.ttest_1samp(differences, 0.0).pvalue)
    assert result["significant"] and result["paired"]
    # Welch over the same values cannot see it: the seeds' own spread is larger than the gap
    assert not welch_test(a, b)["significant"]
    assert "over 5 paired seeds, paired t-test p =" in seed_level_line("test/iou", "a", "b", result)
    # a pair with a missing side is dropped, not shifted
    assert paired_t_test([0.9, None, 0.8], [0.8, 0.7, 0.6])["seeds_a"] == 2
