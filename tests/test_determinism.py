"""Determinism: the same config and seed give a byte-identical dataset (serial in this process or
parallel with joblib in another), and two deterministic CPU trainings in two fresh processes
give identical metrics and identical generator weights."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

from factories import make_dataset, process_train_overrides, subprocess_env

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
#: Wall-clock figures that legitimately differ between two identical runs.
TIMING_KEYS = {"train_seconds", "samples_per_s", "train/samples_per_s"}


def folder_digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def tiny_dataset_cfg(n_samples: int = 6) -> dict:
    from defonet.config import compose

    cfg = compose("simulate", ["dataset=tiny", f"n_samples={n_samples}"])
    from omegaconf import OmegaConf

    dataset_cfg = OmegaConf.to_container(cfg.dataset, resolve=True)
    dataset_cfg["n_samples"] = n_samples
    return dataset_cfg


def test_same_seed_gives_a_byte_identical_dataset_serial_or_parallel(tmp_path):
    from defonet.data.simulate import simulate_dataset

    cfg = tiny_dataset_cfg()
    serial = simulate_dataset(cfg, tmp_path / "serial", seed=3, n_jobs=1, progress=False)
    # Another interpreter, two joblib workers: same bytes.
    proc = subprocess.run(
        [PYTHON, str(ROOT / "src" / "simulate.py"), "dataset=tiny", "n_samples=6", "seed=3",
         "n_jobs=2", f"out={tmp_path / 'parallel'}", "progress=false"],
        cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    a, b = folder_digest(serial), folder_digest(tmp_path / "parallel")
    assert len(a) >= 2 and a == b
    # ... and the seed matters: another seed draws other scenes.
    other = simulate_dataset(cfg, tmp_path / "other", seed=4, n_jobs=1, progress=False)
    assert folder_digest(other)["manifest.json"] != a["manifest.json"]


def _without_timings(report: dict) -> dict:
    out = {}
    for key, value in report.items():
        if key in TIMING_KEYS:
            continue
        out[key] = _without_timings(value) if isinstance(value, dict) else value
    return out


def test_two_deterministic_cpu_trainings_in_fresh_processes_agree_exactly(tmp_path):
    import torch

    dataset = make_dataset(tmp_path / "data", n_train=8, n_val=4)
    procs = []
    for name in ("a", "b"):
        work = tmp_path / name
        argv = [PYTHON, str(ROOT / "src" / "train.py"),
                *process_train_overrides(dataset, work, "logger=none", "trainer.max_epochs=2",
                                      "trainer.deterministic=true", "seed=7")]
        procs.append(subprocess.Popen(argv, cwd=tmp_path, env=subprocess_env(),
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for proc in procs:
        _out, err = proc.communicate(timeout=400)
        assert proc.returncode == 0, err[-2000:]

    reports = [json.loads((tmp_path / n / "model" / "train_metrics.json").read_text())
               for n in ("a", "b")]
    assert reports[0]["epochs_run"] == 2
    val_keys = [k for k in reports[0]["last"] if k.startswith("val/")]
    assert "val/deflection_error_vox" in val_keys
    assert _without_timings(reports[0]) == _without_timings(reports[1])
    weights = [torch.load(tmp_path / n / "model" / "generator.pt", map_location="cpu",
                          weights_only=True)["state_dict"] for n in ("a", "b")]
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    # The recorded identity: one digest for both, the CPU named, the steps counted (8 samples
    # at the bridge experiment's batch size, 2 epochs).
    digest = reports[0]["weights_sha256"]
    assert len(digest) == 64 and digest == reports[1]["weights_sha256"]
    assert reports[0]["cpu"] and reports[0]["steps"] > 0

    # Another seed, the same everything else: other weights, another digest.
    work = tmp_path / "c"
    argv = [PYTHON, str(ROOT / "src" / "train.py"),
            *process_train_overrides(dataset, work, "logger=none", "trainer.max_epochs=2",
                                     "trainer.deterministic=true", "seed=8")]
    proc = subprocess.run(argv, cwd=tmp_path, env=subprocess_env(), capture_output=True,
                          text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-2000:]
    other = json.loads((work / "model" / "train_metrics.json").read_text())
    assert other["weights_sha256"] != digest
