"""The training config tree: every experiment and option composes; bad values fail in one line
before any work starts."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from defonet.config import compose
from defonet.errors import ConfigError, UserError
from defonet.training import validate_config

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ["bridge", "foam", "generalisation", "planks"]


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_validates(experiment):
    cfg = compose("train", [f"+experiment={experiment}"])
    validate_config(cfg)
    assert cfg.experiment_name == experiment
    # By hand a run folder of its own (the pipeline names models/<name>: dvc.yaml).
    assert re.fullmatch(rf"outputs/{experiment}/\d{{4}}-\d\d-\d\d/\d\d-\d\d-\d\d",
                        cfg.paths.model_dir), cfg.paths.model_dir
    assert cfg.logger.experiment_name == f"defonet-{experiment}"
    assert cfg.model.name == "slim" and cfg.trainer.accelerator == "cpu"  # profile=cpu
    assert cfg.data.path.endswith(experiment)


@pytest.mark.parametrize("options", [
    ["model=paper", "trainer=gpu"],
    ["trainer=ddp"],
    ["loss=autoencoder", "experiment_name=bridge_ae"],
    ["condition=onehot"], ["condition=binary"], ["logger=none"],
    ["model.critic.condition_layer=0"], ["model.critic.condition_layer=4"],
])
def test_options_compose_on_top_of_an_experiment(options):
    cfg = compose("train", ["+experiment=bridge", *options])
    validate_config(cfg)


def test_paper_model_is_the_faithful_size():
    cfg = compose("train", ["model=paper"])
    assert list(cfg.model.generator.channels) == [64, 128, 256, 512]
    assert cfg.model.generator.latent_dim == 5000
    assert cfg.model.generator.downsampling == "maxpool"


def test_slim_model_is_compact_at_half_the_channels_and_the_cpu_default():
    slim = compose("train", ["profile=cpu"]).model
    compact = compose("train", ["profile=cpu", "model=compact"]).model
    assert slim.name == "slim" and compact.name == "compact"
    assert list(slim.generator.channels) == [c // 2 for c in compact.generator.channels]
    others = {k: v for k, v in compact.generator.items() if k != "channels"}
    assert {k: slim.generator[k] for k in others} == others


def test_paper_defaults_for_losses_and_optimiser():
    cfg = compose("train", [])
    assert (cfg.loss.alpha, cfg.loss.beta, cfg.loss.gp_lambda) == (0.85, 0.95, 10.0)
    assert (cfg.optim.lr_initial, cfg.optim.lr, cfg.optim.beta1) == (5e-4, 1e-4, 0.5)
    assert cfg.model.critic.condition_layer == 1  # the paper's "second layer"
    assert compose("train", ["profile=gpu"]).data.batch_size == 8  # the paper's batch


def test_a_hand_run_trains_what_the_pipeline_trains():
    """`python src/train.py +experiment=X` composes the profile the pipeline passes
    (params.yaml `profile`), so the README's default model is the one a user gets by hand."""
    import yaml

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for experiment in ("bridge", "foam", "generalisation"):
        # The same run folders for both (their defaults name the second the config composed in).
        folders = ["run_dir=here", "sweep_dir=there"]
        by_hand = compose("train", [f"+experiment={experiment}", *folders])
        pipeline = compose("train", [f"+experiment={experiment}", f"profile={params['profile']}",
                                     *folders])
        assert by_hand == pipeline
        assert by_hand.model.name == "slim" and by_hand.data.batch_size == 2
        assert by_hand.trainer.accelerator == "cpu"
    gpu = compose("train", ["+experiment=bridge", "profile=gpu"])
    assert gpu.model.name == "paper" and gpu.trainer.accelerator != "cpu"


def test_autoencoder_baseline_keeps_scenario_and_has_its_own_folder():
    cfg = compose("train", ["+experiment=foam", "loss=autoencoder", "experiment_name=foam_ae"])
    assert cfg.loss.beta == 1.0
    assert cfg.paths.model_dir.startswith("outputs/foam_ae/")
    assert cfg.logger.experiment_name == "defonet-foam"
    assert cfg.data.path.endswith("foam")


def test_tracking_uri_defaults_to_sqlite_and_follows_the_environment(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert compose("train", []).logger.tracking_uri == "sqlite:///mlflow.db"
    assert compose("train", []).logger.artifact_location == "mlartifacts"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:////tmp/other.db")
    assert compose("train", []).logger.tracking_uri == "sqlite:////tmp/other.db"


@pytest.mark.parametrize("override, culprit", [
    ("loss.alpha=1.5", "loss.alpha"),
    ("loss.beta=-0.1", "loss.beta"),
    ("loss.gp_lambda=-1", "loss.gp_lambda"),
    ("loss.gp_interpolation=pixel", "loss.gp_interpolation"),
    ("loss.critic_steps=0", "loss.critic_steps"),
    ("loss.tsdf_change_weight=0", "loss.tsdf_change_weight"),
    ("condition.bins=1", "condition.bins"),
    ("model.critic.condition_layer=7", "condition_layer"),
    ("condition.kind=gray", "condition.kind"),
    ("model.generator.downsampling=avgpool", "model.downsampling"),
    ("model.resolution=40", "divisible"),
    ("optim.lr=0", "optim.lr"),
    ("optim.critic_lr=-1", "optim.critic_lr"),
    ("optim.lr_gamma=1.5", "optim.lr_gamma"),
    ("optim.lr_anneal_fraction=2", "optim.lr_anneal_fraction"),
    ("data.batch_size=0", "data.batch_size"),
    ("monitor.mode=lowest", "monitor.mode"),
    ("monitor.metric=train/iou", "monitor.metric"),
    # a spec key missing, unknown or mistyped (the YAML is the one home of each default)
    ("~loss.tsdf_band_weight", "loss: missing key(s) ['tsdf_band_weight']"),
    ("~model.generator.decoder_condition", "model.generator: missing key(s) ['decoder_condition']"),
    ("++loss.tsdf_band_wieght=3", "loss: unknown key(s) ['tsdf_band_wieght']"),
    ("loss.critic_steps=1.5", "loss.critic_steps=1.5 is not an integer"),
    ("model.generator.tsdf_head=3", "model.generator.tsdf_head=3 is not true or false"),
    ("optim.critic_lr=fast", "optim.critic_lr='fast' is not a number"),
    ("calibration.alpha=1.5", "calibration.alpha=1.5 must lie in (0, 1)"),
    ("calibration.split=test", "calibration.split='test' must be a held-out split other than"),
    ("calibration.split=train", "calibration.split='train' is the training split"),
    ("calibration.score=vibes", "calibration.score='vibes' is not one of"),
])
def test_bad_values_fail_in_one_line_naming_the_culprit(override, culprit):
    cfg = compose("train", ["+experiment=bridge", override])
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    assert culprit in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("overrides", [["model=huge"], ["+experiment=moon"], ["trainer.nope"]])
def test_unknown_options_are_one_line_config_errors(overrides):
    with pytest.raises(ConfigError) as info:
        compose("train", overrides)
    assert "\n" not in str(info.value)


def test_entry_script_reports_one_line_and_exit_code_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "src" / "train.py"), "+experiment=bridge", "loss.beta=2"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "loss.beta" in lines[0] and "Traceback" not in proc.stderr


def test_missing_dataset_is_a_user_error(tmp_path):
    from defonet.training import train

    cfg = compose("train", ["+experiment=bridge", f"data.path={tmp_path / 'none'}", "logger=none",
                            f"paths.model_dir={tmp_path / 'm'}"])
    with pytest.raises(UserError, match="dataset not found"):
        train(cfg)


def _yaml_options(group: str) -> list[str]:
    return sorted(p.stem for p in (ROOT / "conf" / group).glob("*.yaml"))


def _spec_builders():
    from omegaconf import OmegaConf

    from defonet.models.critic import CriticSpec
    from defonet.models.generator import GeneratorSpec
    from defonet.models.settings import LossSpec, OptimSpec, TrainerSpec

    def plain(node):
        return OmegaConf.to_container(node, resolve=True)

    return {
        "model": [(GeneratorSpec, lambda c: GeneratorSpec.from_config(plain(c.model), 3),
                   lambda c: {**plain(c.model.generator), "resolution": c.model.resolution}),
                  (CriticSpec, lambda c: CriticSpec.from_config(plain(c.model), 3, 2),
                   lambda c: {**plain(c.model.critic), "resolution": c.model.resolution})],
        "loss": [(LossSpec, lambda c: LossSpec.from_config(plain(c.loss)), lambda c: plain(c.loss))],
        "optim": [(OptimSpec, lambda c: OptimSpec.from_config(plain(c.optim)),
                   lambda c: plain(c.optim))],
        "trainer": [(TrainerSpec, lambda c: TrainerSpec.from_config(plain(c.trainer)),
                     lambda c: plain(c.trainer))],
    }


@pytest.mark.parametrize("group, option", [(g, o) for g in ("model", "loss", "optim", "trainer")
                                           for o in _yaml_options(g)])
def test_every_spec_equals_its_yaml_and_holds_no_default_of_its_own(group, option):
    """The YAML is the one home of each default: a spec built from any group option carries
    exactly the YAML's values, and the spec class has no Python default that could disagree
    (as `decoder_condition` once did: true in the YAML, false in the dataclass)."""
    import dataclasses

    cfg = compose("train", [f"{group}={option}"])
    for spec_class, build, yaml_values in _spec_builders()[group]:
        spec = dataclasses.asdict(build(cfg))
        expected = yaml_values(cfg)
        assert {k: spec[k] for k in expected} == {
            k: tuple(v) if isinstance(v, list) else v for k, v in expected.items()}
        assert set(expected) | {"condition_dim", "in_channels"} >= set(spec)
        assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                   for f in dataclasses.fields(spec_class)), spec_class.__name__


def test_the_calibration_spec_equals_its_yaml_block():
    import dataclasses

    from omegaconf import OmegaConf

    from defonet.models.settings import CalibrationSpec

    cfg = compose("train", ["+experiment=bridge"])
    block = OmegaConf.to_container(cfg.calibration, resolve=True)
    assert dataclasses.asdict(CalibrationSpec.from_config(block)) == block
    assert block["split"] == cfg.data.val_split  # the validation split, by interpolation
    assert all(f.default is dataclasses.MISSING for f in dataclasses.fields(CalibrationSpec))


@pytest.mark.parametrize("option", [p.stem for p in sorted((ROOT / "conf" / "sweep").glob("*.yaml"))
                                    if p.stem != "base"])
def test_every_sweep_spec_equals_its_yaml_and_holds_no_default_of_its_own(option):
    """conf/sweep/base.yaml is the one home of the sweep settings' defaults (the heartbeat and the
    pruner's start-up trials once lived in the dataclasses too, and the pruner's disagreed)."""
    import dataclasses

    from omegaconf import OmegaConf

    from defonet.sweeps.spec import PrunerSpec, ReportSpec, SweepSpec, sweep_spec_from_config

    block = OmegaConf.to_container(compose("sweep", [f"sweep={option}"]).sweep, resolve=True)
    spec = sweep_spec_from_config(block)
    built = dataclasses.asdict(spec)
    for key, value in block.items():
        if key == "params":
            assert [p.name for p in spec.params] == list(value)
        elif key == "train_overrides":
            assert built[key] == tuple(value)
        elif key == "chain":
            assert built[key] == tuple((link, tuple(o)) for link, o in value.items())
        elif key == "report" and value is not None:
            assert built[key] == {**value, "metrics": tuple(value["metrics"])}
        else:
            assert built[key] == value, key
    assert set(built) == set(block)
    for spec_class in (SweepSpec, PrunerSpec, ReportSpec):
        assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                   for f in dataclasses.fields(spec_class)), spec_class.__name__


@pytest.mark.parametrize("override, culprit", [
    ("~sweep.grace_period_s", "sweep: missing key(s) ['grace_period_s']"),
    ("~sweep.pruner.n_startup_trials", "sweep.pruner: missing key(s) ['n_startup_trials']"),
    ("sweep.heartbeat_interval_s=fast", "sweep.heartbeat_interval_s='fast' is not an integer"),
])
def test_a_missing_or_mistyped_sweep_key_is_one_line(override, culprit):
    from defonet.sweeps.spec import sweep_spec_from_config

    with pytest.raises(ConfigError) as error:
        sweep_spec_from_config(compose("sweep", ["sweep=tiny", override]).sweep)
    assert culprit in str(error.value)


def test_the_progress_bar_shows_on_a_terminal_only(monkeypatch):
    import io

    from defonet.training import _progress_bar

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert _progress_bar("auto") is False  # a log file keeps the one line per epoch
    monkeypatch.setattr("sys.stderr", Terminal())
    assert _progress_bar("auto") is True and _progress_bar(False) is False
    assert compose("train", []).trainer.enable_progress_bar == "auto"
    with pytest.raises(ConfigError, match="enable_progress_bar"):
        _progress_bar("sometimes")


@pytest.mark.parametrize("source", _yaml_options("source"))
def test_importer_options_equal_their_yaml(source):
    import dataclasses

    from omegaconf import OmegaConf

    from defonet.data.importers.comsol import ComsolOptions
    from defonet.data.importers.physnet import PhysNetOptions

    options_class = {"comsol": ComsolOptions, "tfrecord": PhysNetOptions}[source]
    node = compose("import_dataset", [f"source={source}", "path=-", "out=-"]).source
    built = dataclasses.asdict(options_class.from_config(node))
    yaml_values = {k: v for k, v in OmegaConf.to_container(node).items()
                   if k not in options_class.NOT_OPTIONS}
    assert {k: built[k] for k in yaml_values} == {
        k: tuple(v) if isinstance(v, list) else v for k, v in yaml_values.items()}
    # Only what no YAML sets (the shard size) keeps a Python default.
    defaulted = {f.name for f in dataclasses.fields(options_class)
                 if f.default is not dataclasses.MISSING}
    assert defaulted == {"samples_per_shard"}
