"""`pip install .` gives `defonet predict` and `defonet route` without the training stack:
the predictor and the CLI import none of the `train` extra's packages (Lightning, Hydra,
MLflow, DVC, Optuna, scikit-fem, ...). Checked by running them with those packages
made unimportable."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import tomllib

from predictor_support import roi_flat, tiny_checkpoint, write_view

ROOT = Path(__file__).resolve().parents[1]
# import names of the distributions in the `train` extra (pyproject.toml)
TRAINING_STACK = ("lightning", "pytorch_lightning", "hydra", "mlflow", "dvc", "optuna",
                  "optuna_integration", "skfem", "rich", "joblib", "threadpoolctl")
DISTRIBUTION_OF = {"lightning": "lightning", "hydra": "hydra-core", "mlflow": "mlflow",
                   "dvc": "dvc", "optuna": "optuna", "optuna_integration": "optuna-integration",
                   "skfem": "scikit-fem", "rich": "rich", "joblib": "joblib",
                   "threadpoolctl": "threadpoolctl"}


def run_without_training_stack(argv: list[str]) -> subprocess.CompletedProcess:
    script = textwrap.dedent(f"""
        import importlib.abc, sys
        BLOCKED = {TRAINING_STACK!r}
        class Absent(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        sys.meta_path.insert(0, Absent())
        from defonet.cli import main
        code = main({argv!r})
        loaded = sorted(n for n in sys.modules if n.split(".")[0] in BLOCKED)
        print("LOADED", loaded, file=sys.stderr)
        sys.exit(code)
    """)
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def test_the_training_stack_is_an_extra_not_a_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"])
    train = " ".join(project["optional-dependencies"]["train"])
    for distribution in DISTRIBUTION_OF.values():
        assert distribution not in core.split() and f"{distribution}>" not in core, distribution
        assert distribution in train, distribution


def test_predict_runs_without_the_training_stack(tmp_path):
    png, camera = write_view(tmp_path)
    checkpoint = tiny_checkpoint(tmp_path / "generator.pt")
    out = tmp_path / "out.json"
    result = run_without_training_stack([
        "predict", "--checkpoint", str(checkpoint), "--depth", str(png), "--camera",
        str(camera), "--material", "plywood", "--payload-kg", "5", "--load-position-m", "0.3",
        "--roi", *map(str, roi_flat()), "--json", str(out)])
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(out.read_text())["verdict"]
    assert "LOADED []" in result.stderr


def test_route_runs_without_the_training_stack(tmp_path):
    out = tmp_path / "route.json"
    result = run_without_training_stack(["route", "--map", str(ROOT / "conf/maps/paper_route.yaml"),
                                         "--payload-kg", "5", "--json", str(out)])
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(out.read_text())["points_m"]


def test_a_model_uri_without_mlflow_is_one_line(tmp_path):
    png, camera = write_view(tmp_path)
    result = run_without_training_stack([
        "predict", "--checkpoint", "models:/defonet-bridge@best", "--depth", str(png),
        "--camera", str(camera), "--material", "plywood", "--payload-kg", "5",
        "--load-position-m", "0.3", "--roi", *map(str, roi_flat())])
    lines = [line for line in result.stderr.splitlines() if not line.startswith("LOADED")]
    assert result.returncode == 2 and len(lines) == 1 and "needs MLflow" in lines[0]
