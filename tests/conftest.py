"""Shared test fixtures. Tests run on tiny grids so the suite fits CI's budget on 2 cores."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Tests must never touch the project's own tracking stores.
os.environ.setdefault("MLFLOW_TRACKING_URI", "sqlite:///:memory:")
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")

ROOT = Path(__file__).resolve().parents[1]
#: What defonet, MLflow, Optuna, Hydra and Lightning write into the working folder by default
#: (MLflow puts the artifacts of an experiment made without a location in ./mlruns).
PROJECT_OUTPUTS = ("mlruns", "mlartifacts", "mlflow.db", "optuna.db", "outputs", "multirun",
                   "lightning_logs")


@pytest.fixture(scope="session", autouse=True)
def the_project_folder_stays_untouched():
    """Every test writes under its own tmp folder: a store or artifact folder that appears in
    the project during the run fails the session, naming it."""
    before = {name for name in PROJECT_OUTPUTS if (ROOT / name).exists()}
    yield
    appeared = sorted(n for n in PROJECT_OUTPUTS if (ROOT / n).exists() and n not in before)
    if appeared:
        pytest.fail(f"the tests wrote {appeared} into the project folder {ROOT}; "
                    "give each store and artifact location a tmp_path", pytrace=False)


@pytest.fixture(scope="session", autouse=True)
def precision_cache_in_the_session_folder(tmp_path_factory):
    """`--precision auto` keeps its measured choice in the user's cache folder: tests (and the
    commands they start, which inherit the environment) keep theirs in pytest's own folder."""
    previous = os.environ.get("DEFONET_CACHE_DIR")
    os.environ["DEFONET_CACHE_DIR"] = str(tmp_path_factory.mktemp("defonet-cache"))
    yield
    if previous is None:
        os.environ.pop("DEFONET_CACHE_DIR", None)
    else:
        os.environ["DEFONET_CACHE_DIR"] = previous


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)


# The modules that take longest (measured with --durations), started first: with two workers
# and one module per worker at a time, a long module started last would run alone at the end.
LONGEST_FIRST = ("test_pipeline_e2e.py", "test_physics_contact.py", "test_bad_input_catalogue.py",
                 "test_scale_ddp.py", "test_reliability_kill_resume.py", "test_simulate.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order kept within
