"""Shared test fixtures. Tests run on tiny grids so the suite fits CI's budget on 2 cores."""

from __future__ import annotations

import os

import pytest

# Tests must never touch the project's own tracking stores.
os.environ.setdefault("MLFLOW_TRACKING_URI", "sqlite:///:memory:")
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)
