"""The whole `dvc repro` pipeline on a tiny profile: 16³ grids, a few samples, one epoch.

It runs the real dvc.yaml in a scratch copy of the project, so a broken stage command, a missing
dependency or an output that does not appear fails here before it fails a user's `make repro`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from physnet_support import write_physnet_dir

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

# 16³ versions of the three scenario grids: same origin, 4× the pitch, so the bodies still fit
# (foam: the same 14.4 cm cube around the contact, and a coarse FEM mesh).
TINY_DATASETS = {
    # one draw of each paper case (the pipeline's five would outnumber the tiny datasets)
    "bridge": "dataset.grid.resolution=16 dataset.grid.pitch_m=0.04 dataset.cases.draws=1",
    "foam": "dataset.grid.resolution=16 dataset.grid.pitch_m=0.009 "
            "dataset.grid.origin_m=[-0.0675,-0.0675,-0.1233] dataset.fem.fine_step_m=0.008 "
            "dataset.fem.coarse_step_m=0.03 dataset.load.forces_per_path=2 dataset.cases.draws=1",
    "generalisation": "dataset.grid.resolution=16 dataset.grid.pitch_m=0.088",
    "planks": "dataset.grid.resolution=16 dataset.grid.pitch_m=0.04 dataset.cases.draws=1",
}
TINY_SAMPLES = {"bridge": 16, "foam": 12, "generalisation": 14, "planks": 22}
# At 16³ the slim critic's four stride-2 layers need the full grid (no 32³-style pooling).
TINY_TRAIN = ("model.resolution=16 model.critic.input_pool=1 data.batch_size=4 "
              "image_every_n_epochs=0")
# Fewer plotted cases: each figure costs seconds to draw, the count does not change the code path.
TINY_EVALUATE = "evaluate.profile_cases=2 evaluate.render_cases=1"


def _tiny_params(physnet_path: Path) -> dict:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["n_jobs"] = 1
    for name, entry in params["datasets"].items():
        entry["n_samples"] = TINY_SAMPLES[name]
        entry["overrides"] = TINY_DATASETS[name] + " dataset.camera.width_px=80 " \
                                                   "dataset.camera.height_px=60"
    # Data made elsewhere, the way params.yaml documents it: import, train (+ its autoencoder),
    # evaluate.
    assert params["imports"] == {}, "the default pipeline imports nothing"
    params["imports"] = {"physnet": {"source": "tfrecord", "path": str(physnet_path),
                                     "overrides": "source.resolution=16"}}
    params["autoencoders"]["physnet_ae"] = {"experiment": "physnet", "max_epochs": 2,
                                            "overrides": ""}
    params["experiments"]["physnet"] = {"experiment": "physnet", "loss": "icgan",
                                        "init_from": "physnet_ae", "max_epochs": 2,
                                        "overrides": ""}
    params["evaluations"]["physnet"] = {"overrides": ""}
    for entry in [*params["autoencoders"].values(), *params["experiments"].values()]:
        entry["max_epochs"] = 1
        entry["overrides"] = f"{entry['overrides']} {TINY_TRAIN}".strip()
    for entry in params["evaluations"].values():
        entry["overrides"] = TINY_EVALUATE
    return params


def _run(args: list[str], cwd: Path, env: dict) -> subprocess.CompletedProcess:
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"{args}: {result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pipeline")
    for name in ("src", "conf"):
        shutil.copytree(REPO / name, root / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copy(REPO / "dvc.yaml", root / "dvc.yaml")
    shutil.copy(REPO / "README.md", root / "README.md")  # the report stage rewrites its table
    physnet = write_physnet_dir(root / "raw" / "physnet")
    (root / "params.yaml").write_text(yaml.safe_dump(_tiny_params(physnet), sort_keys=False))
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}",
               MLFLOW_TRACKING_URI=f"sqlite:///{root / 'mlflow.db'}",
               MLFLOW_ARTIFACT_ROOT=str(root / "mlartifacts"), DEFONET_PROFILE="tiny")
    _run(["git", "init", "-q"], root, env)
    _run([str(BIN / "dvc"), "init", "-q"], root, env)
    shutil.copy(REPO / ".dvcignore", root / ".dvcignore")
    _run([str(BIN / "dvc"), "repro"], root, env)
    return root


@pytest.mark.e2e
def test_every_stage_produces_its_outputs(pipeline):
    for name in ("bridge", "foam", "generalisation", "planks"):
        assert (pipeline / "data/datasets" / name / "manifest.json").is_file()
        assert (pipeline / "models" / name / "generator.pt").is_file()
        assert (pipeline / "models" / f"{name}_ae" / "generator.pt").is_file()
        assert (pipeline / "reports/eval" / name / "plots/profiles.csv").is_file()
    assert "Table I" in (pipeline / "reports/summary.md").read_text()
    # The README's results table is rendered from this run's digest, the paper beside ours.
    from defonet.evaluation.results import read_results, results_markdown

    digest = read_results(pipeline / "reports/results.json")
    assert {row["scenario"].split()[0] for row in digest["rows"]} == {
        "bridge", "foam", "generalisation", "planks"}
    assert results_markdown(digest) in (pipeline / "README.md").read_text()


@pytest.mark.e2e
def test_imported_data_goes_through_import_train_evaluate(pipeline):
    dataset = json.loads((pipeline / "data/datasets/physnet/manifest.json").read_text())
    splits = [sample["split"] for sample in dataset["samples"]]
    assert splits.count("test") == 3 and len(splits) == 13  # the test file stays the test split
    assert (pipeline / "models/physnet/generator.pt").is_file()
    metrics = json.loads((pipeline / "reports/eval/physnet/metrics.json").read_text())
    assert metrics["scenario"] == "physnet" and metrics["n_samples"] == 3
    assert 0.0 < metrics["methods"]["no_deformation"]["iou_mean"] < 1.0


@pytest.mark.e2e
def test_every_training_registers_its_generator_in_the_model_registry(pipeline):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{pipeline / 'mlflow.db'}")
    names = {model.name for model in client.search_registered_models()}
    assert {"defonet-bridge", "defonet-bridge_ae", "defonet-foam", "defonet-physnet"} <= names
    assert str(client.get_model_version_by_alias("defonet-foam", "best").version) == "1"


@pytest.mark.e2e
def test_metrics_hold_the_paper_quantities(pipeline):
    bridge = json.loads((pipeline / "reports/eval/bridge/metrics.json").read_text())
    flat = json.dumps(bridge)
    for key in ("iou", "deflection", "no_deformation"):
        assert key in flat, key
    generalisation = json.loads((pipeline / "reports/eval/generalisation/metrics.json")
                                .read_text())
    assert "0.9" in json.dumps(generalisation) and "1.2" in json.dumps(generalisation)


@pytest.mark.e2e
def test_second_repro_does_nothing_and_metrics_show(pipeline):
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}")
    status = _run([str(BIN / "dvc"), "status"], pipeline, env)
    assert "up to date" in status.stdout.lower(), status.stdout
    shown = _run([str(BIN / "dvc"), "metrics", "show", "--json"], pipeline, env)
    text = shown.stdout
    for name in ("bridge", "foam", "generalisation", "planks"):
        assert f"reports/eval/{name}/metrics.json" in text


@pytest.mark.e2e
def test_bytecode_and_compiled_kernels_beside_the_code_change_no_stage(pipeline):
    # What any later import writes next to a stage's code (Python without
    # PYTHONDONTWRITEBYTECODE, numba's kernel cache) is not a change of that code.
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}")
    cache = pipeline / "src" / "defonet" / "geometry" / "__pycache__"
    written = [cache / "readout.cpython-311.pyc", cache / "kernels._gap-231.py311.nbi",
               pipeline / "src" / "defonet" / "physics" / "fem.pyc"]
    try:
        for path in written:
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(b"compiled on another machine")
        status = _run([str(BIN / "dvc"), "status", "--json"], pipeline, env)
    finally:
        for path in written:
            path.unlink()
    assert json.loads(status.stdout) == {}


@pytest.mark.e2e
def test_a_training_parameter_invalidates_only_downstream_stages(pipeline):
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}")
    params_path = pipeline / "params.yaml"
    original = params_path.read_text()
    params = yaml.safe_load(original)
    params["experiments"]["bridge"]["max_epochs"] = 2
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = _run([str(BIN / "dvc"), "status", "--json"], pipeline, env)
        stale = set(json.loads(status.stdout))
    finally:
        params_path.write_text(original)
    assert "train@bridge" in stale
    assert not any(name.startswith("simulate@") for name in stale), stale
    assert "train@foam" not in stale and "train_autoencoder@bridge_ae" not in stale


@pytest.mark.e2e
def test_each_icgan_starts_from_its_autoencoder_and_every_model_has_its_record(pipeline):
    for name in ("bridge", "foam", "generalisation", "planks", "physnet"):
        report = json.loads((pipeline / "models" / name / "train_metrics.json").read_text())
        assert report["history"][0]["epoch"] == -1  # the autoencoder's weights, scored first
        autoencoder = json.loads((pipeline / "models" / f"{name}_ae" / "train_metrics.json")
                                 .read_text())
        monitor = report["monitor"]
        assert report["history"][0][monitor] == pytest.approx(autoencoder["best_value"])
        for model in (name, f"{name}_ae"):
            record = json.loads((pipeline / "reports/training" / f"{model}.json").read_text())
            trained = json.loads((pipeline / "models" / model / "train_metrics.json").read_text())
            assert record["weights_sha256"] == trained["weights_sha256"]
            assert record["cpu"] and record["test"] and record["validation_curve"]


@pytest.mark.e2e
def test_the_everyday_hand_commands_leave_the_pipeline_s_outputs_alone(pipeline):
    """After `dvc repro`, the README's everyday commands in order, at tiny size: train by hand,
    evaluate that model, predict with it. Each writes a folder of its own; `dvc status` stays
    clean and the registry's @best stays on the pipeline's model."""
    import re

    from mlflow.tracking import MlflowClient

    from predictor_support import write_view

    store = f"sqlite:///{pipeline / 'mlflow.db'}"
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}",
               MLFLOW_TRACKING_URI=store, MLFLOW_ARTIFACT_ROOT=str(pipeline / "mlartifacts"),
               DEFONET_PROFILE="tiny")
    client = MlflowClient(store)
    best_before = client.get_model_version_by_alias("defonet-bridge", "best").version
    python = str(BIN / "python")
    trained = _run([python, "src/train.py", "+experiment=bridge", "trainer.max_epochs=1",
                    *TINY_TRAIN.split()], pipeline, env)
    checkpoint = Path(re.search(r"defonet predict --checkpoint (\S+)", trained.stdout).group(1))
    assert checkpoint.parts[:2] == ("outputs", "bridge") and (pipeline / checkpoint).is_file()
    scored = _run([python, "src/evaluate.py", "+experiment=bridge",
                   f"paths.model_dir={checkpoint.parent}", *TINY_EVALUATE.split()], pipeline, env)
    report = Path(re.search(r"report in (\S+)", scored.stdout).group(1))
    metrics = json.loads((pipeline / report / "metrics.json").read_text())
    assert Path(metrics["checkpoint"]) == checkpoint and report.parts[0] == "outputs"
    depth, camera = write_view(pipeline)
    _run([str(BIN / "defonet"), "predict", "--checkpoint", str(checkpoint), "--depth", str(depth),
          "--camera", str(camera), "--material", "plywood", "--payload-kg", "5",
          "--load-position-m", "0.3", "--json", "prediction.json"], pipeline, env)
    assert json.loads((pipeline / "prediction.json").read_text())["checkpoint"] == str(checkpoint)
    status = _run([str(BIN / "dvc"), "status", "--json"], pipeline, env)
    assert json.loads(status.stdout) == {}
    assert client.get_model_version_by_alias("defonet-bridge", "best").version == best_before
