"""Trained generators in the MLflow model registry: each training registers a version of
`defonet-<scenario>` with a signature, `@best` follows the best validation value, and
`defonet predict --checkpoint models:/…` loads a version with the same checks as a file."""

from __future__ import annotations

import json
import subprocess
import sys

import mlflow
import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from defonet.config import compose
from defonet.errors import UserError
from defonet.predictor import Predictor
from defonet.tracking import dvc_hash
from defonet.tracking.models import BEST_ALIAS, MODEL_ARTIFACT, log_and_register
from defonet.tracking.studies import experiment_id_for
from defonet.training import train
from factories import make_dataset, subprocess_env, tiny_train_overrides
from predictor_support import roi_flat, run_cli, tiny_checkpoint, write_view


@pytest.fixture
def store(tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


def test_each_training_registers_a_version_and_best_follows_the_monitor(tmp_path, store,
                                                                        capfd, recwarn):
    dataset = make_dataset(tmp_path / "data", n_train=8, n_val=4)
    results = []
    for seed in (0, 1):
        cfg = compose("train", tiny_train_overrides(
            dataset, tmp_path, "trainer.max_epochs=1", f"seed={seed}",
            f"paths.model_dir={tmp_path / f'model{seed}'}", f"logger.tracking_uri={store}",
            "logger.move_best_alias=true"))
        results.append(train(cfg))
    # Logged as code with a signature and an input example: MLflow has nothing to warn about
    # (its pickle warning is a log line, the other two Python warnings).
    assert "CloudPickle" not in capfd.readouterr().err
    warned = " ".join(str(w.message) for w in recwarn)
    assert "Add type hints" not in warned and "input example was not provided" not in warned
    client = MlflowClient(store)
    # Each run names the data it trained on: the folder, its DVC hash, every split's size.
    digest = dvc_hash(dataset)
    assert digest.endswith(".dir") and len(digest) == 36
    for result in results:
        (entry,) = client.get_run(result.run_id).inputs.dataset_inputs
        assert (entry.dataset.name, entry.dataset.digest) == ("data", digest)
        assert json.loads(entry.dataset.source)["uri"] == dataset.resolve().as_uri()
        assert json.loads(entry.dataset.profile)["splits"] == {"train": 8, "val": 4}
        assert {t.key: t.value for t in entry.tags} == {"mlflow.data.context": "training"}
    versions = sorted(client.search_model_versions("name='defonet-bridge'"),
                      key=lambda v: int(v.version))
    assert [v.run_id for v in versions] == [r.run_id for r in results]
    best_run = min(results, key=lambda r: r.monitor_value).run_id
    assert client.get_model_version_by_alias("defonet-bridge", BEST_ALIAS).run_id == best_run
    # The logged model carries the signature: input grid + raw condition -> the output grid.
    # (read from a download under tmp_path: mlflow.models.get_model_info leaves a folder in /tmp)
    logged = mlflow.artifacts.download_artifacts(
        artifact_uri=f"runs:/{results[0].run_id}/{MODEL_ARTIFACT}",
        dst_path=str(tmp_path / "mlmodel"))
    info = mlflow.models.Model.load(logged)
    inputs = {spec.name: spec.shape for spec in info.signature.inputs.inputs}
    assert inputs == {"occupancy": (-1, 16, 16, 16), "condition": (-1, 3)}
    # A registry version loads as exactly the file that run exported.
    grids = np.zeros((1, 16, 16, 16), bool)
    grids[2:14, 4:12, 7] = True
    raw = np.array([[0, 80.0, 0.12]])
    from_registry = Predictor.from_checkpoint(f"models:/defonet-bridge/{versions[1].version}")
    from_file = Predictor.from_checkpoint(results[1].checkpoint_path)
    assert np.array_equal(from_registry.loaded.predict(grids, raw),
                          from_file.loaded.predict(grids, raw))
    # MLflow's own loader, in a fresh process: the model's code file and its weights artifact,
    # nothing unpickled; it answers its logged input example, and a real request exactly as the
    # best run's exported file does.
    best = next(r for r in results if r.run_id == best_run)
    script = (
        "import sys, mlflow, numpy as np\n"
        "from defonet.models.checkpoint import load_generator\n"
        "model = mlflow.pyfunc.load_model('models:/defonet-bridge@best')\n"
        "print(model.predict(model.input_example).shape)\n"
        "grids = np.zeros((1, 16, 16, 16), np.float32); grids[0, 2:14, 4:12, 7] = 1\n"
        "raw = np.array([[0, 80.0, 0.12]])\n"
        "out = model.predict({'occupancy': grids, 'condition': raw})\n"
        "print(np.array_equal(out, load_generator(sys.argv[1]).predict(grids > 0.5, raw)))\n")
    done = subprocess.run([sys.executable, "-c", script, str(best.checkpoint_path)],
                          capture_output=True, text=True, timeout=240, cwd=tmp_path,
                          env={**subprocess_env(), "PYTHONWARNINGS": "default"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["(1,", "16,", "16,", "16)", "True"]
    assert "CloudPickle" not in done.stderr and "Add type hints" not in done.stderr


def test_predict_cli_takes_a_model_uri_like_a_file(tmp_path, store, capsys):
    png, cam = write_view(tmp_path)
    checkpoint = tiny_checkpoint(tmp_path / "generator.pt")
    run_id = _empty_run(store)
    registered = log_and_register(store, run_id, checkpoint, "bridge",
                                  "val/deflection_error_vox", "min", 0.5, move_best=True)
    assert registered.best and registered.version == "1"

    def predict(source, out):
        return run_cli(["predict", "--checkpoint", source, "--depth", png, "--camera", cam,
                        "--material", "plywood", "--payload-kg", "5", "--load-position-m",
                        "0.3", "--roi", *roi_flat(), "--json", out], capsys)

    for source in ("models:/defonet-bridge@best", "models:/defonet-bridge/latest",
                   f"runs:/{run_id}"):
        code, _, err = predict(source, tmp_path / "uri.json")
        assert code == 0, err
        code, _, err = predict(checkpoint, tmp_path / "file.json")
        by_uri = json.loads((tmp_path / "uri.json").read_text())
        by_file = json.loads((tmp_path / "file.json").read_text())
        # The same prediction; only where the file came from, the timings and whether the
        # precision was measured or read from the cache (the first call measures) may differ.
        varying = ("checkpoint", "timings_ms", "precision_source")
        assert {k: v for k, v in by_uri.items() if k not in varying} == {
            k: v for k, v in by_file.items() if k not in varying}


def test_a_version_not_allowed_to_move_best_leaves_it_even_when_better(tmp_path, store):
    """A hand run (logger.move_best_alias=false) registers its version beside the pipeline's;
    `@best` stays on the pipeline's model until a training that may move it beats it."""
    checkpoint = tiny_checkpoint(tmp_path / "generator.pt")

    def register(value, move_best):
        return log_and_register(store, _empty_run(store), checkpoint, "bridge",
                                "val/deflection_error_vox", "min", value, move_best=move_best)

    pipeline = register(0.5, True)
    hand = register(0.1, False)  # better than the pipeline's, by the monitor
    client = MlflowClient(store)
    assert hand.version == "2" and hand.beat_best and not hand.best

    def best():
        return str(client.get_model_version_by_alias("defonet-bridge", BEST_ALIAS).version)

    assert best() == pipeline.version
    asked = register(0.1, True)
    assert asked.best
    assert best() == asked.version


@pytest.mark.parametrize("uri", ["models:/defonet-nope/latest", "models:/defonet-bridge/7",
                                 "runs:/0123456789abcdef"])
def test_an_unknown_model_uri_is_one_line(tmp_path, store, capsys, uri):
    png, cam = write_view(tmp_path)
    log_and_register(store, _empty_run(store), tiny_checkpoint(tmp_path / "generator.pt"),
                     "bridge", "val/deflection_error_vox", "min", 0.5, move_best=True)
    capsys.readouterr()  # the set-up's own output
    code, out, err = run_cli(["predict", "--checkpoint", uri, "--depth", png, "--camera", cam,
                              "--material", "plywood", "--payload-kg", "5",
                              "--load-position-m", "0.3", "--roi", *roi_flat(),
                              "--json", tmp_path / "out.json"], capsys)
    assert code == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and uri.split("/")[1] in err
    assert not (tmp_path / "out.json").exists()


def test_a_model_uri_against_a_missing_store_creates_none(tmp_path, monkeypatch, capsys):
    store = tmp_path / "absent.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{store}")
    with pytest.raises(UserError, match="no MLflow store"):
        Predictor.from_checkpoint("models:/defonet-bridge@best")
    assert not store.exists()


def _empty_run(store: str) -> str:
    # Made as the product makes an experiment: artifacts beside the store (MLflow's default
    # location would be ./mlruns in the project).
    client = MlflowClient(store)
    return client.create_run(experiment_id_for(client, "defonet-bridge", store)).info.run_id
