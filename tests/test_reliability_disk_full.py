"""Disk full during every writer: simulate and import (a dataset), train (checkpoints and the
exported generator), evaluate (a report folder) and predict (its JSON and mesh) rerun over their
own earlier output under a file-size limit — RLIMIT_FSIZE, what `ulimit -f` sets. CPython ignores SIGXFSZ, so a write past the limit
raises EFBIG ("File too large") in the writer, as a full disk raises ENOSPC.

Each must exit non-zero with one line naming the problem (no traceback), leave its previous
output byte-for-byte as it was, and leave no temp file or staging folder behind."""

from __future__ import annotations

import hashlib
import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from defonet.models.checkpoint import load_generator
from factories import process_train_overrides, subprocess_env

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


def entry(script: str, *overrides: str) -> list[str]:
    return [PYTHON, str(ROOT / "src" / script), *overrides]


def run(argv: list[str], cwd: Path, limit_bytes: int | None = None) -> subprocess.CompletedProcess:
    def limit_file_size() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run(argv, cwd=cwd, env=subprocess_env(), capture_output=True, text=True,
                          timeout=600, preexec_fn=limit_file_size if limit_bytes else None)


def tree(path: Path) -> dict[str, str]:
    """Every file under `path` (hidden ones too) → sha256."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


def half_the_largest_file(path: Path) -> int:
    """A limit the writer must hit: it rewrites every file it wrote before, the largest too."""
    return max(p.stat().st_size for p in path.rglob("*") if p.is_file()) // 2


def assert_failed_in_one_line(result: subprocess.CompletedProcess, output: Path) -> None:
    """Exit ≠ 0 and, after any progress lines, one error line naming the output."""
    assert result.returncode != 0, result.stderr[-2000:]
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    assert [line for line in lines if ": error:" in line] == lines[-1:], lines
    assert "File too large" in lines[-1] and str(output) in lines[-1], lines[-1]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A tiny dataset, a model trained on it and its evaluation report, each written once with
    no limit: the outputs that the limited reruns below must not damage."""
    work = tmp_path_factory.mktemp("disk_full")
    steps = [
        entry("simulate.py", "dataset=tiny", "n_samples=6", "dataset.samples_per_shard=2",
              f"out={work / 'ds'}", "progress=false"),
        entry("train.py", *process_train_overrides(work / "ds", work, "trainer.max_epochs=2",
                                                   "logger=none")),
        entry("evaluate.py", *process_train_overrides(work / "ds", work, "logger=none"),
              f"evaluate.out_dir={work / 'report'}",
              f"evaluate.autoencoder_checkpoint={work / 'no_ae.pt'}"),
    ]
    for argv in steps:
        result = run(argv, work)
        assert result.returncode == 0, result.stderr[-3000:]
    return work


def siblings(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith(path.name))


def test_simulate_over_its_dataset_on_a_full_disk_keeps_the_old_dataset(work):
    out = work / "ds"
    before = tree(out)
    result = run(entry("simulate.py", "dataset=tiny", "n_samples=6", "dataset.samples_per_shard=2",
                       f"out={out}", "overwrite=true", "progress=false", "seed=1"),
                 work, half_the_largest_file(out))
    assert_failed_in_one_line(result, out)
    assert tree(out) == before
    assert siblings(out) == ["ds"]  # no staging (`ds.partial-…`) or retired (`ds.old-…`) folder


def test_a_resumed_training_on_a_full_disk_keeps_the_checkpoints_and_the_generator(work):
    model_dir = work / "model"
    before = tree(model_dir)
    result = run(entry("train.py", *process_train_overrides(
        work / "ds", work, "trainer.max_epochs=4", "logger=none", "ckpt_path=last")),
        work, half_the_largest_file(model_dir))
    assert_failed_in_one_line(result, model_dir)
    after = tree(model_dir)
    # The Lightning checkpoints (the largest files) hit the limit: both are as they were.
    for name in ("lightning/last.ckpt", "lightning/best.ckpt"):
        assert after[name] == before[name], name
    # Smaller files the resumed epoch rewrote before that (a better generator.pt, the metrics)
    # are whole new versions, never half-written: each still loads.
    load_generator(model_dir / "generator.pt")
    json.loads((model_dir / "train_metrics.json").read_text())
    assert set(after) == set(before), sorted(set(after) ^ set(before))  # no temp files


def test_evaluate_over_its_report_on_a_full_disk_keeps_the_old_report(work):
    out = work / "report"
    before = tree(out)
    result = run(entry("evaluate.py", *process_train_overrides(work / "ds", work, "logger=none"),
                       f"evaluate.out_dir={out}",
                       f"evaluate.autoencoder_checkpoint={work / 'no_ae.pt'}"),
                 work, half_the_largest_file(out))
    assert_failed_in_one_line(result, out)
    assert tree(out) == before
    assert siblings(out) == ["report"]


def test_predict_over_its_files_on_a_full_disk_keeps_the_old_files(tmp_path):
    from predictor_support import roi_flat, tiny_checkpoint, write_view

    png, camera = write_view(tmp_path)
    argv = [PYTHON, "-m", "defonet.cli", "predict", "--checkpoint",
            str(tiny_checkpoint(tmp_path / "generator.pt")), "--depth", str(png), "--camera",
            str(camera), "--material", "plywood", "--payload-kg", "5", "--load-position-m", "0.3",
            "--roi", *map(str, roi_flat()), "--json", str(tmp_path / "out" / "result.json"),
            "--mesh", str(tmp_path / "out" / "surface.ply")]
    first = run(argv, tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    out = tmp_path / "out"
    before = tree(out)
    result = run(argv, tmp_path, half_the_largest_file(out))
    assert_failed_in_one_line(result, out)
    assert tree(out) == before  # no temp sibling either


def test_import_over_its_dataset_on_a_full_disk_keeps_the_old_dataset(tmp_path):
    from test_import_comsol import plank, write_csv, write_export

    export = write_export(tmp_path / "sweep.txt", [plank(0)] + [plank(1 + k % 3) for k in range(6)])
    conditions = write_csv(tmp_path / "sweep.csv", [
        {"name": f"f{k}", "split": ("train", "val", "test")[k % 3], "force_n": 10.0 * (k + 1),
         "material": "plywood"} for k in range(6)])
    out = tmp_path / "ds"
    argv = entry("import_dataset.py", "source=comsol", f"path={export}",
                 f"source.conditions={conditions}", "source.expect_resolution=null",
                 "source.undeformed_column=0", f"out={out}", "overwrite=true")
    first = run(argv, tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    before = tree(out)
    result = run(argv, tmp_path, half_the_largest_file(out))
    assert_failed_in_one_line(result, out)
    assert tree(out) == before
    assert siblings(out) == ["ds"]
