"""The analysis notebooks run end to end (nbclient, a kernel of this venv) on small fixtures
passed through environment variables, and say what the fixtures hold."""

from __future__ import annotations

from pathlib import Path

import nbformat
import numpy as np
from nbclient import NotebookClient

from defonet.data.dataset import ConditionField, Sample, write_dataset
from defonet.geometry.grid import GridSpec
from defonet.sweeps import run_sweep, sweep_from_overrides
from sweep_support import FAKE_TRAIN_FN, fresh_tracking_uri, write_fake_conf

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def execute(name: str, cwd: Path) -> str:
    """Run a notebook; return the text of all its outputs."""
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    assert all(not c.get("outputs") for c in notebook.cells if c.cell_type == "code"), \
        f"{name} is committed with outputs"
    NotebookClient(notebook, timeout=120, kernel_name="python3",
                   resources={"metadata": {"path": str(cwd)}}).execute()
    texts = []
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            assert output.output_type != "error", output.get("evalue")
            texts.append(output.get("text", "") or str(output.get("data", {}).get("text/plain", "")))
    return "\n".join(texts)


def test_compare_runs_reads_the_study_from_mlflow(tmp_path, monkeypatch):
    tracking_uri = fresh_tracking_uri(tmp_path)
    conf = write_fake_conf(tmp_path, tracking_uri)
    spec, _ = sweep_from_overrides([
        "sweep=condition_layer_ablation", f"sweep.storage=sqlite:///{tmp_path / 'optuna.db'}",
        f"sweep.train_conf_dir={conf}", f"sweep.train_fn={FAKE_TRAIN_FN}",
        f"sweep.output_dir={tmp_path / 'out'}", "sweep.experiment=null",
        "sweep.train_overrides=['trainer.max_epochs=2']", "sweep.params.seed.choices=[0,1]",
        "sweep.evaluate_fn=sweep_support:fake_test_metrics",
        f"sweep.report.dir={tmp_path / 'reports'}",
    ])
    result = run_sweep(spec)
    monkeypatch.setenv("DEFONET_MLFLOW_URI", tracking_uri)
    monkeypatch.setenv("DEFONET_ABLATION_JSON", str(tmp_path / "reports" / "ablation_condition_layer.json"))
    monkeypatch.delenv("DEFONET_STUDY", raising=False)
    text = execute("compare_runs.ipynb", tmp_path)
    assert f"study {spec.study_name}: parent run {result.parent_run_id} (FINISHED), 6 trials" in text
    # the ablation's grid has ties across layers only by seed: the best is layer 1, seed 0
    assert f"best trial: {result.best_trial_number} " in text
    assert result.best_params == {"condition_layer": 1, "seed": 0}
    assert "2 numeric hyper-parameters plotted" in text  # condition_layer and seed
    assert "6 metric curves" in text
    assert "ablation winner: condition_layer = 1" in text


GRID = GridSpec(16, (0.0, -0.08, -0.08), 0.01)
FIELDS = [ConditionField("force_n", unit="N"),
          ConditionField("material", "categorical", categories=("plywood", "aluminium"))]


def tiny_dataset(root: Path, deflections_m) -> Path:
    """Flat plates sagging by known amounts (the notebook only reads, so simple grids do)."""
    samples = []
    for i, sag in enumerate(deflections_m):
        body = np.zeros(GRID.shape, np.float32)
        body[2:14, 4:12, 8] = 1.0
        sagged = np.roll(body, -int(round(sag / GRID.pitch_m)), axis=2)
        samples.append(Sample(
            name=f"plank-{i}", split=SPLITS[i % 4],
            input_occupancy=body > 0, target_fraction=sagged, target_binary=sagged > 0,
            undeformed_fraction=body, undeformed_binary=body > 0,
            condition={"force_n": 60.0 + 10 * i, "material": ("plywood", "aluminium")[i % 2]},
            meta={"scene": "bridge", "length_m": 0.12, "max_deflection_m": sag,
                  "max_deflection_x_m": 0.06},
        ))
    return write_dataset(root / "tiny", samples, GRID, FIELDS)


SPLITS = ("train", "train", "val", "test")


def test_explore_dataset_shows_samples_conditions_and_deflections(tmp_path, monkeypatch):
    deflections = [0.0, 0.01, 0.02, 0.005, 0.03, 0.015]
    sample = 1
    monkeypatch.setenv("DEFONET_DATASET", str(tiny_dataset(tmp_path, deflections)))
    monkeypatch.setenv("DEFONET_SAMPLE", str(sample))
    text = execute("explore_dataset.ipynb", tmp_path)
    splits = {name: sum(SPLITS[i % 4] == name for i in range(6)) for name in sorted(set(SPLITS))}
    assert f"tiny: 6 samples, splits {splits}" in text
    assert "grid 16^3, pitch 1.00 cm" in text
    assert "max deflection spans 0.00–3.00 voxels" in text
    assert f"sample {sample} (plank-{sample}): occupied voxels " \
           "{'input': 96, 'target': 96, 'undeformed': 96}" in text
