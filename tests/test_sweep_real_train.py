"""The condition-layer and beta ablations end to end with the real `defonet.training.train`
(tiny 16³ synthetic planks, one epoch per trial): every critic layer (every beta) trains, each
trial's `generator.pt` is evaluated on the test split, and the aggregate lands in the report
and on MLflow — for beta with the bootstrap comparison over seeds × test samples."""

from __future__ import annotations

import json

import numpy as np
import optuna
import pytest
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from defonet.data.dataset import open_dataset
from defonet.models.calibration import covered, readouts_m
from defonet.models.checkpoint import load_generator
from defonet.sweeps import run_sweep, sweep_from_overrides
from defonet.tracking.models import checkpoint_from_uri
from defonet.tracking.studies import RUN_ID_ATTR
from defonet.training import lightning_checkpoints
from factories import make_dataset
from sweep_support import fresh_tracking_uri

SPLITS = {"train": 12, "val": 4, "test": 4}


def tiny_ablation(tmp_path, option: str, *params: str, train_extra: tuple[str, ...] = ()):
    """(spec, tracking URI) of a shipped ablation on the tiny planks, one epoch per trial,
    every store under `tmp_path`; `params` narrow its grid, `train_extra` adds train overrides."""
    data = make_dataset(tmp_path / "planks", n_train=SPLITS["train"], n_val=SPLITS["val"],
                        n_test=SPLITS["test"], seed=1)
    tracking_uri = fresh_tracking_uri(tmp_path)
    train = [
        f"data.path={data}", f"logger.tracking_uri={tracking_uri}",
        f"logger.artifact_location={tmp_path / 'mlartifacts'}", "model.resolution=16",
        "model.generator.channels=[8,16]", "model.generator.latent_dim=32",
        "model.critic.channels=[8,16]", "trainer.max_epochs=1", "trainer.threads=1",
        "data.batch_size=4", "image_every_n_epochs=0", *train_extra,
    ]
    listed = "[" + ",".join(f"'{o}'" for o in train) + "]"
    spec, _ = sweep_from_overrides([
        f"sweep={option}", f"sweep.storage=sqlite:///{tmp_path / 'optuna.db'}",
        f"sweep.output_dir={tmp_path / 'sweeps'}", f"sweep.report.dir={tmp_path / 'reports'}",
        f"sweep.train_overrides={listed}", *params,
    ])
    return spec, tracking_uri


def test_ablation_with_the_real_trainer_covers_every_critic_layer(tmp_path):
    spec, tracking_uri = tiny_ablation(tmp_path, "condition_layer_ablation",
                                       "sweep.params.seed.choices=[0]")
    result = run_sweep(spec)

    study = optuna.load_study(study_name=spec.study_name, storage=spec.storage)
    assert sorted(t.params["condition_layer"] for t in study.trials) == [0, 1, 2]
    assert all(t.state == TrialState.COMPLETE for t in study.trials)
    for trial in study.trials:
        assert trial.value >= 0 and np.isfinite(trial.value)
        assert 0.0 <= trial.user_attrs["test/iou"] <= 1.0
        assert trial.user_attrs["test/surface_ratio"] > 0  # realism measures travel too
        unseen = trial.user_attrs["test/unseen_iou"]
        assert unseen is None or np.isnan(unseen) or 0.0 <= unseen <= 1.0
        assert trial.user_attrs["test/n"] == SPLITS["test"]
        # 4 validation samples cannot support a 90 % margin: every interval is unbounded
        assert trial.user_attrs["test/coverage"] == 1.0
        assert np.isnan(trial.user_attrs["test/interval_width_cm"])
        assert (spec.trial_dir(trial.number) / "generator.pt").is_file()
        # finished: its ~90 MB of Lightning checkpoints are gone (sweep.keep_checkpoints=false)
        assert not any(p.exists() for p in lightning_checkpoints(spec.trial_dir(trial.number)))

    report = json.loads((tmp_path / "reports" / "ablation_condition_layer.json").read_text())
    means = {k: g["metrics"]["val/deflection_error_vox"]["mean"] for k, g in report["groups"].items()}
    # The winner has the lowest mean (groups can tie: a tiny training may score two layers alike).
    assert means[report["winner"]] == min(means.values())
    assert {"test/deflection_error_vox", "test/iou"} <= set(report["groups"]["1"]["metrics"])
    assert "margins" not in report  # report.margins is the seed sets' option

    client = MlflowClient(tracking_uri)
    parent = client.get_run(result.parent_run_id)
    assert parent.info.status == "FINISHED"
    children = client.search_runs([parent.info.experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{result.parent_run_id}'")
    assert len(children) == 3
    for run in children:
        assert run.info.status == "FINISHED" and run.data.tags["optuna.state"] == "COMPLETE"
        assert "val/deflection_error_vox" in run.data.metrics and "test/iou" in run.data.metrics
        # the trial's suggestion reached the composed train config that the run logged
        layer = run.data.params["optuna.condition_layer"]
        logged = {k: v for k, v in run.data.params.items() if k.endswith("condition_layer")}
        assert layer in logged.values() and len(logged) >= 2
    # Trials register nothing (sweep.register_models=false): no ablation variant can take the
    # experiment's @best alias. A trial's run still loads by URI, as its own generator.pt.
    assert client.search_registered_models() == []
    run = children[0]
    number = int(run.data.tags["optuna.trial_number"])
    loaded = checkpoint_from_uri(f"runs:/{run.info.run_id}", tracking_uri, tmp_path / "download")
    assert loaded.read_bytes() == (spec.trial_dir(number) / "generator.pt").read_bytes()


def test_beta_ablation_with_the_real_trainer_compares_over_seeds_and_samples(tmp_path):
    # alpha 0.5: 4 validation samples support a finite margin at 50 % (not at 90 %)
    spec, tracking_uri = tiny_ablation(tmp_path, "beta_ablation",
                                       "sweep.params.beta.choices=[0.95,1.0]",
                                       "sweep.params.seed.choices=[0,1]",
                                       "sweep.report.margins=true",
                                       "sweep.register_models=true", "sweep.keep_checkpoints=true",
                                       train_extra=("calibration.alpha=0.5",))
    result = run_sweep(spec)
    study = optuna.load_study(study_name=spec.study_name, storage=spec.storage)
    assert sorted((t.params["beta"], t.params["seed"]) for t in study.trials) == [
        (0.95, 0), (0.95, 1), (1.0, 0), (1.0, 1)]
    # asked for: every trial registered, and its Lightning checkpoints kept
    versions = MlflowClient(tracking_uri).search_model_versions("name='defonet-bridge'")
    assert sorted(v.run_id for v in versions) == sorted(
        t.user_attrs[RUN_ID_ATTR] for t in study.trials)
    assert all(path.is_file() for t in study.trials
               for path in lightning_checkpoints(spec.trial_dir(t.number)))
    for trial in study.trials:
        errors = trial.user_attrs["test/deflection_errors_vox"]
        assert len(errors) == SPLITS["test"]
        finite = [e for e in errors if e is not None]
        assert np.mean(finite) == trial.user_attrs["test/deflection_error_vox"]
        # the trial's margin (from the validation split) measured on the test split, against
        # the calibration module's own readout of the same checkpoint
        loaded = load_generator(tmp_path / "sweeps" / spec.study_name
                                / f"trial_{trial.number:04d}" / "generator.pt")
        dataset = open_dataset(tmp_path / "planks")
        assert loaded.calibration.split == "val" and np.isfinite(loaded.calibration.quantile)
        assert set(loaded.calibration.samples) == {
            dataset.samples_meta[i]["name"] for i in dataset.indices("val")}
        test = dataset.indices("test")
        predicted_m, fem_m = readouts_m(loaded, dataset, test)
        hits = covered(loaded.calibration, predicted_m, fem_m,
                       [dataset.samples_meta[i]["condition"] for i in test])
        assert trial.user_attrs["test/coverage"] == pytest.approx(hits.mean())
        half_m = [loaded.calibration.half_width_m(p) for p in predicted_m]
        assert trial.user_attrs["test/interval_width_cm"] == pytest.approx(200 * np.mean(half_m))

    report = json.loads((tmp_path / "reports" / "ablation_beta.json").read_text())
    assert report["group_by"] == "beta" and set(report["groups"]) == {"0.95", "1.0"}
    (comparison,) = report["comparisons"]
    assert comparison["a"] == report["winner"] and comparison["b"] != report["winner"]
    assert (comparison["seeds_a"], comparison["seeds_b"], comparison["samples"]) == (2, 2, 4)
    assert comparison["low"] <= comparison["difference"] <= comparison["high"]
    expected = (np.mean([t.user_attrs["test/deflection_error_vox"] for t in study.trials
                         if str(t.params["beta"]) == comparison["a"]])
                - np.mean([t.user_attrs["test/deflection_error_vox"] for t in study.trials
                           if str(t.params["beta"]) == comparison["b"]]))
    assert comparison["difference"] == pytest.approx(expected)
    # every other test metric: the winner against the other group over the seeds' values
    seed_level = {c["metric"]: c for c in report["seed_level_comparisons"]}
    assert {"test/iou", "test/surface_ratio", "test/unseen_iou"} <= set(seed_level)
    iou = seed_level["test/iou"]
    assert (iou["a"], iou["b"]) == (report["winner"], comparison["b"])
    assert iou["difference"] == pytest.approx(
        np.mean(report["groups"][iou["a"]]["metrics"]["test/iou"]["values"])
        - np.mean(report["groups"][iou["b"]]["metrics"]["test/iou"]["values"]))
    # each group's two seeds against their ensemble, on the same test samples the trials saw
    for beta, margins in report["margins"].items():
        single, mean, spread = margins["rows"]
        assert (mean["method"], spread["method"]) == ("ensemble mean", "ensemble spread")
        assert margins["members"] == 2 and margins["test_n"] == SPLITS["test"]
        assert single["coverage"] == pytest.approx(np.mean(
            [t.user_attrs["test/coverage"] for t in study.trials if str(t.params["beta"]) == beta]))
    markdown = (tmp_path / "reports" / "ablation_beta.md").read_text()
    assert "Welch" in markdown and "## Margins: beta = 1.0" in markdown
    assert "95% bootstrap interval" in markdown and "seeds × 4 test samples" in markdown
    parent = MlflowClient(tracking_uri).get_run(result.parent_run_id)
    assert parent.data.tags["ablation.winner.beta"] == report["winner"]


def test_a_seed_set_trains_each_seeds_autoencoder_then_its_icgan_and_reports_them(tmp_path):
    """Two seeds of the chained seed set with the real trainer (one epoch a link): each trial
    trains the autoencoder, then fine-tunes the IcGAN from it (its first validation scores the
    autoencoder unchanged), both are scored on the test split, and the report gives n seeds,
    mean ± std, the bootstrap line and a set-up block read from the trainings' own files."""
    from defonet.hardware import describe_cpu
    from defonet.training import INITIAL_EPOCH

    spec, _ = tiny_ablation(
        tmp_path, "seeds", "sweep.params.seed.choices=[0,1]",
        "sweep.chain.autoencoder=['loss=autoencoder','trainer.max_epochs=2']",
        "sweep.chain.icgan=['loss=icgan','optim=finetune','trainer.max_epochs=1']",
        train_extra=("calibration.alpha=0.5",))
    run_sweep(spec)
    study = optuna.load_study(study_name=spec.study_name, storage=spec.storage)
    assert sorted(t.params["seed"] for t in study.trials) == [0, 1]
    assert all(t.state == TrialState.COMPLETE for t in study.trials)
    dataset = open_dataset(tmp_path / "planks")
    for trial in study.trials:
        folders = {link: spec.model_dir(trial.number, link) for link in ("autoencoder", "icgan")}
        records = {link: json.loads((folder / "train_metrics.json").read_text())
                   for link, folder in folders.items()}
        # the IcGAN started from this trial's autoencoder: its epoch -1 is the autoencoder
        initial = next(h for h in records["icgan"]["history"] if h["epoch"] == INITIAL_EPOCH)
        assert initial["val/deflection_error_vox"] == pytest.approx(
            records["autoencoder"]["best_value"], rel=1e-5)
        assert trial.value == trial.user_attrs["icgan:val/deflection_error_vox"]
        for link, record in records.items():
            setup = trial.user_attrs[f"{link}:setup"]
            assert setup["steps"] == record["steps"] > 0
            assert setup["epochs"] == record["epochs_run"]
            assert setup["dataset_hash"] == dataset.hash and setup["cpu"] == describe_cpu()
            assert 0 <= trial.user_attrs[f"{link}:test/verdict_accuracy"] <= 1
            assert trial.user_attrs[f"{link}:test/chamfer_vox"] >= 0
        assert trial.user_attrs["autoencoder:setup"]["loss"] == "autoencoder"
        assert trial.user_attrs["icgan:setup"]["init_from"] == "autoencoder"
        assert trial.user_attrs["icgan:setup"]["max_epochs"] == 1

    report = json.loads((tmp_path / "reports" / "seeds_bridge.json").read_text())
    assert report["group_by"] == "chain" and set(report["groups"]) == {"autoencoder", "icgan"}
    for link, group in report["groups"].items():
        stat = group["metrics"]["test/deflection_error_vox"]
        values = [t.user_attrs[f"{link}:test/deflection_error_vox"] for t in study.trials]
        assert stat["n"] == 2 and stat["mean"] == pytest.approx(np.mean(values))
        assert stat["std"] == pytest.approx(np.std(values, ddof=1))
    (comparison,) = report["comparisons"]
    # each seed's IcGAN was fine-tuned from that seed's autoencoder: the seeds are paired
    assert (comparison["seeds_a"], comparison["seeds_b"], comparison["paired"]) == (2, 2, True)
    assert all(c["paired"] for c in report["seed_level_comparisons"] if c["p"] is not None)
    markdown = (tmp_path / "reports" / "seeds_bridge.md").read_text()
    setup_block = markdown[markdown.index("## Set-up"):markdown.index("## Results")]
    for field_name in ("model", "profile", "condition", "max_epochs", "steps", "dataset_hash",
                       "cpu"):
        assert f"| {field_name} |" in setup_block
    assert f"`{dataset.hash[:12]}`" in setup_block and describe_cpu() in setup_block
    assert "Seeds: 0, 1; 2 trials. Wall time of the sweep:" in setup_block
    assert "chain=icgan vs chain=autoencoder" in markdown or (
        "chain=autoencoder vs chain=icgan" in markdown)
    assert "95% bootstrap interval" in markdown and "over 2 paired seeds × 4" in markdown
    assert "## Margins: chain = icgan" in markdown
