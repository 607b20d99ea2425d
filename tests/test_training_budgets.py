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
    """(stage name, command) for every stage, a foreach expanded over its items."""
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
