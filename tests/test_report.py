"""reports/summary.md: every table beside the paper's numbers, with profile and hardware."""

from __future__ import annotations

import json
import math
import runpy
from pathlib import Path

import pytest

from defonet.evaluation import markdown, report, scenarios, scoring
from evaluation_support import scored_row

ENVIRONMENT = {"platform": "Linux-test", "processor": "x86_64", "cpu_count": 2,
               "python": "3.11.0", "torch": "2.13.0+cpu", "cuda": None}
PITCH_M = 0.022


def row(method, predicted_m, fem_m, **fields):
    return scored_row(method, predicted_m, fem_m, PITCH_M, **fields)


def experiment_metrics(name, scenario, rows, errors_vox):
    methods = {m: {"iou_mean": 0.9, "chamfer_m_mean": 0.004, "deflection_error_vox_mean": e,
                   "deflection_error_m_mean": e * PITCH_M} for m, e in errors_vox.items()}
    data = {"experiment": name, "scenario": scenario, "split": "test", "n_samples": len(rows),
            "profile": "cpu", "readout_kind": "tsdf", "binary_rule": "IoU at 0.5 on the "
            "conservative rule", "chamfer_rule": "Chamfer: surface voxel centres",
            "grid": {"resolution": 64, "origin_m": [0, 0, 0], "pitch_m": PITCH_M},
            "methods": methods, "gan_vs_baselines": scoring.margins_over_baselines(methods),
            "scenario_tables": scenarios.scenario_tables(scenario, rows),
            "environment": ENVIRONMENT}
    return markdown.json_safe(data)


def bridge_rows():
    rows = []
    for material in ("plywood", "aluminium"):
        for payload in (0.0, 5.0):
            for position in (0.1, 0.2, 0.3):
                fem = 0.004 * (1 + payload / 6.3) * (3 if material == "plywood" else 0.5)
                rows.append(row("gan", fem * 1.1, fem, material=material, payload_kg=payload,
                                load_position_m=position))
                rows.append(row("no_deformation", 0.0, fem, material=material,
                                payload_kg=payload, load_position_m=position))
    return rows


def generalisation_rows():
    return [row("gan", 0.02 + 0.002 * i, 0.02, length_m=length, payload_kg=payload)
            for i, (length, payload) in enumerate([(0.9, 0.0), (0.9, 5.0), (1.2, 0.0), (1.2, 5.0)])]


@pytest.fixture
def eval_root(tmp_path):
    root = tmp_path / "reports" / "eval"
    for name, scenario, rows, errors in [
        ("bridge", "bridge", bridge_rows(), {"gan": 0.3, "no_deformation": 1.5}),
        ("generalisation", "generalisation", generalisation_rows(), {"gan": 0.2}),
    ]:
        folder = root / name
        folder.mkdir(parents=True)
        (folder / "metrics.json").write_text(json.dumps(
            experiment_metrics(name, scenario, rows, errors), allow_nan=False))
    return root


def line_with(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(start))


def test_summary_puts_our_tables_beside_the_paper_numbers(eval_root, tmp_path):
    out = report.write_summary(eval_root, tmp_path / "reports" / "summary.md")
    text = out.read_text()
    # Table I: per case the paper's RMSE per position (10/20/30 cm), then one row per method.
    lines = text.splitlines()
    for label, paper in [("| Wood - no payload", (0.1, 0.4, 1.5)),
                         ("| Aluminium - no payload", (1.2, 0.7, 1.3)),
                         ("| Wood - payload", (2.2, 0.8, 9.0)),
                         ("| Aluminium - payload", (0.8, 1.4, 2.7))]:
        cells = [c.strip() for c in line_with(text, label).split("|")[1:-1]]
        assert cells[0].endswith("(n=1/1/1)") and cells[1] == "paper"
        assert [float(c) for c in cells[2:]] == list(paper)
    start = lines.index(line_with(text, "| Wood - payload"))
    gan, still = ([c.strip() for c in lines[start + k].split("|")[1:-1]] for k in (1, 2))
    fem_cm = 100 * 0.004 * (1 + 5 / 6.3) * 3
    assert gan[1] == "gan" and still[1] == "no_deformation"
    # A method's cell: its RMSE, then how many draws its clearance verdict got right.
    rmse, agree = zip(*(c.split() for c in gan[2:] + still[2:]))
    assert [float(r) for r in rmse[:3]] == pytest.approx([0.1 * fem_cm] * 3, abs=0.006)  # 10 % off
    assert [float(r) for r in rmse[3:]] == pytest.approx([fem_cm] * 3, abs=0.006)  # no sag
    assert all(a in ("(0/1)", "(1/1)") for a in agree)
    # Generalisation: paper 1 voxel / 2.2 cm at 0.9 m and 2 voxels / 4.4 cm at 1.2 m.
    assert "| 1 / 2.2 |" in line_with(text, "| 0.90 m")
    assert "| 2 / 4.4 |" in line_with(text, "| 1.20 m")
    gan_09 = line_with(text, "| 0.90 m").split("|")[4].strip()
    assert gan_09 == f"{0.001 / PITCH_M:.2f} / {0.1:.2f}"  # errors 0 and 2 mm → mean 1 mm
    # Margins over the baselines, profile and hardware.
    margin = line_with(text, "| no_deformation | 1.50")
    assert "| 1.20 |" in margin and "5.00×" in margin
    assert "Profile: `cpu`" in text and "2 CPUs" in text and "torch 2.13.0+cpu" in text
    assert "Safety verdicts" in text and "conservative" in text
    # Acceptance targets: GAN 10 % high keeps every verdict right; 0.05/0.23 vox ≤ 0.5.
    assert line_with(text, "| bridge: safety verdicts").endswith("| 4/4 (of 4) | yes |")
    assert line_with(text, "| bridge: GAN beats").endswith("| yes |")
    assert line_with(text, "| generalisation: error ≤ 0.5 voxel at 1.20 m").endswith("| yes |")
    assert not list(out.parent.glob(".*tmp*"))


def test_experiment_summary_states_rules_and_verdicts(eval_root):
    data = json.loads((eval_root / "bridge" / "metrics.json").read_text())
    text = markdown.experiment_markdown(data)
    assert text.startswith("# Evaluation: bridge")
    assert "conservative" in text and "Table I" in text
    verdict = line_with(text, "| Wood - payload |")
    # FEM worst-case deflection (cm) against the 1.5 cm clearance decides the FEM column.
    fem_worst_cm = 100 * 0.004 * (1 + 5 / 6.3) * 3
    assert f"| {fem_worst_cm:.2f} | {'safe' if fem_worst_cm < 1.5 else 'UNSAFE'} |" in verdict


def test_summary_without_evaluations_says_what_to_run(tmp_path):
    out = report.write_summary(tmp_path / "none", tmp_path / "summary.md", profile="gpu")
    text = out.read_text()
    assert "No evaluated experiments" in text and "Profile: `gpu`" in text


def test_report_entry_script_writes_the_summary(eval_root, tmp_path):
    script = Path(__file__).resolve().parents[1] / "src" / "report.py"
    entry = runpy.run_path(str(script), run_name="report_entry")
    out = tmp_path / "summary.md"
    assert entry["main"](["--eval-root", str(eval_root), "--out", str(out)]) == 0
    assert "## bridge" in out.read_text() and "## generalisation" in out.read_text()


def test_json_safe_turns_nan_into_null():
    assert markdown.json_safe({"a": math.nan, "b": [1.0, math.inf]}) == {"a": None, "b": [1.0, None]}


def test_imported_data_summary_has_iou_but_no_paper_table():
    # the authors' COMSOL sweep: shapes only, no FEM deflection on our side
    rows = [row("gan", math.nan, math.nan, scene="physnet"),
            row("no_deformation", math.nan, math.nan, scene="physnet")]
    data = experiment_metrics("physnet", "physnet", rows,
                              {"gan": math.nan, "no_deformation": math.nan})
    text = markdown.experiment_markdown(data)
    assert "Table I" not in text and "No paper table: scenario `physnet`" in text
    assert "No deflection to compare" in text
    assert line_with(text, "| gan |").startswith("| gan | 0.900 |")
