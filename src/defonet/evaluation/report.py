"""Evaluate an experiment on its test split and write the report files (the orchestration;
scoring, markdown and the MLflow side channel each have their module).

`evaluate_experiment(cfg)` scores the GAN checkpoint, the autoencoder-alone checkpoint (if
present) and the no-deformation and Euler-Bernoulli baselines on the same test samples, builds
the scenario table, and writes `reports/eval/<experiment>/` (metrics.json, plots/profiles.csv,
PNGs, summary.md) through a staging folder that is renamed into place. `write_summary()` joins
every experiment's metrics.json into `reports/summary.md` beside the paper's numbers.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

from defonet import outputs
from defonet.errors import ConfigError, DataError
from defonet.evaluation import metrics, plots, scenarios
from defonet.evaluation.coverage import coverage_tables
from defonet.evaluation.markdown import experiment_markdown, json_safe, scale, summary_markdown
from defonet.evaluation.mlflow_io import log_to_mlflow, mlflow_history, training_run_id
from defonet.evaluation.scoring import (
    Evaluation,
    evaluate_dataset,
    margins_over_baselines,
    method_from_checkpoint,
    method_summaries,
)
from defonet.evaluation.settings import EvaluationSpec
from defonet.evaluation.training_record import training_record, write_training_records
from defonet.tracking import DEFAULT_TRACKING_URI


def _load_methods(checkpoint: Path, ae_checkpoint: Path | None, grid):
    from defonet.models.checkpoint import load_generator

    if not checkpoint.is_file():
        raise DataError(f"checkpoint not found: {checkpoint} (train the experiment first)")
    loaded = {"gan": load_generator(checkpoint, expect_grid=grid)}
    if ae_checkpoint is not None and ae_checkpoint.is_file():
        loaded["autoencoder"] = load_generator(ae_checkpoint, expect_grid=grid)
    return loaded, [method_from_checkpoint(name, g) for name, g in loaded.items()]


def _progress_line(experiment: str, split: str) -> Callable[[int, int], None]:
    """One stderr line per scored batch: samples done, of how many, and the time so far."""
    import sys

    started = time.perf_counter()

    def report(done: int, total: int) -> None:
        print(f"evaluate {experiment}: {done}/{total} {split} samples scored "
              f"({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)

    return report


def _profile_name(spec: EvaluationSpec, cfg, loaded) -> str:
    """The declared profile (cpu, gpu, ...), else what the run actually used."""
    if spec.profile:
        return spec.profile
    from omegaconf import OmegaConf

    accelerator = OmegaConf.select(cfg, "trainer.accelerator") or "unknown accelerator"
    return f"unstated (model {getattr(loaded, 'model_name', 'unknown')}, {accelerator})"


def evaluate_experiment(cfg) -> dict:
    """Evaluate one experiment's checkpoint(s) on the test split and write its report folder."""
    from omegaconf import OmegaConf

    spec = EvaluationSpec.from_config(OmegaConf.to_container(cfg.evaluate, resolve=True))
    experiment = str(cfg.experiment_name)
    data_path = Path(str(cfg.data.path or ""))
    model_dir = Path(str(cfg.paths.model_dir))
    checkpoint = Path(spec.checkpoint)
    ae_checkpoint = Path(spec.autoencoder_checkpoint) if spec.autoencoder_checkpoint else None
    if ae_checkpoint is not None and ae_checkpoint.resolve() == checkpoint.resolve():
        ae_checkpoint = None  # evaluating the autoencoder run itself: no baseline of itself
    # Refused before any work if the folder is not a report of ours.
    out_dir = check_report_out(Path(spec.out_dir))
    split = spec.split
    clearance_m = spec.robot_clearance_m
    if not str(data_path):
        raise ConfigError("data.path is not set (which dataset to evaluate on?)")

    from defonet.data.dataset import open_dataset

    dataset = open_dataset(data_path)
    # The loader refuses, in one line, a checkpoint trained on another grid than the dataset's.
    loaded, methods = _load_methods(checkpoint, ae_checkpoint, dataset.grid)
    gan = loaded["gan"]
    result = evaluate_dataset(dataset, methods, split=split, batch_size=spec.batch_size,
                              n_profiles=spec.profile_cases, n_renders=spec.render_cases,
                              progress=_progress_line(experiment, split))
    configured = spec.scenario
    scenes = {row["scene"] for row in result.rows["no_deformation"]}
    scenario = scenarios.paper_scenario(configured, scenes)
    all_rows = [row for rows in result.rows.values() for row in rows]
    result.rows = {name: rows for name, rows in result.rows.items() if rows}
    summaries = method_summaries(result)
    metrics_json = {
        "experiment": experiment, "scenario": scenario or configured, "split": split,
        "n_samples": result.n_samples, "profile": _profile_name(spec, cfg, gan),
        "readout_kind": methods[0].readout_kind, "binary_rule": metrics.BINARY_RULE,
        "chamfer_rule": metrics.CHAMFER_RULE, "realism_rule": metrics.REALISM_RULE,
        "grid": dataset.grid.to_dict(),
        "dataset_hash": dataset.hash, "checkpoint": str(checkpoint),
        "autoencoder_checkpoint": str(ae_checkpoint) if len(methods) > 1 else None,
        "model": {"name": getattr(gan, "model_name", None),
                  "n_parameters": getattr(gan, "n_parameters", None)},
        # Headline numbers at the top level, so `dvc metrics show` lists them in one line.
        "iou": summaries["gan"].get("iou_mean"),
        "deflection_error_vox": summaries["gan"].get("deflection_error_vox_mean"),
        "deflection_error_cm": scale(summaries["gan"].get("deflection_error_m_mean"), 100),
        "methods": summaries, "gan_vs_baselines": margins_over_baselines(summaries),
        "scenario_tables": scenarios.scenario_tables(
            scenario, all_rows, clearance_m,
            calibrations={name: g.calibration for name, g in loaded.items()}),
        "intervals": coverage_tables({name: g.calibration for name, g in loaded.items()},
                                     result.rows, clearance_m),
        "environment": environment_info(),
    }
    run_id = training_run_id(gan, model_dir)
    tracking_uri = spec.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    history = plots.read_training_history(model_dir) or mlflow_history(run_id, tracking_uri)
    write_report_folder(out_dir, metrics_json, result, dataset.grid, history,
                        _config_yaml(cfg))
    if spec.training_report_dir:
        checkpoints = {"gan": checkpoint, "autoencoder": ae_checkpoint}
        write_training_records(Path(spec.training_report_dir), [
            training_record(checkpoints[name].parent, dataset.hash, summaries.get(name, {}),
                            metrics_json["intervals"].get(name)) for name in loaded])
    metrics_json["mlflow"] = log_to_mlflow(out_dir, metrics_json, run_id, tracking_uri)
    return json_safe(metrics_json)


#: The output-marker kind of an evaluation report folder (defonet.outputs).
REPORT_KIND = "evaluation-report"
_REPORT_ENTRIES = {"metrics.json", "summary.md", "per_sample.json", "plots", "config.yaml",
                   outputs.MARKER}


def is_report_folder(folder: Path) -> bool:
    """A report written before output markers existed: exactly the files `evaluate` writes."""
    names = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
    return {"metrics.json", "summary.md"} <= names <= _REPORT_ENTRIES


def check_report_out(out_dir: Path) -> Path:
    return outputs.check_replaceable(out_dir, REPORT_KIND, "evaluate.out_dir", is_report_folder)


def write_report_folder(out_dir: Path, metrics_json: dict, result: Evaluation, grid,
                        history: dict | None = None, config_yaml: str | None = None) -> None:
    """Write everything into a marked staging sibling and swap it into place (only over a
    report folder of ours: anything else at `out_dir` is refused, not replaced). `config_yaml`,
    the composed config of the run, goes beside the results as `config.yaml`."""
    with outputs.staged_folder(out_dir, REPORT_KIND, "evaluate.out_dir",
                               is_report_folder) as staging:
        (staging / "plots").mkdir(parents=True)
        written = ["plots/profiles.csv", "plots/profiles.png"]
        plots.write_profiles_csv(staging / "plots/profiles.csv", result.profiles,
                                 per_case_dir=staging / "plots/profiles")
        plots.plot_profiles(staging / "plots/profiles.png", result.profiles)
        for number, render in enumerate(result.renders):
            name = f"plots/voxels_{number:02d}.png"
            plots.plot_voxel_render(staging / name, {k: render[k] for k in (
                "input", "prediction", "truth")}, grid, render["label"])
            written.append(name)
        if plots.plot_training_curves(staging / "plots/training_curves.png", history or {}):
            written.append("plots/training_curves.png")
        metrics_json["plots"] = written
        rows = [r for rs in result.rows.values() for r in rs]
        outputs.write_bytes_atomic(staging / "per_sample.json", _json_bytes({"rows": rows}))
        outputs.write_bytes_atomic(staging / "metrics.json", _json_bytes(metrics_json))
        outputs.write_bytes_atomic(staging / "summary.md", experiment_markdown(
            json_safe(metrics_json)).encode())
        if config_yaml is not None:
            outputs.write_bytes_atomic(staging / "config.yaml", config_yaml.encode())


def _config_yaml(cfg) -> str | None:
    """The composed config as YAML, passwords in URLs redacted (None for a plain mapping)."""
    from omegaconf import DictConfig, OmegaConf

    from defonet.tracking import redact_credentials

    if not isinstance(cfg, DictConfig):
        return None
    return redact_credentials(OmegaConf.to_yaml(cfg, resolve=True))


def _json_bytes(data) -> bytes:
    return (json.dumps(json_safe(data), indent=1, sort_keys=True, allow_nan=False) + "\n").encode()



# ----------------------------------------------------------------------------- reports/summary.md


def load_experiment_metrics(eval_root: Path) -> dict[str, dict]:
    found = {}
    for path in sorted(Path(eval_root).glob("*/metrics.json")):
        try:
            found[path.parent.name] = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise DataError(f"{path} is not valid JSON: {exc}") from None
    return found


def environment_info() -> dict:
    import torch

    from defonet import hardware

    return {
        "platform": platform.platform(), "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
        "cpu": hardware.describe_cpu(),
        "python": platform.python_version(), "torch": torch.__version__,
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def write_summary(eval_root: str | Path = "reports/eval",
                  out_path: str | Path = "reports/summary.md",
                  profile: str | None = None, results_path: str | Path | None = None,
                  readme: str | Path | None = None) -> Path:
    """Join every reports/eval/*/metrics.json into one markdown summary (atomic write); with
    `results_path`, also the headline digest (reports/results.json) and, with `readme`, its
    table in that README's results block."""
    experiments = load_experiment_metrics(Path(eval_root))
    recorded = next((m["environment"] for m in experiments.values() if m.get("environment")), None)
    environment = recorded or environment_info()
    text = summary_markdown(experiments, environment, profile)
    out_path = Path(out_path)
    outputs.write_bytes_atomic(out_path, text.encode())
    if results_path is not None:
        from defonet.evaluation.results import results_digest, write_results
        from defonet.tracking import git_commit

        commit = git_commit()
        write_results(results_digest(experiments, environment, profile,
                                     commit[:7] if commit else None), results_path, readme)
    elif readme is not None:
        raise ConfigError("a README block is written from the results digest: give "
                          "--results (results_path) too")
    return out_path
