"""Every training the pipeline runs trains a fixed budget: no stage of dvc.yaml or
sweeps/dvc.yaml resolves a wall-clock cap, so what a model learns is a function of its inputs,
not of how fast the CPU was that minute. Each stage's command is composed the way DVC runs it:
params.yaml's values substituted, then the entry script's overrides composed with Hydra."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import yaml

from defonet.config import compose

REPO = Path(__file__).resolve().parents[1]
PARAMS = yaml.safe_load((REPO / "params.yaml").read_text())


def _lookup(expression: str, scope: dict):
    value = scope
    for part in expression.split("."):
        value = value[part]
    return value


def _render(template: str, scope: dict) -> str:
    """DVC's `${...}` interpolation for the values our stages use."""
    return re.sub(r"\$\{([^}]+)\}", lambda m: str(_lookup(m.group(1), scope)), template)


def _stage_commands(dvc_file: Path) -> list[tuple[str, str]]:
    """(stage name, command) for every stage, a foreach expanded over its items (whose own
    values may interpolate params.yaml, the file sweeps/dvc.yaml reads as its `vars`)."""
    stages = yaml.safe_load(dvc_file.read_text())["stages"]
    out = []
    for name, stage in stages.items():
        if "foreach" not in stage:
            out.append((name, _render(stage["cmd"], PARAMS)))
            continue
        items = stage["foreach"]
        if isinstance(items, str):
            items = _lookup(items.strip("${}"), PARAMS)
        pairs = items.items() if isinstance(items, dict) else ((item, item) for item in items)
        for key, item in pairs:
            if isinstance(item, dict):
                item = {k: _render(v, PARAMS) if isinstance(v, str) else v
                        for k, v in item.items()}
            scope = {**PARAMS, "key": key, "item": item}
            out.append((f"{name}@{key}", _render(stage["do"]["cmd"], scope)))
    return out


def _overrides(command: str, script: str) -> list[str]:
    words = shlex.split(command)
    return words[words.index(script) + 1:]


TRAININGS = [(name, cmd) for name, cmd in _stage_commands(REPO / "dvc.yaml")
             if "src/train.py" in cmd]
SWEEPS = [(name, cmd) for name, cmd in _stage_commands(REPO / "sweeps" / "dvc.yaml")
          if "src/sweep.py" in cmd]


def test_the_pipeline_trains_all_six_models():
    names = {name.split("@")[1] for name, _ in TRAININGS}
    assert {"bridge", "bridge_ae", "foam", "foam_ae", "generalisation",
            "generalisation_ae"} <= names


@pytest.mark.parametrize("name, command", TRAININGS, ids=[n for n, _ in TRAININGS])
def test_no_pipeline_training_is_capped_by_the_wall_clock(name, command):
    cfg = compose("train", _overrides(command, "src/train.py"))
    assert cfg.trainer.max_time is None, f"{name} stops on trainer.max_time={cfg.trainer.max_time}"
    group, key = ("autoencoders" if name.startswith("train_autoencoder") else "experiments",
                  name.split("@")[1])
    assert cfg.trainer.max_epochs == PARAMS[group][key]["max_epochs"] > 0


@pytest.mark.parametrize("name, command", SWEEPS, ids=[n for n, _ in SWEEPS])
def test_no_sweep_trial_is_capped_by_the_wall_clock(name, command):
    from defonet.sweeps import sweep_from_overrides
    from defonet.sweeps.runner import compose_train

    spec, _ = sweep_from_overrides(_overrides(command, "src/sweep.py"))
    cfg = compose_train(spec, [])
    assert cfg.trainer.max_time is None, f"{name}: trials stop on trainer.max_time"
    assert cfg.trainer.max_epochs > 0


def test_every_icgan_is_fine_tuned_from_its_scenarios_autoencoder():
    for name, command in TRAININGS:
        if not name.startswith("train@"):
            continue
        key = name.split("@")[1]
        cfg = compose("train", _overrides(command, "src/train.py"))
        start = PARAMS["experiments"][key]["init_from"]
        assert start in PARAMS["autoencoders"], f"{key} starts from {start}, not trained here"
        assert cfg.init_from == f"models/{start}/generator.pt"
        assert PARAMS["autoencoders"][start]["experiment"] == PARAMS["experiments"][key][
            "experiment"]


@pytest.mark.parametrize("dvc_file", ["dvc.yaml", "sweeps/dvc.yaml"])
def test_no_stage_command_holds_a_double_space(dvc_file):
    # dvc.lock wraps long commands at spaces, and a wrap at a double space reads back as one:
    # the stage then shows "changed command" forever. An empty `${item.overrides}` belongs at
    # the end of a command, never between two words.
    for name, command in _stage_commands(REPO / dvc_file):
        assert "  " not in command.strip(), f"{name}: {command!r}"


#: What may differ between a sweep's training and the pipeline's: names, folders, logging.
RUN_PLUMBING = ("experiment_name", "paths", "logger", "run_dir", "sweep_dir", "overwrite",
                "init_from", "seed")


def _learning_config(cfg) -> dict:
    from omegaconf import OmegaConf

    raw = OmegaConf.to_container(cfg, resolve=False)
    return {k: v for k, v in raw.items() if k not in RUN_PLUMBING}


def _pipeline_config(stage: str):
    command = dict(TRAININGS)[stage]
    return compose("train", _overrides(command, "src/train.py"))


@pytest.mark.parametrize("experiment", ["bridge", "foam", "generalisation"])
def test_a_seed_set_trains_exactly_the_pipelines_autoencoder_and_icgan(experiment):
    """Each link of the seed set, as sweeps/dvc.yaml runs it, composes the config its pipeline
    stage trains (same model, loss, schedule, epochs, data: foam's autoencoder and the
    generalisation IcGAN train budgets of their own), so the seed set measures the pipeline's
    own models; the IcGAN
    link starts from the autoencoder link as the pipeline's IcGAN starts from its autoencoder."""
    from defonet.sweeps import sweep_from_overrides
    from defonet.sweeps.runner import compose_train

    command = dict(SWEEPS)[f"seeds@{experiment}"]
    spec, _ = sweep_from_overrides(_overrides(command, "src/sweep.py"))
    assert spec.experiment == experiment
    links = dict(spec.chain)
    autoencoder = next(k for k, v in PARAMS["autoencoders"].items()
                       if v["experiment"] == experiment)
    icgan = next(k for k, v in PARAMS["experiments"].items()
                 if v["experiment"] == experiment and v["init_from"] == autoencoder)
    for link, stage in (("autoencoder", f"train_autoencoder@{autoencoder}"),
                        ("icgan", f"train@{icgan}")):
        swept = compose_train(spec, list(links[link]) + ["seed=3"])
        assert _learning_config(swept) == _learning_config(_pipeline_config(stage)), link
        assert swept.seed == 3
    assert list(links) == ["autoencoder", "icgan"]


@pytest.mark.parametrize("option", ["condition_layer_ablation", "beta_ablation"])
def test_the_bridge_ablations_train_the_pipelines_bridge_fine_tune(option):
    """A trial of the condition-layer or beta ablation at its parameter's pipeline value is
    the pipeline's bridge IcGAN: the same fine-tune of models/bridge_ae, the same budget; only
    its export is the best trained epoch (monitor.initial_margin null), not the autoencoder."""
    from defonet.sweeps import sweep_from_overrides
    from defonet.sweeps.runner import compose_train

    spec, _ = sweep_from_overrides([f"sweep={option}"])
    pipeline = _pipeline_config("train@bridge")
    swept = compose_train(spec, [])
    assert swept.init_from == pipeline.init_from == "models/bridge_ae/generator.pt"
    assert swept.monitor.initial_margin is None and pipeline.monitor.initial_margin == 0.05
    swept.monitor.initial_margin = pipeline.monitor.initial_margin
    assert _learning_config(swept) == _learning_config(pipeline)
