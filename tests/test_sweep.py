"""Optuna sweeps logged to MLflow: TPE with pruning, failures, resume, the condition-layer ablation.

Trials run a real (tiny) Lightning fit through `sweep_support.fake_train`, which has the
contract's `train` signature and a known error bowl, so outcomes are predictable."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from defonet.errors import ConfigError, UserError
from defonet.sweeps import run_sweep, sweep_from_overrides
from defonet.training import lightning_checkpoints
from sweep_support import FAKE_TRAIN_FN, fake_error, fresh_tracking_uri, write_fake_conf

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def stores(tmp_path):
    tracking_uri = fresh_tracking_uri(tmp_path)
    return {
        "tracking_uri": tracking_uri,
        "storage": f"sqlite:///{tmp_path / 'optuna.db'}",
        "conf": write_fake_conf(tmp_path, tracking_uri),
        "out": tmp_path / "out",
        "reports": tmp_path / "reports",
    }


def sweep_overrides(stores, sweep="tiny", **settings) -> list[str]:
    values = {
        "storage": stores["storage"], "train_conf_dir": str(stores["conf"]),
        "train_fn": FAKE_TRAIN_FN, "output_dir": str(stores["out"]), "train_overrides": "[]",
        "experiment": "null", "heartbeat_interval_s": 5, "grace_period_s": 10,
    }
    values.update(settings)
    return [f"sweep={sweep}"] + [f"sweep.{k}={v}" for k, v in values.items()]


def children_of(client, parent_id):
    parent = client.get_run(parent_id)
    runs = client.search_runs([parent.info.experiment_id],
                              filter_string=f"tags.mlflow.parentRunId = '{parent_id}'")
    return {int(r.data.tags["optuna.trial_number"]): r for r in runs}


def test_tpe_sweep_logs_one_parent_and_a_child_per_trial_and_resumes(stores, capsys):
    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=3))
    first = run_sweep(spec)
    # One progress line per trial: number, outcome, best so far, count and time left.
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("sweep ")]
    assert [line.split(" trial ")[1].split()[0] for line in lines] == ["0", "1", "2"]
    assert "1/3 trials · ETA" in lines[0] and "best " in lines[0]
    assert lines[-1].endswith("3/3 trials · done")
    client = MlflowClient(stores["tracking_uri"])
    parent = client.get_run(first.parent_run_id)
    assert parent.data.tags["defonet.role"] == "study" and parent.info.status == "FINISHED"
    assert parent.data.tags["optuna.study_name"] == "tiny"

    study = optuna.load_study(study_name="tiny", storage=stores["storage"])
    assert len(study.trials) == 3 and first.ran_here == [0, 1, 2]
    children = children_of(client, first.parent_run_id)
    assert sorted(children) == [0, 1, 2]
    for trial in study.trials:
        run = children[trial.number]
        assert run.info.status != "RUNNING"
        assert run.data.tags["optuna.state"] == trial.state.name
        assert float(run.data.params["optuna.alpha"]) == pytest.approx(trial.params["alpha"])
        if trial.state == TrialState.COMPLETE:
            curve = client.get_metric_history(run.info.run_id, "val/deflection_error_vox")
            # one point per epoch, falling, ending at the trial's objective
            values = [m.value for m in sorted(curve, key=lambda m: m.step)]
            assert len(values) == 3 and values == sorted(values, reverse=True)
            assert values[-1] == pytest.approx(trial.value)

    complete = [t for t in study.trials if t.state == TrialState.COMPLETE]
    best = min(complete, key=lambda t: t.value)
    assert first.best_trial_number == best.number
    assert first.best_value == pytest.approx(fake_error(best.params["alpha"], 1, 0, 2))
    # the best trial's composed config, on disk and on the parent run
    text = first.best_config_path.read_text()
    assert f"alpha: {best.params['alpha']}" in text
    artifacts = [a.path for a in client.list_artifacts(first.parent_run_id)]
    assert "best_config.yaml" in artifacts

    # rerunning with a larger budget resumes the same study and parent run
    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=5))
    second = run_sweep(spec)
    assert second.parent_run_id == first.parent_run_id
    assert second.ran_here == [3, 4]
    study = optuna.load_study(study_name="tiny", storage=stores["storage"])
    assert [t.number for t in study.trials] == [0, 1, 2, 3, 4]
    assert sorted(children_of(client, first.parent_run_id)) == [0, 1, 2, 3, 4]
    # and a finished study does nothing more
    assert run_sweep(spec).ran_here == []


def test_pruned_and_failed_trials_are_recorded_not_left_running(stores):
    study = optuna.create_study(study_name="tiny", storage=stores["storage"])
    for alpha in (0.7, 0.99, 0.15):  # good; worse than the median at epoch 0; diverges
        study.enqueue_trial({"alpha": alpha, "lr": 1e-3})
    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=3))
    result = run_sweep(spec)
    study = optuna.load_study(study_name="tiny", storage=stores["storage"])
    states = [t.state for t in study.trials]
    assert states == [TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL]
    assert (result.n_complete, result.n_pruned, result.n_failed) == (1, 1, 1)
    assert "fake divergence" in study.trials[2].user_attrs["error"]
    assert study.trials[1].last_step == 0  # stopped after its first validation

    runs = children_of(MlflowClient(stores["tracking_uri"]), result.parent_run_id)
    assert [runs[i].info.status for i in range(3)] == ["FINISHED", "KILLED", "FAILED"]
    assert [runs[i].data.tags["optuna.state"] for i in range(3)] == ["COMPLETE", "PRUNED", "FAIL"]
    assert "fake divergence" in runs[2].data.tags["optuna.error"]
    # A finished trial (complete or pruned) drops its Lightning checkpoints, keeping its model;
    # a failed one keeps them for whoever looks into the failure.
    kept = [[p.is_file() for p in lightning_checkpoints(spec.trial_dir(n))] for n in range(3)]
    assert kept == [[False, False], [False, False], [True, True]]
    assert not (spec.trial_dir(0) / "lightning").exists()
    assert (spec.trial_dir(0) / "generator.pt").is_file()


def test_keep_checkpoints_keeps_a_finished_trials_lightning_checkpoints(stores):
    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=1, keep_checkpoints="true"))
    run_sweep(spec)
    assert all(p.is_file() for p in lightning_checkpoints(spec.trial_dir(0)))


def test_seeded_tpe_repeats_its_suggestions(stores, tmp_path):
    params = []
    for name in ("a", "b"):
        spec, _ = sweep_from_overrides(sweep_overrides(
            stores, n_trials=2, study_name=name, storage=f"sqlite:///{tmp_path / name}.db",
            train_overrides="['trainer.max_epochs=1']"))
        run_sweep(spec)
        study = optuna.load_study(study_name=name, storage=f"sqlite:///{tmp_path / name}.db")
        params.append([t.params for t in study.trials])
    assert params[0] == params[1] and params[0][0] != params[0][1]


def test_condition_layer_ablation_covers_the_grid_and_reports_the_winner(stores, tmp_path):
    history = tmp_path / "earlier.md"
    history.write_text("## Earlier run: one epoch\n\n| layer | error |\n")
    spec, _ = sweep_from_overrides(sweep_overrides(
        stores, sweep="condition_layer_ablation", train_overrides="['trainer.max_epochs=1']",
        evaluate_fn="sweep_support:fake_test_metrics",
        **{"report.dir": str(stores["reports"]), "report.history": str(history)}))
    result = run_sweep(spec)
    study = optuna.load_study(study_name=spec.study_name, storage=stores["storage"])
    cells = sorted((t.params["condition_layer"], t.params["seed"]) for t in study.trials)
    # every valid layer of a 2-conv critic (0, 1, 2) × seeds 0..2, each once
    assert cells == [(layer, seed) for layer in (0, 1, 2) for seed in (0, 1, 2)]
    assert all(t.state == TrialState.COMPLETE for t in study.trials)

    report = json.loads((stores["reports"] / "ablation_condition_layer.json").read_text())
    assert report["winner"] == "1" == result.report["winner"]
    for layer in ("0", "1", "2"):
        expected = [fake_error(0.5, int(layer), seed, 0) for seed in (0, 1, 2)]
        stat = report["groups"][layer]["metrics"]["val/deflection_error_vox"]
        assert stat["n"] == 3
        assert stat["mean"] == pytest.approx(np.mean(expected))
        assert stat["std"] == pytest.approx(np.std(expected, ddof=1))
        test_stat = report["groups"][layer]["metrics"]["test/deflection_error_vox"]
        assert test_stat["mean"] == pytest.approx(np.mean(expected) / 2 * (1 + 1 / 11) + 0.05)
    # the bowl's layers 0 and 2 trail layer 1 by 0.6 (×2 at epoch 0), more than seeds spread
    assert report["runner_up"] in ("0", "2") and report["within_spread"] is False
    assert report["margin_to_runner_up"] == pytest.approx(0.6)
    markdown = (stores["reports"] / "ablation_condition_layer.md").read_text()
    assert "1 **(winner)**" in markdown and "±" in markdown
    # it opens with its set-up and ends with the earlier run it is set against
    assert markdown.index("## Set-up") < markdown.index("## Results")
    assert "Seeds: 0, 1, 2; 9 trials." in markdown
    assert markdown.rstrip().endswith("## Earlier run: one epoch\n\n| layer | error |")
    png = (stores["reports"] / "ablation_condition_layer.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"

    client = MlflowClient(stores["tracking_uri"])
    parent = client.get_run(result.parent_run_id)
    artifacts = {a.path for a in client.list_artifacts(result.parent_run_id)}
    assert {"ablation_condition_layer.json", "ablation_condition_layer.md",
            "ablation_condition_layer.png", "best_config.yaml"} <= artifacts
    assert parent.data.tags["ablation.winner.condition_layer"] == "1"
    assert math.isclose(parent.data.metrics["ablation/1/val_deflection_error_vox_mean"],
                        report["groups"]["1"]["metrics"]["val/deflection_error_vox"]["mean"])


def test_an_ablation_over_list_values_reports_them_under_keys_mlflow_accepts(stores):
    """A searched list (`model.critic.channels=[4,8]`) groups the report by its text, and the
    parent run's metrics carry it as `4-8`: MLflow refuses brackets and commas in a key, which
    once failed a finished 10-training study at its last step."""
    choices = "['[4,8]','[8,8]']"
    spec, _ = sweep_from_overrides(sweep_overrides(
        stores, sweep="condition_layer_ablation", train_overrides="['trainer.max_epochs=1']",
        evaluate_fn="sweep_support:fake_test_metrics", **{"report.dir": str(stores["reports"])},
        **{"report.group_by": "channels", "params.seed.choices": "[0,1]"})
        + ["~sweep.params.condition_layer",
           f"+sweep.params.channels={{type:categorical,choices:{choices},"
           "override:model.critic.channels}"])
    result = run_sweep(spec)
    assert set(result.report["groups"]) == {"[4,8]", "[8,8]"}
    client = MlflowClient(stores["tracking_uri"])
    metrics = client.get_run(result.parent_run_id).data.metrics
    for key, group in result.report["groups"].items():
        stat = group["metrics"]["val/deflection_error_vox"]
        assert stat["n"] == 2
        name = "ablation/" + key.strip("[]").replace(",", "-") + "/val_deflection_error_vox_mean"
        assert math.isclose(metrics[name], stat["mean"])


def test_key_part_keeps_what_mlflow_accepts_and_replaces_the_rest():
    from defonet.tracking.studies import key_part

    assert key_part(1) == "1" and key_part("0.95") == "0.95" and key_part("a b:c/d_e-f") == "a b:c/d_e-f"
    assert key_part("[8,16,32,64]") == "8-16-32-64"
    assert key_part("beta=0.9") == "beta-0.9" and key_part("(1, 2)") == "1- 2"
    assert key_part("[]") == "-"


def test_a_resumed_grid_sweep_runs_every_cell_once(stores):
    """A grid sweep stopped after one trial and resumed by a new process (or a second worker)
    covers the grid exactly: the cells the study stores by index mean the same cells to every
    worker and resumption (they once did not: one cell ran twice, another never)."""
    def resumed(**settings):
        spec, _ = sweep_from_overrides(sweep_overrides(
            stores, sweep="condition_layer_ablation", train_overrides="['trainer.max_epochs=1']",
            evaluate_fn="sweep_support:fake_test_metrics", **{"report.dir": str(stores["reports"])},
            **settings))
        return spec

    run_sweep(resumed(n_trials=1))
    run_sweep(resumed(n_trials=4), worker=1)  # another worker, another resumption
    spec = resumed()
    run_sweep(spec)
    study = optuna.load_study(study_name=spec.study_name, storage=stores["storage"])
    cells = sorted((t.params["condition_layer"], t.params["seed"]) for t in study.trials
                   if t.state == TrialState.COMPLETE)
    assert cells == [(layer, seed) for layer in (0, 1, 2) for seed in (0, 1, 2)]


@pytest.mark.parametrize("option, group_by, values", [
    ("condition_layer_ablation", "condition_layer", None),
    ("beta_ablation", "beta", (0.9, 0.95, 0.99, 1.0)),
])
def test_ablation_specs_sweep_their_parameter_over_three_seeds_at_equal_epochs(option, group_by,
                                                                              values):
    """The shipped ablations validate and sweep their parameter × seeds 0..2 on a grid without
    pruning, every trial the same fixed number of epochs (tests/test_training_budgets.py checks
    that it is the pipeline's bridge fine-tune), and keep their earlier run as history."""
    spec, _ = sweep_from_overrides([f"sweep={option}"])
    params = {p.name: p for p in spec.params}
    assert set(params) == {group_by, "seed"} and params["seed"].choices == (0, 1, 2)
    assert spec.sampler == "grid" and spec.pruner.kind == "none" and spec.test_metrics
    assert spec.report.group_by == group_by and spec.experiment == "bridge" and not spec.chain
    assert "trainer.max_time=null" in spec.train_overrides
    assert Path(spec.report.history).is_file()
    if values is not None:
        assert params["beta"].choices == values and params["beta"].override == "loss.beta"


@pytest.mark.parametrize("experiment", ["bridge", "foam", "generalisation"])
def test_the_seed_set_trains_the_pipelines_two_models_over_five_seeds(experiment):
    """A seed set is one trial per seed, each the autoencoder then the IcGAN fine-tuned from
    it, grouped by link; its report is named after the experiment and reads the realism
    measures, the intervals and the verdicts."""
    spec, _ = sweep_from_overrides(["sweep=seeds", f"sweep.experiment={experiment}"])
    assert [p.name for p in spec.params] == ["seed"]
    assert spec.param("seed").choices == (0, 1, 2, 3, 4)
    assert [link for link, _ in spec.chain] == ["autoencoder", "icgan"]
    assert spec.report.group_by == "chain" and spec.pruner.kind == "none"
    assert spec.study_name == f"seeds-{experiment}" and spec.report.name == f"seeds_{experiment}"
    assert {"test/unseen_iou", "test/surface_ratio", "test/chamfer_vox", "test/coverage",
            "test/interval_width_cm", "test/verdict_accuracy"} <= set(spec.report.metrics)


@pytest.mark.parametrize("change, message", [
    ({"report": {"history": "no/such/file.md"}}, "sweep.report.history=no/such/file.md: no such file"),
    ({"pruner": {"kind": "median"}}, "sweep.chain: a chained trial trains several models"),
    ({"chain": {"autoencoder": "loss=autoencoder"}}, "sweep.chain.autoencoder must be a list"),
    ({"chain": {"a/b": []}}, "sweep.chain: link name 'a/b' must be a plain folder name"),
    ({"report": {"group_by": "beta"}}, "sweep.report.group_by='beta' is not a swept parameter"),
])
def test_a_bad_chain_or_report_setting_is_one_config_error(change, message):
    from omegaconf import OmegaConf

    from defonet.config import compose
    from defonet.sweeps import sweep_spec_from_config

    raw = OmegaConf.to_container(compose("sweep", ["sweep=seeds"]).sweep, resolve=True)
    for key, value in change.items():
        raw[key] = value if key == "chain" else {**raw[key], **value}
    with pytest.raises(ConfigError, match=re.escape(message)):
        sweep_spec_from_config(raw)


def named_widths(choice: str) -> list[int]:
    """The channel list a width choice such as "[4,8,32,64]" names."""
    return [int(c) for c in choice.strip("[]").split(",")]


def test_the_width_ablation_trains_each_width_it_names_at_equal_epochs():
    """Every width choice composes into the train config as that generator (the override
    reaches the model) and every training gets the same epochs."""
    from defonet.models.generator import GeneratorSpec
    from defonet.sweeps import compose_train

    spec, _ = sweep_from_overrides(["sweep=width_ablation"])
    params = {p.name: p for p in spec.params}
    assert set(params) == {"channels", "seed"} and params["seed"].choices == (0, 1, 2, 3, 4)
    assert spec.sampler == "grid" and spec.pruner.kind == "none" and spec.test_metrics
    # converged models: the bridge autoencoder's budget in the pipeline (params.yaml)
    budget = yaml.safe_load((ROOT / "params.yaml").read_text())["autoencoders"]["bridge_ae"]
    assert f"trainer.max_epochs={budget['max_epochs']}" in spec.train_overrides
    assert "loss=autoencoder" in spec.train_overrides
    assert "trainer.max_time=null" in spec.train_overrides
    widths = []
    for choice in params["channels"].choices:
        cfg = compose_train(spec, [params["channels"].override_for(choice)])
        generator = GeneratorSpec.from_config(cfg.model, condition_dim=1)
        widths.append(generator.channels)
        assert list(generator.channels) == named_widths(choice)
    default = GeneratorSpec.from_config(compose_train(spec, []).model, condition_dim=1)
    assert widths[0] == default.channels  # the default model is the reference group
    assert len(set(widths)) == len(widths)


def test_the_distillation_ablation_trains_the_narrow_student_from_the_pipeline_model():
    """Its trials are the width ablation's narrower network learning from the pipeline's bridge
    generator, at the same seeds and epochs, so the two reports line up group for group."""
    from defonet.sweeps import compose_train

    spec, _ = sweep_from_overrides(["sweep=distill_ablation"])
    width, _ = sweep_from_overrides(["sweep=width_ablation"])
    params = {p.name: p for p in spec.params}
    assert set(params) == {"distill_weight", "seed"}
    assert params["seed"].choices == {p.name: p for p in width.params}["seed"].choices
    assert spec.sampler == "grid" and spec.pruner.kind == "none" and spec.test_metrics
    narrow = {p.name: p for p in width.params}["channels"].choices[1]
    cfg = compose_train(spec, [params["distill_weight"].override_for(4.0)])
    assert list(cfg.model.generator.channels) == named_widths(narrow)
    assert cfg.distill.teacher == "models/bridge/generator.pt" and cfg.distill.weight == 4.0
    assert cfg.trainer.max_epochs == compose_train(width, []).trainer.max_epochs
    assert cfg.loss.name == compose_train(width, []).loss.name
    assert cfg.trainer.max_time is None


@pytest.mark.parametrize("override, culprit", [
    ("sweep.sampler=annealing", "sweep.sampler"),
    ("sweep.params.alpha.low=2.0", "sweep.params.alpha"),
    ("sweep.params.alpha.override=loss.nope", "loss.nope"),
    ("sweep.n_trials=0", "sweep.n_trials"),
    ("sweep.storage=nosuchdb://x", "sweep.storage"),
    ("sweep.storage=journal:///no/such/folder/optuna.journal", "does not exist"),
    ("sweep.storage=journal://host/optuna.journal", "a journal is a local file"),
])
def test_bad_sweep_settings_fail_early_naming_the_culprit(stores, override, culprit):
    with pytest.raises(ConfigError, match=culprit.replace(".", r"\.")) as info:
        spec, _ = sweep_from_overrides(sweep_overrides(stores) + [override])
        run_sweep(spec)
    assert "\n" not in str(info.value)
    assert not stores["out"].exists()  # no trial started


def test_a_sweep_whose_every_trial_fails_stops_with_one_line(tmp_path):
    tracking_uri = fresh_tracking_uri(tmp_path)
    conf = write_fake_conf(tmp_path, tracking_uri, fail_below_alpha=2.0)  # every alpha diverges
    stores = {"storage": f"sqlite:///{tmp_path / 'optuna.db'}", "conf": conf, "out": tmp_path / "out"}
    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=10))
    with pytest.raises(UserError, match="3 trials failed in a row.*fake divergence") as info:
        run_sweep(spec)
    assert "\n" not in str(info.value)
    study = optuna.load_study(study_name="tiny", storage=stores["storage"])
    assert [t.state for t in study.trials] == [TrialState.FAIL] * 3
    client = MlflowClient(tracking_uri)
    parent_id = study.user_attrs["mlflow_parent_run_id"]
    assert [r.info.status for r in children_of(client, parent_id).values()] == ["FAILED"] * 3


def test_a_timeout_alone_bounds_the_sweep(stores):
    spec, _ = sweep_from_overrides(sweep_overrides(
        stores, n_trials="null", timeout_s=0.1, train_overrides="['trainer.max_epochs=1']"))
    result = run_sweep(spec)
    # no new trial starts after the timeout: the first trial takes longer than 0.1 s
    assert result.ran_here == [0] and result.n_complete == 1


def test_a_study_trained_by_other_code_is_refused_or_begun_again_never_reused(stores,
                                                                             monkeypatch):
    """The trials of a finished study were trained by code (or on data) that has since
    changed: `resume: check` refuses to report them as this sweep's, `restart` (the DVC
    stages') deletes them and trains every trial again, and the unchanged rerun of a
    restarted study resumes it as usual."""
    from defonet.sweeps import runner

    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=2))
    assert run_sweep(spec).ran_here == [0, 1]
    assert run_sweep(spec).ran_here == []  # the same code and data: the study is done
    inputs = runner.trial_inputs

    def edited(probe):
        return {**inputs(probe), "code_sha256": "0" * 64}

    monkeypatch.setattr(runner, "trial_inputs", edited)
    with pytest.raises(ConfigError, match="started with another inputs.*sweep.resume=restart"):
        run_sweep(spec)
    restart, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=2, resume="restart"))
    again = run_sweep(restart)
    assert again.ran_here == [0, 1]  # trained afresh, not read back
    study = optuna.load_study(study_name="tiny", storage=stores["storage"])
    assert len(study.trials) == 2
    assert study.user_attrs["defonet.signature"]["inputs"]["code_sha256"] == "0" * 64
    assert run_sweep(restart).ran_here == []


def test_the_inputs_a_study_records_are_the_package_sources_and_the_dataset_manifest(tmp_path):
    from omegaconf import OmegaConf

    from defonet.sweeps.runner import trial_inputs

    data = tmp_path / "data"
    data.mkdir()
    (data / "manifest.json").write_text('{"a": 1}')
    probe = OmegaConf.create({"data": {"path": str(data)}})
    first = trial_inputs(probe)
    assert first == trial_inputs(probe) and len(first["code_sha256"]) == 64
    (data / "manifest.json").write_text('{"a": 2}')
    second = trial_inputs(probe)
    assert second["code_sha256"] == first["code_sha256"]
    assert second["dataset_sha256"] != first["dataset_sha256"]
    assert trial_inputs(OmegaConf.create({"data": {"path": str(tmp_path / "none")}}))[
        "dataset_sha256"] is None


def test_a_sweep_with_another_search_space_refuses_to_join_the_study(stores):
    spec, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=1))
    run_sweep(spec)
    # Same study name, but every trial would now train under another fixed override.
    changed, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=2,
                                                      train_overrides="['seed=7']"))
    with pytest.raises(ConfigError, match="started with another train_overrides.*study_name"):
        run_sweep(changed)
    study = optuna.load_study(study_name="tiny", storage=stores["storage"])
    assert len(study.trials) == 1  # nothing joined
    forced, _ = sweep_from_overrides(sweep_overrides(stores, n_trials=2,
                                                     train_overrides="['seed=7']", resume="force"))
    assert run_sweep(forced).ran_here == [1]
