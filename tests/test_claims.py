"""The claims table: each paper claim read from its sweep report's bootstrap comparisons, with
the verdict following the intervals, and the README's block rendered from the digest."""

from __future__ import annotations

import json

import pytest

from defonet.errors import DataError
from defonet.sweeps import claims


def comparison(a: str, b: str, difference: float, low: float, high: float) -> dict:
    return {"a": a, "b": b, "difference": difference, "low": low, "high": high,
            "significant": low > 0 or high < 0}


def condition_report(*comparisons: dict, winner: str = "1") -> dict:
    return {"winner": winner, "comparisons": list(comparisons),
            "setup": {"seeds": [0, 1, 2]}}


LAYER = next(c for c in claims.PAPER_CLAIMS if c.report == "ablation_condition_layer")


def test_a_claim_is_supported_only_when_the_papers_choice_is_significantly_better_than_all():
    report = condition_report(comparison("1", "0", -0.05, -0.08, -0.02),
                              comparison("1", "2", -0.03, -0.05, -0.01))
    found = claims.finding(LAYER, report)
    assert found["verdict"] == claims.SUPPORTED and found["seeds"] == 3
    assert [a["other"] for a in found["against"]] == ["0", "2"]


def test_one_overlapping_interval_makes_it_no_significant_difference():
    report = condition_report(comparison("1", "0", -0.05, -0.08, -0.02),
                              comparison("1", "2", -0.01, -0.04, +0.02))
    assert claims.finding(LAYER, report)["verdict"] == claims.UNDECIDED


def test_the_difference_is_turned_to_read_papers_choice_minus_other():
    # the report put layer 2 first (its winner): layer 1 is worse by 0.04, significantly
    report = condition_report(comparison("2", "1", -0.04, -0.06, -0.02),
                              comparison("0", "1", +0.01, -0.01, +0.03), winner="2")
    found = claims.finding(LAYER, report)
    against = {a["other"]: a for a in found["against"]}
    assert against["2"]["difference"] == pytest.approx(0.04)
    assert (against["2"]["low"], against["2"]["high"]) == pytest.approx((0.02, 0.06))
    assert against["0"]["difference"] == pytest.approx(-0.01)
    assert found["verdict"] == claims.CONTRADICTED
    # pairs without the paper's group say nothing about the claim
    report["comparisons"].append(comparison("0", "2", 0.05, 0.03, 0.07))
    assert len(claims.finding(LAYER, report)["against"]) == 2


def test_the_readme_block_is_rendered_from_the_reports_present(tmp_path):
    reports = tmp_path / "reports"
    reports.mkdir()
    (reports / "ablation_condition_layer.json").write_text(json.dumps(condition_report(
        comparison("1", "0", -0.05, -0.08, -0.02))))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{claims.START_MARKER}\nstale\n{claims.END_MARKER}\nafter\n")
    digest = claims.write_claims(reports, reports / "claims.json", readme)
    assert [c["report"] for c in digest["claims"]] == ["ablation_condition_layer"]
    text = readme.read_text()
    assert "stale" not in text and text.endswith(f"{claims.END_MARKER}\nafter\n")
    assert "| the critic takes the condition best at its second layer |" in text
    assert "vs 0: -0.050 [-0.080, -0.020] | supported |" in text
    assert json.loads((reports / "claims.json").read_text()) == digest


def test_a_readme_without_the_block_is_refused_and_nothing_is_written(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# x\n")
    with pytest.raises(DataError, match="has no claims block"):
        claims.write_claims(tmp_path, tmp_path / "claims.json", readme)
    assert not (tmp_path / "claims.json").exists() and readme.read_text() == "# x\n"


def test_a_seed_set_names_the_better_method_per_measure_or_none():
    seeds = next(c for c in claims.PAPER_CLAIMS if c.report == "seeds_bridge")
    report = {
        "winner": "icgan",
        "groups": {"icgan": {"metrics": {"test/surface_ratio": {"mean": 1.05}}},
                   "autoencoder": {"metrics": {"test/surface_ratio": {"mean": 0.8}}}},
        "comparisons": [comparison("icgan", "autoencoder", -0.02, -0.03, -0.01)],
        "seed_level_comparisons": [
            {"metric": "test/iou", "a": "icgan", "b": "autoencoder", "difference": -0.04,
             "significant": True},
            {"metric": "test/chamfer_vox", "a": "icgan", "b": "autoencoder",
             "difference": -0.1, "significant": False},
            {"metric": "test/surface_ratio", "a": "icgan", "b": "autoencoder",
             "difference": 0.25, "significant": True},
        ]}
    found = claims.finding(seeds, report)
    assert found["verdict"] == claims.SUPPORTED
    assert found["measures"] == {"test/deflection_error_vox": "icgan",
                                 "test/iou": "autoencoder",  # higher IoU wins
                                 "test/chamfer_vox": None,
                                 "test/surface_ratio": "icgan"}  # 1.05 is nearer 1 than 0.8
    text = claims.claims_markdown({"claims": [found]})
    # columns in the order error, IoU, surface ratio, Chamfer (measures no row has are left out)
    assert "| report | max-deflection error | IoU | surface ratio | Chamfer |" in text
    assert "| seeds_bridge | icgan | autoencoder | icgan | n.s. |" in text


def test_a_claim_against_named_groups_ignores_the_others():
    beta = next(c for c in claims.PAPER_CLAIMS if c.report == "ablation_beta")
    report = {"winner": "0.9", "comparisons": [
        comparison("0.9", "0.95", -0.05, -0.08, -0.02),   # not the claim: 0.9 is also adversarial
        comparison("0.9", "1.0", -0.06, -0.09, -0.03),
        comparison("0.95", "1.0", -0.01, -0.03, -0.005)]}
    found = claims.finding(beta, report)
    assert [a["other"] for a in found["against"]] == ["1.0"]
    assert found["verdict"] == claims.SUPPORTED
