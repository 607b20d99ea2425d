"""Evaluation runs on a tiny hand-built bridge dataset (16³) and a tiny generator checkpoint."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from defonet.data.dataset import ConditionField, Sample, open_dataset, write_dataset
from defonet.errors import DataError
from defonet.evaluation import baselines, mlflow_io, report, scoring
from defonet.evaluation.settings import EvaluationSpec
from defonet.geometry.grid import GridSpec
from factories import tiny_model_cfg

pytest.importorskip("defonet.geometry.readout")

RESOLUTION = 16
# Span [0, 0.6] m along x inside the grid; the undeformed top sits 1.3 mm off a voxel plane.
GRID = GridSpec(RESOLUTION, (-0.02, -0.32, -0.3213), 0.04)
# Thicker than two voxels, so the TSDF's top crossing is read from centres nearest the top face.
WIDTH_M, THICKNESS_M = 0.3, 0.09
FIELDS = [ConditionField("material", "categorical", categories=("plywood", "aluminium")),
          ConditionField("force_n", unit="N"), ConditionField("load_position_m", unit="m")]
MODULUS_PA = {"plywood": 5.0e5, "aluminium": 2.0e6}  # made-up soft boards: sag of 0.2-2 voxels
TRUNCATION = 3.0


def slab_grids(top_m: np.ndarray) -> dict[str, np.ndarray]:
    """Fraction, conservative binary and (vertical) TSDF of a plank with top height top_m[ix]."""
    x, y = GRID.centres_m(0), GRID.centres_m(1)
    footprint = ((x >= 0) & (x <= 0.6))[:, None] & (np.abs(y) <= WIDTH_M / 2)[None, :]
    z_low = GRID.origin_m[2] + np.arange(RESOLUTION) * GRID.pitch_m
    top = np.asarray(top_m)[:, None, None]
    overlap = np.clip(np.minimum(z_low + GRID.pitch_m, top) - np.maximum(z_low, top - THICKNESS_M),
                      0, None) / GRID.pitch_m
    fraction = np.where(footprint[:, :, None], overlap, 0.0).astype(np.float32)
    z = GRID.centres_m(2)[None, None, :]
    distance = np.maximum(z - top, top - THICKNESS_M - z) / GRID.pitch_m
    tsdf = np.where(footprint[:, :, None], np.clip(distance, -TRUNCATION, TRUNCATION), TRUNCATION)
    return {"fraction": fraction, "binary": fraction > 0, "tsdf": tsdf.astype(np.float32)}


def bridge_sample(number: int, material: str, payload_kg: float, position_m: float,
                  split: str) -> Sample:
    force_n = 9.81 * (6.3 + payload_kg)
    meta = {"scene": "bridge", "material": material, "force_n": force_n, "payload_kg": payload_kg,
            "load_position_m": position_m, "length_m": 0.6, "width_m": WIDTH_M,
            "thickness_m": THICKNESS_M, "youngs_modulus_pa": MODULUS_PA[material],
            "second_moment_m4": WIDTH_M * THICKNESS_M**3 / 12, "fem_seconds": 0.1}
    beam = baselines.euler_bernoulli_prediction(meta)
    # The "FEM" here is the beam itself, so the Euler-Bernoulli baseline must score ~0.
    meta.update(max_deflection_m=beam.max_deflection_m, max_deflection_x_m=beam.max_x_m)
    profile_x_m = np.linspace(0.0, 0.6, 121)
    meta.update(profile_x_m=profile_x_m.tolist(),
                profile_m=baselines.euler_bernoulli_profile_m(meta, profile_x_m).tolist())
    sag = baselines.euler_bernoulli_profile_m(meta, GRID.centres_m(0))
    still = slab_grids(np.zeros(RESOLUTION))
    bent = slab_grids(-sag)
    view = still["binary"].copy()
    view[:, RESOLUTION // 2:, :] = False  # one side seen by the camera
    return Sample(name=f"s{number:02d}", split=split, input_occupancy=view,
                  target_fraction=bent["fraction"], target_binary=bent["binary"],
                  undeformed_fraction=still["fraction"], undeformed_binary=still["binary"],
                  condition={"material": material, "force_n": force_n,
                             "load_position_m": position_m},
                  target_tsdf=bent["tsdf"], undeformed_tsdf=still["tsdf"], meta=meta)


@pytest.fixture(scope="module")
def bridge_dataset(tmp_path_factory):
    samples, number = [], 0
    for material in ("plywood", "aluminium"):
        for payload in (0.0, 5.0):
            for position in (0.1, 0.2, 0.3):
                split = "test" if position != 0.2 or payload == 0.0 else "train"
                samples.append(bridge_sample(number, material, payload, position, split))
                number += 1
    root = tmp_path_factory.mktemp("data") / "bridge"
    write_dataset(root, samples, GRID, FIELDS)
    return open_dataset(root)


def oracle(dataset, kind="tsdf"):
    """A 'model' that returns each test sample's own target: the best any model can do."""
    by_condition, binary_of = {}, {}
    for index in dataset.indices("test"):
        arrays = dataset.arrays(index)
        values = arrays["target_tsdf" if kind == "tsdf" else "target_fraction"]
        by_condition[tuple(np.round(arrays["condition"], 5))] = values
        binary_of[values.tobytes()] = arrays["target_binary"]

    def predict(inputs, raw):
        return np.stack([by_condition[tuple(np.round(r.astype(np.float32), 5))] for r in raw])

    return scoring.GridMethod("gan", predict, lambda v: binary_of[v.tobytes()], kind)


def test_a_perfect_model_scores_the_target_bound_and_beats_no_deformation(bridge_dataset):
    seen = []
    result = scoring.evaluate_dataset(bridge_dataset, [oracle(bridge_dataset)], batch_size=3,
                                     progress=lambda done, total: seen.append((done, total)))
    n_test = len(bridge_dataset.indices("test"))
    assert result.n_samples == n_test
    # Progress after every batch, ending at all samples scored.
    assert [done for done, _ in seen] == sorted({min(n_test, k) for k in range(3, n_test + 3, 3)})
    assert {total for _, total in seen} == {n_test}
    assert {len(rows) for rows in result.rows.values()} == {n_test}
    summaries = scoring.method_summaries(result)
    gan, still, beam, bound = (summaries[k] for k in (
        "gan", "no_deformation", "euler_bernoulli", "target_grid"))
    assert gan["iou_mean"] == 1.0 and gan["chamfer_m_mean"] == 0.0
    assert gan["deflection_error_vs_target_m_max"] == pytest.approx(0.0, abs=1e-9)
    assert gan["deflection_error_vox_mean"] == pytest.approx(bound["deflection_error_vox_mean"])
    # The sub-voxel TSDF readout of the target is far better than a voxel.
    assert bound["deflection_error_vox_max"] < 0.1
    # Doing nothing errs by the whole FEM deflection.
    fem = np.array([r["fem_max_m"] for r in result.rows["no_deformation"]])
    assert still["deflection_error_m_mean"] == pytest.approx(fem.mean(), rel=1e-3)
    assert beam["deflection_error_m_max"] == pytest.approx(0.0, abs=1e-9)
    margins = scoring.margins_over_baselines(summaries)
    assert margins["no_deformation"]["model_beats_baseline"] is True
    assert margins["no_deformation"]["improvement_vox"] == pytest.approx(
        still["deflection_error_vox_mean"] - bound["deflection_error_vox_mean"])
    assert result.profiles and len(result.profiles[0]["x_m"]) == RESOLUTION


def tiny_checkpoint(path, dataset, extra=None):
    import torch

    from defonet.data.conditions import build_encoder
    from defonet.models.checkpoint import save_generator
    from defonet.models.generator import build_generator

    torch.manual_seed(0)
    model_cfg = tiny_model_cfg(RESOLUTION, (2, 4), name="compact")
    encoder = build_encoder("continuous", dataset.condition_fields,
                            dataset.condition_matrix())  # all rows: a test-only range
    generator = build_generator(model_cfg, encoder.dim)
    save_generator(path, generator, model_cfg=model_cfg, encoder=encoder, grid=dataset.grid,
                   output_kind="tsdf", condition_fields=dataset.condition_fields,
                   extra=extra or {})
    return path


def mlflow_run(tmp_path):
    from mlflow.tracking import MlflowClient

    from defonet.tracking.studies import experiment_id_for

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    # Made as the product makes an experiment: artifacts beside the store (MLflow's default
    # location would be ./mlruns in the project).
    experiment_id = experiment_id_for(client, "bridge", uri)
    return uri, client, client.create_run(experiment_id).info.run_id


def eval_cfg(tmp_path, dataset, tracking_uri, experiment="bridge"):
    return OmegaConf.create({
        "experiment_name": experiment,
        "data": {"path": str(dataset.root)},
        "paths": {"model_dir": str(tmp_path / "models" / experiment)},
        "evaluate": {"split": "test", "checkpoint": str(tmp_path / "models" / experiment /
                                                        "generator.pt"),
                     "autoencoder_checkpoint": str(tmp_path / "models" / f"{experiment}_ae" /
                                                   "generator.pt"),
                     "out_dir": str(tmp_path / "reports" / "eval" / experiment),
                     "scenario": experiment, "clearance_m": 0.015, "batch_size": 4,
                     "profile_cases": 3, "render_cases": 1, "profile": "tiny",
                     "tracking_uri": tracking_uri,
                     "training_report_dir": str(tmp_path / "reports" / "training")},
    })


def test_evaluate_experiment_writes_metrics_plots_summary_and_logs_to_mlflow(
        tmp_path, bridge_dataset):
    uri, client, run_id = mlflow_run(tmp_path)
    model_dir = tmp_path / "models" / "bridge"
    tiny_checkpoint(model_dir / "generator.pt", bridge_dataset)
    tiny_checkpoint(tmp_path / "models" / "bridge_ae" / "generator.pt", bridge_dataset)
    # As training leaves them: the run id in a file, per-epoch curves only in MLflow.
    (model_dir / mlflow_io.TRAINING_RUN_ID_FILE).write_text(run_id + "\n")
    (model_dir / "train_metrics.json").write_text(json.dumps({"best": {}, "last": {}}))
    for epoch, value in enumerate([1.2, 0.9, 0.7]):
        client.log_metric(run_id, "val/deflection_error_vox", value, step=epoch)
    metrics = report.evaluate_experiment(eval_cfg(tmp_path, bridge_dataset, uri))

    out = tmp_path / "reports" / "eval" / "bridge"
    stored = json.loads((out / "metrics.json").read_text())
    assert set(stored["methods"]) == {"gan", "autoencoder", "no_deformation", "euler_bernoulli",
                                      "target_grid"}
    n_test = len(bridge_dataset.indices("test"))
    assert stored["n_samples"] == n_test and stored["readout_kind"] == "tsdf"
    assert "conservative" in stored["binary_rule"]
    for key in ("iou_mean", "chamfer_m_mean", "deflection_error_vox_mean",
                "deflection_error_m_mean", "deflection_error_vs_target_vox_mean",
                "location_error_m_mean", "predict_seconds_per_sample"):
        assert key in stored["methods"]["gan"], key
    assert stored["deflection_error_vox"] == stored["methods"]["gan"]["deflection_error_vox_mean"]
    table = stored["scenario_tables"]["table_i"]
    assert table["cells"]["plywood_payload5kg_at30cm"]["paper_rmse_cm"] == 9.0
    assert table["cells"]["plywood_payload0kg_at10cm"]["n"] == 1
    assert set(table["verdicts_correct"]) >= {"gan", "no_deformation", "euler_bernoulli"}
    assert set(stored["gan_vs_baselines"]) >= {"no_deformation", "autoencoder", "euler_bernoulli"}
    # One record per scored model, its test figures those of metrics.json.
    records = tmp_path / "reports" / "training"
    assert sorted(p.name for p in records.iterdir()) == ["bridge.json", "bridge_ae.json"]
    record = json.loads((records / "bridge.json").read_text())
    assert record["dataset_hash"] == bridge_dataset.hash
    assert record["test"]["deflection_error_vox_mean"] == stored["deflection_error_vox"]

    with open(out / "plots" / "profiles.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3 * RESOLUTION
    assert {"case", "x_m", "predicted_m", "fem_m"} <= set(rows[0])
    per_case = sorted((out / "plots" / "profiles").glob("*.csv"))
    assert len(per_case) == 3
    with open(per_case[0], newline="") as handle:
        first = list(csv.DictReader(handle))
    assert len(first) == RESOLUTION and "case" not in first[0]
    # The FEM column is the simulator's own continuous profile, sampled at the voxel centres.
    on_span = [r for r in first if 0 <= float(r["x_m"]) <= 0.6]
    assert len(on_span) >= RESOLUTION - 2
    for r in on_span:
        assert float(r["fem_m"]) == pytest.approx(float(r["euler_bernoulli_m"]), abs=2e-4)
    for name in ("profiles.png", "voxels_00.png", "training_curves.png"):
        assert (out / "plots" / name).stat().st_size > 1000, name
    summary = (out / "summary.md").read_text()
    assert "Table I" in summary and "conservative" in summary
    assert not list(out.parent.glob("*.partial-*"))
    # The composed config of the run lies beside its results.
    import yaml

    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["experiment_name"] == "bridge" and saved["evaluate"]["batch_size"] == 4

    assert metrics["mlflow"] == f"logged to run {run_id}"
    run = client.get_run(run_id)
    assert run.data.metrics["eval/deflection_error_vox"] == pytest.approx(
        stored["deflection_error_vox"])
    logged = {a.path for a in client.list_artifacts(run_id, "eval")}
    assert "eval/metrics.json" in logged


def test_without_a_run_id_mlflow_is_skipped_and_without_an_ae_it_is_left_out(
        tmp_path, bridge_dataset):
    tiny_checkpoint(tmp_path / "models" / "bridge" / "generator.pt", bridge_dataset)
    metrics = report.evaluate_experiment(eval_cfg(tmp_path, bridge_dataset, "sqlite:///:memory:"))
    assert metrics["mlflow"].startswith("skipped")
    assert "autoencoder" not in metrics["methods"]
    assert math.isfinite(metrics["methods"]["no_deformation"]["deflection_error_vox_mean"])


def test_a_missing_checkpoint_is_one_user_error(tmp_path, bridge_dataset):
    with pytest.raises(DataError, match="checkpoint not found"):
        report.evaluate_experiment(eval_cfg(tmp_path, bridge_dataset, "sqlite:///:memory:"))


def test_evaluate_config_reads_what_training_wrote(monkeypatch):
    from defonet.config import compose

    monkeypatch.delenv("DEFONET_PROFILE", raising=False)

    train = compose("train", ["+experiment=bridge"])
    evaluate = compose("evaluate", ["+experiment=bridge"])
    assert evaluate.data.path == train.data.path
    # By hand it scores the pipeline's model and writes its report into a folder of its own.
    assert evaluate.evaluate.checkpoint == "models/bridge/generator.pt"
    assert evaluate.evaluate.autoencoder_checkpoint == "models/bridge_ae/generator.pt"
    assert evaluate.evaluate.out_dir == evaluate.run_dir
    assert evaluate.run_dir.startswith("outputs/bridge/")
    handrun = compose("evaluate", ["+experiment=bridge", "paths.model_dir=outputs/bridge/x"])
    assert handrun.evaluate.checkpoint == "outputs/bridge/x/generator.pt"
    # A profile composes into evaluation exactly as into training (same model to load).
    gpu = compose("evaluate", ["+experiment=bridge", "profile=gpu"])
    assert gpu.model == compose("train", ["+experiment=bridge", "profile=gpu"]).model
    def stated(cfg):
        return report._profile_name(EvaluationSpec.from_config(cfg.evaluate), cfg, None)

    assert stated(gpu) == "gpu"
    assert stated(evaluate) == "cpu"  # the default profile states itself
    assert "unstated" in stated(compose("evaluate", ["+experiment=bridge", "evaluate.profile=null"]))
    # Every evaluate key comes from conf/evaluate.yaml: the spec holds exactly its values.
    from dataclasses import asdict

    from omegaconf import OmegaConf
    assert asdict(EvaluationSpec.from_config(evaluate.evaluate)) == OmegaConf.to_container(
        evaluate.evaluate)


def test_entry_script_reports_a_missing_dataset_in_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "src" / "evaluate.py"
    missing = tmp_path / "no-such-dataset"
    done = subprocess.run([sys.executable, str(script), "+experiment=bridge",
                           f"data.path={missing}"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"evaluate: error: dataset not found: {missing}"]


def test_entry_script_headline_names_iou_and_deflection_beside_the_baseline():
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "src" / "evaluate.py"
    headline = runpy.run_path(str(script), run_name="evaluate_entry")["headline"]
    simulated = {"experiment": "bridge", "n_samples": 30, "split": "test", "mlflow": "off",
                 "methods": {"gan": {"iou_mean": 0.8712, "deflection_error_vox_mean": 0.364},
                             "no_deformation": {"iou_mean": 0.75,
                                                "deflection_error_vox_mean": 0.84}}}
    assert headline(simulated) == ("bridge: 30 test samples, IoU 0.871 (no deformation 0.750), "
                                   "max-deflection error 0.36 vox (no deformation 0.84); MLflow off")
    imported = {**simulated, "experiment": "physnet", "methods": {
        "gan": {"iou_mean": 0.959, "deflection_error_vox_mean": None},
        "no_deformation": {"iou_mean": 0.762, "deflection_error_vox_mean": None}}}
    assert "deflection" not in headline(imported)
    assert "IoU 0.959 (no deformation 0.762)" in headline(imported)
