"""The everyday commands after `make repro`, by hand: each run gets a folder of its own and the
pipeline's outputs (models/<name>, reports/eval/<name>, the registry's @best) stay what the
pipeline wrote. Tiny: a 16³ dataset, one epoch per training.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from factories import make_dataset, tiny_train_overrides
from predictor_support import run_cli, write_view
from test_entry_cli import run_script, script_main

EVALUATE_TINY = ("evaluate.autoencoder_checkpoint=null", "evaluate.profile_cases=2",
                 "evaluate.render_cases=1")


def _tree_digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _by_hand(dataset: Path, work: Path, *extra: str) -> list[str]:
    """The tiny training with its model folder left to the run, as a user types it."""
    return [o for o in tiny_train_overrides(dataset, work, "trainer.max_epochs=1", *extra)
            if not o.startswith("paths.model_dir=")]


@pytest.fixture
def project(tmp_path, monkeypatch):
    """A working folder holding what `make repro` leaves for the bridge: its dataset, the
    pipeline's model (registered, holding @best) and its evaluation report."""
    monkeypatch.chdir(tmp_path)  # run folders are relative to where a command starts
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    dataset = make_dataset(tmp_path / "data/datasets/bridge", n_train=8, n_val=4, n_test=2)
    # What dvc.yaml's stages run: the folders named, the pipeline's training moving @best.
    assert script_main("train")([*_by_hand(dataset, tmp_path), "paths.model_dir=models/bridge",
                                 "logger.move_best_alias=true"]) == 0
    assert script_main("evaluate")(["+experiment=bridge", f"data.path={dataset}",
                                    "paths.model_dir=models/bridge",
                                    "evaluate.out_dir=reports/eval/bridge", *EVALUATE_TINY]) == 0
    client = MlflowClient(store)
    # A pipeline model any later training beats, so only the setting can keep its alias.
    client.set_model_version_tag("defonet-bridge", "1", "monitor_value", "inf")
    return tmp_path, dataset, client


def test_the_everyday_commands_use_folders_of_their_own(project, capsys):
    root, dataset, client = project
    pipeline_outputs = {name: _tree_digest(root / name) for name in ("models", "reports")}
    capsys.readouterr()

    # train by hand, twice: two folders, outputs/<experiment>/<date>/<time>[-N]
    for _ in range(2):
        assert script_main("train")(_by_hand(dataset, root)) == 0
    printed = capsys.readouterr().out
    runs = sorted((root / "outputs" / "bridge").glob("*/*"))
    assert len(runs) == 2 and all((run / "generator.pt").is_file() for run in runs)
    assert all(re.fullmatch(r"\d\d-\d\d-\d\d(-\d+)?", run.name) for run in runs), runs
    hand = runs[-1]
    # The log names the generator and the command that uses it.
    checkpoints = re.findall(r"defonet predict --checkpoint (\S+)", printed)
    assert sorted(Path(c).resolve() for c in checkpoints) == [r.resolve() / "generator.pt"
                                                              for r in runs]
    # Both in the pipeline's MLflow experiment and registered beside it; @best stays put.
    versions = client.search_model_versions("name='defonet-bridge'")
    assert len(versions) == 3
    assert str(client.get_model_version_by_alias("defonet-bridge", "best").version) == "1"

    # evaluate the hand run: its report goes to a folder of its own, naming that model
    assert script_main("evaluate")(["+experiment=bridge", f"data.path={dataset}",
                                    f"paths.model_dir={hand}", *EVALUATE_TINY]) == 0
    printed = capsys.readouterr().out
    report = Path(re.search(r"report in (\S+)", printed).group(1))
    assert report.parts[:2] == ("outputs", "bridge") and report not in runs
    scored = yaml.safe_load((root / report / "metrics.json").read_text())
    assert Path(scored["checkpoint"]) == hand / "generator.pt"
    # evaluate by hand without a model folder: the pipeline's model, still a report of its own
    assert script_main("evaluate")(["+experiment=bridge", f"data.path={dataset}",
                                    *EVALUATE_TINY]) == 0
    default = Path(re.search(r"report in (\S+)", capsys.readouterr().out).group(1))
    assert default != report
    assert yaml.safe_load((root / default / "metrics.json").read_text())["checkpoint"] == \
        "models/bridge/generator.pt"

    # predict with it, the printed way
    depth, camera = write_view(root)
    code, out, err = run_cli(["predict", "--checkpoint", hand / "generator.pt", "--depth",
                              depth, "--camera", camera, "--material", "plywood",
                              "--force-n", "80", "--load-position-m", "0.12",
                              "--json", root / "prediction.json"], capsys)
    assert code == 0, err
    predicted = yaml.safe_load((root / "prediction.json").read_text())
    assert Path(predicted["checkpoint"]) == hand / "generator.pt"

    # Nothing of the pipeline's changed: its model, its report, its alias.
    assert {name: _tree_digest(root / name) for name in ("models", "reports")} == \
        pipeline_outputs
    assert str(client.get_model_version_by_alias("defonet-bridge", "best").version) == "1"



def test_resuming_a_hand_run_names_its_folder_and_a_failed_start_leaves_none(tmp_path,
                                                                             monkeypatch):
    monkeypatch.chdir(tmp_path)
    dataset = make_dataset(tmp_path / "data", n_train=4, n_val=2)
    result = run_script("train", *_by_hand(dataset, tmp_path, "logger=none"), "ckpt_path=last")
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert "ckpt_path=last: no checkpoint at outputs/bridge/" in line
    assert "paths.model_dir=<its folder>" in line
    assert not (tmp_path / "outputs").exists()  # the folder made for the run is gone again
    shown = run_script("train", "--help").stdout
    assert "paths.model_dir=outputs/bridge/2026-12-21/10-00-00 ckpt_path=last" in shown
    assert "run_dir: outputs/${experiment_name}/${now:%Y-%m-%d}/${now:%H-%M-%S}" in shown
