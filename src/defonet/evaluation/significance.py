"""Is "A beats B" more than the luck of a seed? Aggregates over seeds and a bootstrap interval.

One training is one draw: the seed picks the initial weights and the batch order, and on this
project the IcGAN and the autoencoder have swapped places from one seed to the next. A method
comparison therefore reports the mean ± sample std over seeds, and the difference of mean
errors with a two-level bootstrap interval: resample the seeds of each method (independently,
with replacement), then the test samples (one draw shared by both methods — the same samples
are scored by both, so the comparison is paired over samples). The difference is called
significant when the interval excludes zero; with three seeds the interval is wide, which is
the point. Where the two methods' trainings come in pairs (the IcGAN of seed s fine-tuned from
the autoencoder of seed s), `paired=True` resamples the pairs: one draw of seeds for both.

Metrics that have no per-sample values in the report (IoU, the realism measures, coverage) are
compared at the seed level: one value per seed and method, Welch's t-test (unequal variances)
on the two sets. With 3 seeds a side it has little power, so "significant" there is strong
evidence and "not significant" is no evidence of equality.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

LEVEL = 0.95
N_BOOTSTRAP = 2000


def mean_std(values: Sequence[float]) -> dict:
    """{mean, std (sample std, n − 1; 0 for one value), n} over the finite values."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"mean": math.nan, "std": math.nan, "n": 0}
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
            "n": int(arr.size)}


def bootstrap_difference(errors_a, errors_b, n_bootstrap: int = N_BOOTSTRAP,
                         level: float = LEVEL, seed: int = 0, paired: bool = False) -> dict:
    """mean(A) − mean(B) of per-sample errors shaped (seeds, samples), the same samples in
    the same order for both, with its bootstrap interval over seeds × samples; `paired`:
    row k of A and row k of B are one pair, resampled together."""
    a = np.asarray(errors_a, dtype=float)
    b = np.asarray(errors_b, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or 0 in (*a.shape, *b.shape):
        raise ValueError(f"per-sample errors must be (seeds, samples) over the same samples, "
                         f"got {a.shape} and {b.shape}")
    if paired and a.shape != b.shape:
        raise ValueError(f"paired errors must have one shape, got {a.shape} and {b.shape}")
    rng = np.random.default_rng(seed)
    n_samples = a.shape[1]
    draws = np.empty(n_bootstrap)
    for k in range(n_bootstrap):
        samples = rng.integers(0, n_samples, n_samples)
        seeds_a = rng.integers(0, a.shape[0], a.shape[0])
        seeds_b = seeds_a if paired else rng.integers(0, b.shape[0], b.shape[0])
        draws[k] = (np.nanmean(a[np.ix_(seeds_a, samples)])
                    - np.nanmean(b[np.ix_(seeds_b, samples)]))
    tail = 100 * (1 - level) / 2
    low, high = np.nanpercentile(draws, [tail, 100 - tail])
    difference = float(np.nanmean(a) - np.nanmean(b))
    return {"difference": difference, "low": float(low), "high": float(high), "level": level,
            "seeds_a": int(a.shape[0]), "seeds_b": int(b.shape[0]), "samples": int(n_samples),
            "paired": bool(paired), "significant": bool(low > 0 or high < 0)}


def comparison_line(name_a: str, name_b: str, result: dict, unit: str = "voxel") -> str:
    """One "A vs B" sentence: the difference, its interval, and whether it is significant."""
    better = name_a if result["difference"] < 0 else name_b
    verdict = (f"significant: {better} has the lower error" if result["significant"]
               else "not significant: within the seeds' and samples' spread")
    return (f"{name_a} vs {name_b}: mean error difference {result['difference']:+.3f} {unit}, "
            f"{100 * result['level']:.0f}% bootstrap interval [{result['low']:+.3f}, "
            f"{result['high']:+.3f}] over "
            + (f"{result['seeds_a']} paired seeds" if result.get("paired") else
               f"{result['seeds_a']} and {result['seeds_b']} seeds")
            + f" × {result['samples']} test samples — {verdict}")


def welch_test(values_a: Sequence[float], values_b: Sequence[float],
               level: float = LEVEL) -> dict:
    """mean(A) − mean(B) of per-seed values with Welch's two-sided t-test; significant when
    p < 1 − level. Needs at least 2 finite values a side with some spread (else p is None)."""
    from scipy import stats

    a = np.asarray([v for v in values_a if v is not None and math.isfinite(v)], dtype=float)
    b = np.asarray([v for v in values_b if v is not None and math.isfinite(v)], dtype=float)
    difference = float(a.mean() - b.mean()) if a.size and b.size else math.nan
    p = None
    if a.size >= 2 and b.size >= 2 and (a.std() > 0 or b.std() > 0):
        p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return {"difference": difference, "p": p, "level": level, "seeds_a": int(a.size),
            "seeds_b": int(b.size), "significant": p is not None and p < 1 - level}


def paired_t_test(values_a: Sequence[float], values_b: Sequence[float],
                  level: float = LEVEL) -> dict:
    """`welch_test`'s result for paired per-seed values (value k of A and of B are one seed's
    pair): the two-sided t-test on the differences. Pairs with a missing value are dropped."""
    from scipy import stats

    pairs = [(a, b) for a, b in zip(values_a, values_b, strict=True)
             if a is not None and b is not None and math.isfinite(a) and math.isfinite(b)]
    differences = np.asarray([a - b for a, b in pairs], dtype=float)
    p = None
    if differences.size >= 2 and differences.std() > 0:
        p = float(stats.ttest_1samp(differences, 0.0).pvalue)
    return {"difference": float(differences.mean()) if differences.size else math.nan, "p": p,
            "level": level, "seeds_a": int(differences.size), "seeds_b": int(differences.size),
            "paired": True, "significant": p is not None and p < 1 - level}


def seed_level_line(metric: str, name_a: str, name_b: str, result: dict) -> str:
    """One "A vs B on <metric>" sentence over seeds."""
    if result["p"] is None:
        verdict = "not testable (fewer than 2 seeds a side, or no spread)"
    elif result["significant"]:
        verdict = f"significant at {100 * (1 - result['level']):.0f} %"
    else:
        verdict = "not significant"
    test = "paired t-test" if result.get("paired") else "Welch"
    p = "" if result["p"] is None else f", {test} p = {result['p']:.3g}"
    seeds = (f"{result['seeds_a']} paired seeds" if result.get("paired")
             else f"{result['seeds_a']} and {result['seeds_b']} seeds")
    return f"{metric}: {name_a} − {name_b} = {result['difference']:+.3g} over {seeds}{p} — {verdict}"
