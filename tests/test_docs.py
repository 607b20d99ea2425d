"""The README and docs/*.md: short, history-free, every relative link resolving, and the
generated parts (the README's results table, docs/benchmarks.md) equal to what their committed
inputs render."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from defonet.errors import DataError
from defonet.evaluation import markdown, report, results, scenarios
from evaluation_support import scored_row

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
PAGES = [README, *sorted((REPO / "docs").glob("*.md"))]

#: Development history has no place in the product's prose (the same words the hook greps).
HISTORY = re.compile(r"\bsession|\bissue [0-9]+|\b(first|second|third|fourth|a|one|this|that"
                     r"|both|two|three) draws?\b|\bprevious code\b", re.IGNORECASE)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {_slug(line.lstrip("#")) for line in page.read_text(encoding="utf-8").splitlines()
            if line.startswith("#")}


def test_readme_is_short_and_starts_with_the_two_commands():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 250
    head = "\n".join(lines[:30])
    assert "make repro" in head and "make test" in head


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_development_history(page):
    for number, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
        assert not HISTORY.search(line), f"{page.name}:{number}: {line.strip()}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        assert linked.exists(), f"{page.name}: link to {target}: no {linked}"
        if anchor and linked.suffix == ".md":
            assert anchor in _anchors(linked), f"{page.name}: link to {target}: no such heading"


def test_link_checker_sees_a_broken_link_and_anchor(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# Top\n\n[ok](#top) [gone](missing.md) [bad](#nowhere)\n")
    targets = LINK.findall(page.read_text())
    assert targets == ["#top", "missing.md", "#nowhere"]
    assert "top" in _anchors(page) and "nowhere" not in _anchors(page)
    assert not (tmp_path / "missing.md").exists()
    assert HISTORY.search("in the third draw") and HISTORY.search("see Issue 35")
    assert not HISTORY.search("draws the deflection profiles")


def test_readme_claims_block_is_what_the_committed_claims_digest_renders():
    from defonet.sweeps import claims

    digest = json.loads((REPO / "reports" / "claims.json").read_text(encoding="utf-8"))
    text = README.read_text(encoding="utf-8")
    block = text.split(claims.START_MARKER, 1)[1].split(claims.END_MARKER, 1)[0]
    assert block == "\n" + claims.claims_markdown(digest)
    # and the digest is what the committed sweep reports say
    assert digest == claims.claims_digest(REPO / "reports")


def test_readme_results_block_is_what_the_committed_digest_renders():
    digest = results.read_results(REPO / "reports" / "results.json")
    text = README.read_text(encoding="utf-8")
    block = text.split(results.START_MARKER, 1)[1].split(results.END_MARKER, 1)[0]
    assert block == "\n" + results.results_markdown(digest)
    assert digest["cpu"] and digest["cpu"] in block  # the CPU is named


def test_benchmarks_page_is_what_the_committed_json_renders():
    spec = importlib.util.spec_from_file_location("docs_page", REPO / "benchmarks/docs_page.py")
    page = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(page)
    bench = json.loads((REPO / "reports/benchmark.json").read_text())
    train = json.loads((REPO / "reports/bench_train.json").read_text())
    text = page.render(bench, json.loads((REPO / "reports/bench_scale.json").read_text()), train)
    assert (REPO / "docs/benchmarks.md").read_text(encoding="utf-8") == text
    assert bench["machine"] in text and "## Prediction latency vs FEM" in text
    assert train["machine"] in text and "## Training step: old vs new" in text
    assert "### FEM (physics.fem.solve) for the same scenes" in text  # headings demoted


# ----------------------------------------------------------- the digest from a tiny metrics set

PITCH_M = 0.01
ENVIRONMENT = {"cpu": "Test CPU (2 cores; AVX2; native bf16: no)", "cpu_count": 2,
               "torch": "2.13.0+cpu", "cuda": None}


def _metrics(name: str, scenario: str, rows: list[dict]) -> dict:
    return markdown.json_safe({"experiment": name, "scenario": scenario, "n_samples": len(rows),
                               "profile": "cpu", "environment": ENVIRONMENT,
                               "scenario_tables": scenarios.scenario_tables(scenario, rows)})


def _tiny_experiments() -> dict[str, dict]:
    bridge, foam, generalisation = [], [], []
    for material in ("plywood", "aluminium"):
        for payload in (0.0, 5.0):
            for position in (0.1, 0.2, 0.3):
                fem_m = 0.004 * (1 + payload / 6.3) * (3 if material == "plywood" else 0.5)
                for method, factor in (("gan", 1.1), ("autoencoder", 0.8)):
                    bridge.append(scored_row(method, fem_m * factor, fem_m, PITCH_M,
                                             material=material, payload_kg=payload,
                                             load_position_m=position))
    for wheel, sink_m in (("castor", 0.008), ("side", 0.012)):
        for payload in (0.0, 5.0):
            fem_m = sink_m * (1 + payload / 10)  # side wheel with 5 kg: 1.8 cm, an obstacle
            for method, predicted_m in (("gan", fem_m), ("autoencoder", 0.0)):
                foam.append(scored_row(method, predicted_m, fem_m, PITCH_M, scene="foam",
                                       material="soft_pu", wheel=wheel, payload_kg=payload))
    for length_m in (0.9, 1.2):
        for method, error_m in (("gan", 0.002), ("autoencoder", 0.004)):
            generalisation.append(scored_row(method, 0.02 + error_m, 0.02, PITCH_M,
                                             length_m=length_m, payload_kg=0.0))
    return {"bridge": _metrics("bridge", "bridge", bridge),
            "foam": _metrics("foam", "foam", foam),
            "generalisation": _metrics("generalisation", "generalisation", generalisation)}


def _row(digest: dict, measure_start: str) -> dict:
    return next(r for r in digest["rows"] if r["measure"].startswith(measure_start))


def test_digest_sets_the_paper_beside_each_method_and_names_the_cpu():
    digest = results.results_digest(_tiny_experiments(), ENVIRONMENT, "cpu", "abc1234")
    wood = _row(digest, "Table I RMSE (cm) at 10 / 20 / 30 cm: wood, 5 kg payload")
    assert wood["paper"] == [2.2, 0.8, 9.0]  # the paper's Table I row
    fem_cm = 100 * 0.004 * (1 + 5 / 6.3) * 3
    assert wood["gan"] == pytest.approx([0.1 * fem_cm] * 3, abs=1e-6)  # 10 % high
    assert wood["autoencoder"] == pytest.approx([0.2 * fem_cm] * 3, abs=1e-6)  # 20 % low
    verdicts = _row(digest, "safety verdicts")
    assert verdicts["paper"] == "4/4"  # the paper's verdicts agree with this FEM
    routes = [r for r in digest["rows"] if r["measure"].startswith("route")]
    # With 5 kg the side wheel sinks past the clearance: the FEM and the exact GAN avoid the
    # foam, the autoencoder predicting no sink sends the robot over it.
    loaded = next(r for r in routes if "5 kg" in r["measure"])
    assert "(FEM: hard floor)" in loaded["measure"]
    assert (loaded["gan"], loaded["autoencoder"]) == ("hard_floor", "foam")
    # cells right, then draws right (one draw a cell here: the same count)
    assert _row(digest, "obstacle verdicts")["autoencoder"] == "3/4; 3/4 draws"
    unseen = {r["measure"][-5:]: r for r in digest["rows"] if "unseen" in r["measure"]}
    assert unseen["0.9 m"]["paper"] == 1 and unseen["1.2 m"]["paper"] == 2
    assert unseen["0.9 m"]["gan"] == pytest.approx(0.2) and unseen["1.2 m"][
        "autoencoder"] == pytest.approx(0.4)
    text = results.results_markdown(digest)
    assert ENVIRONMENT["cpu"] in text and "abc1234" in text
    assert "| paper | IcGAN | autoencoder alone |" in text
    assert "| 2.2 / 0.8 / 9 |" in text and "| hard floor | foam |" in text


def test_report_stage_writes_the_digest_and_the_readme_block(tmp_path):
    eval_root = tmp_path / "reports" / "eval"
    for name, data in _tiny_experiments().items():
        (eval_root / name).mkdir(parents=True)
        (eval_root / name / "metrics.json").write_text(json.dumps(data, allow_nan=False))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{results.START_MARKER}\nstale\n{results.END_MARKER}\n"
                      "after\n")
    digest_path = tmp_path / "reports" / "results.json"
    report.write_summary(eval_root, tmp_path / "reports" / "summary.md", "cpu",
                         results_path=digest_path, readme=readme)
    digest = results.read_results(digest_path)
    text = readme.read_text()
    assert "stale" not in text and text.startswith("# x\n\nbefore\n") and text.endswith(
        f"{results.END_MARKER}\nafter\n")
    assert results.results_markdown(digest) in text and ENVIRONMENT["cpu"] in text
    assert {r["scenario"] for r in digest["rows"]} == {
        "bridge (§IV-A)", "foam (§IV-B)", "generalisation (§IV-C)"}


def test_a_readme_without_markers_is_refused_in_one_line(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# no block here\n")
    with pytest.raises(DataError, match="has no results block"):
        results.write_results({"rows": []}, tmp_path / "results.json", readme)
    assert readme.read_text() == "# no block here\n"


def test_report_entry_script_refreshes_the_readme_block(tmp_path):
    import runpy

    eval_root = tmp_path / "eval"
    for name, data in _tiny_experiments().items():
        (eval_root / name).mkdir(parents=True)
        (eval_root / name / "metrics.json").write_text(json.dumps(data, allow_nan=False))
    readme = tmp_path / "README.md"
    readme.write_text(f"{results.START_MARKER}\n{results.END_MARKER}\n")
    entry = runpy.run_path(str(REPO / "src" / "report.py"), run_name="report_entry")
    assert entry["main"](["--eval-root", str(eval_root), "--out", str(tmp_path / "summary.md"),
                          "--results", str(tmp_path / "results.json"),
                          "--readme", str(readme)]) == 0
    assert results.results_markdown(results.read_results(tmp_path / "results.json")) in (
        readme.read_text())
