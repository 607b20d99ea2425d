"""Evaluate an experiment on its test split and write the report files.

`evaluate_experiment(cfg)` scores the GAN checkpoint, the autoencoder-alone checkpoint (if
present) and the no-deformation and Euler-Bernoulli baselines on the same test samples, builds
the scenario table, and writes `reports/eval/<experiment>/` (metrics.json, plots/profiles.csv,
PNGs, summary.md) through a staging folder that is renamed into place. `write_summary()` joins
every experiment's metrics.json into `reports/summary.md` beside the paper's numbers.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defonet import outputs
from defonet.data.dataset import Dataset
from defonet.errors import ConfigError, DataError, one_line
from defonet.evaluation import baselines, metrics, plots, scenarios
from defonet.evaluation.settings import EvaluationSpec
from defonet.tracking import DEFAULT_TRACKING_URI

GRID_KEYS = ("iou", "chamfer_m", "deflection_error_m", "deflection_error_vox",
             "deflection_error_vs_target_m", "deflection_error_vs_target_vox", "location_error_m")
DEFLECTION_KEYS = ("deflection_error_m", "deflection_error_vox", "deflection_error_vs_target_m",
                   "deflection_error_vs_target_vox", "location_error_m")


@dataclass
class GridMethod:
    """A method that predicts grids: `predict(inputs bool (B,R,R,R), raw (B,F)) -> (B,R,R,R)`."""

    name: str
    predict: Callable[[np.ndarray, np.ndarray], np.ndarray]
    occupancy: Callable[[np.ndarray], np.ndarray]
    readout_kind: str  # "tsdf" or "fraction"


def method_from_checkpoint(name: str, loaded) -> GridMethod:
    return GridMethod(name, loaded.predict, loaded.occupancy, loaded.readout_kind)


@dataclass
class Evaluation:
    """Per-sample rows of every method plus what the plots need."""

    rows: dict[str, list[dict]] = field(default_factory=dict)
    profiles: list[dict] = field(default_factory=list)
    renders: list[dict] = field(default_factory=list)
    predict_seconds: dict[str, float] = field(default_factory=dict)
    n_samples: int = 0


# ----------------------------------------------------------------------------- scoring


def _grids_of_kind(arrays: dict, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(undeformed, target) value grids for a readout kind."""
    if kind == "tsdf":
        if "target_tsdf" not in arrays:
            raise DataError("the model outputs a TSDF but the dataset stores no target_tsdf")
        return arrays["undeformed_tsdf"], arrays["target_tsdf"]
    return arrays["undeformed_fraction"], arrays["target_fraction"]


def _sample_fields(entry: dict, pitch_m: float) -> dict:
    meta = entry.get("meta", {})
    condition = entry.get("condition", {})
    return {
        "sample": entry["name"],
        "scene": meta.get("scene", "bridge"),
        "material": meta.get("material", condition.get("material")),
        "payload_kg": meta.get("payload_kg"),
        "load_position_m": meta.get("load_position_m", condition.get("load_position_m")),
        "length_m": meta.get("length_m"),
        "wheel": meta.get("wheel", condition.get("wheel")),
        "robot_case": bool(meta.get("robot_case", False)),
        "pitch_m": pitch_m,
    }


def case_label(fields: dict) -> str:
    parts = [fields["sample"]]
    if fields.get("material"):
        parts.append(str(fields["material"]))
    if fields.get("wheel"):
        parts.append(f"{fields['wheel']} wheel")
    if isinstance(fields.get("length_m"), (int, float)):
        parts.append(f"L={fields['length_m']:.2f} m")
    if isinstance(fields.get("payload_kg"), (int, float)):
        parts.append(f"{fields['payload_kg']:.1f} kg")
    if isinstance(fields.get("load_position_m"), (int, float)):
        parts.append(f"@{fields['load_position_m']:.2f} m")
    return " ".join(parts)


def _fem_profile_m(meta: dict, x_m: np.ndarray) -> np.ndarray | None:
    """The simulator's continuous deflection profile along x, if it stored one."""
    for xs_key, ys_key in (("profile_x_m", "profile_m"), ("fem_profile_x_m", "fem_profile_m")):
        xs, ys = meta.get(xs_key), meta.get(ys_key)
        if isinstance(xs, list) and isinstance(ys, list) and len(xs) == len(ys) > 1:
            return np.interp(x_m, np.asarray(xs, float), np.asarray(ys, float),
                             left=np.nan, right=np.nan)
    return None


def evaluate_dataset(dataset: Dataset, methods: Sequence[GridMethod], split: str = "test",
                     batch_size: int = 8, n_profiles: int = 12, n_renders: int = 4,
                     reference_kind: str | None = None,
                     progress: Callable[[int, int], None] | None = None) -> Evaluation:
    """Score every grid method and the baselines on one split of a dataset; `progress(done,
    total)` is called after each batch."""
    indices = dataset.indices(split)
    if not indices:
        raise DataError(f"dataset {dataset.root} has no {split!r} samples to evaluate")
    grid = dataset.grid
    kind = reference_kind or (methods[0].readout_kind if methods else (
        "tsdf" if dataset.has_tsdf else "fraction"))
    names = [m.name for m in methods] + ["no_deformation", "euler_bernoulli", "target_grid"]
    result = Evaluation(rows={name: [] for name in names}, n_samples=len(indices))
    result.predict_seconds = {m.name: 0.0 for m in methods}
    for start in range(0, len(indices), batch_size):
        batch = indices[start:start + batch_size]
        arrays = [dataset.arrays(i) for i in batch]
        inputs = np.stack([a["input"] for a in arrays])
        raw = dataset.condition_matrix(batch)
        outputs = {}
        for method in methods:
            began = time.perf_counter()
            outputs[method.name] = np.asarray(method.predict(inputs, raw))
            result.predict_seconds[method.name] += time.perf_counter() - began
        for offset, index in enumerate(batch):
            _score_sample(result, dataset.samples_meta[index], arrays[offset], methods,
                          {n: o[offset] for n, o in outputs.items()}, grid, kind,
                          n_profiles, n_renders)
        if progress is not None:
            progress(start + len(batch), len(indices))
    for name in result.predict_seconds:
        result.predict_seconds[name] /= len(indices)
    return result


def _score_sample(result: Evaluation, entry: dict, arrays: dict, methods, outputs, grid, kind,
                  n_profiles, n_renders) -> None:
    meta = entry.get("meta", {})
    fields = _sample_fields(entry, grid.pitch_m)
    fem_max_m = float(meta.get("max_deflection_m", math.nan))
    fem_x_m = float(meta.get("max_deflection_x_m", math.nan))
    undeformed, target = _grids_of_kind(arrays, kind)
    target_reading = metrics.read_max_deflection(undeformed, target, grid, kind)

    def add(name: str, scored: dict, predicted_max_m: float) -> None:
        result.rows[name].append({**fields, **scored, "method": name,
                                  "predicted_max_m": predicted_max_m, "fem_max_m": fem_max_m})

    method_profiles = {}
    for method in methods:
        m_undeformed, m_target = _grids_of_kind(arrays, method.readout_kind)
        values = outputs[method.name]
        binary = np.asarray(method.occupancy(values), dtype=bool)
        scored = metrics.score_grid(values, binary, m_undeformed, m_target,
                                    arrays["target_binary"], grid, method.readout_kind,
                                    fem_max_m, fem_x_m).to_dict()
        add(method.name, scored, scored["predicted_max_deflection_m"])
        if len(result.profiles) < n_profiles:
            method_profiles[method.name] = metrics.deflection_profile_m(
                m_undeformed, values, grid, method.readout_kind)
        if method is methods[0] and len(result.renders) < n_renders:
            result.renders.append({"label": case_label(fields), "input": arrays["input"],
                                   "prediction": binary, "truth": arrays["target_binary"]})
    still_values, still_binary = baselines.no_deformation_grids(arrays, kind)
    still = metrics.score_grid(still_values, still_binary, undeformed, target,
                               arrays["target_binary"], grid, kind, fem_max_m, fem_x_m,
                               target_reading).to_dict()
    add("no_deformation", still, still["predicted_max_deflection_m"])
    if baselines.has_beam_geometry(meta):  # the beam applies to bridges only
        beam = baselines.euler_bernoulli_prediction(meta)
        add("euler_bernoulli", metrics.deflection_scores(
            beam.max_deflection_m, beam.max_x_m, target_reading.max_m, fem_max_m, fem_x_m,
            grid.pitch_m), beam.max_deflection_m)
    add("target_grid", metrics.deflection_scores(
        target_reading.max_m, target_reading.x_m, target_reading.max_m, fem_max_m, fem_x_m,
        grid.pitch_m), target_reading.max_m)
    if len(result.profiles) < n_profiles:
        result.profiles.append(_profile(fields, meta, grid, kind, undeformed, target,
                                        method_profiles, methods))


def _profile(fields, meta, grid, kind, undeformed, target, method_profiles, methods) -> dict:
    x_m = grid.centres_m(0)
    target_m = metrics.deflection_profile_m(undeformed, target, grid, kind)
    fem_m = _fem_profile_m(meta, x_m)
    profile = {
        "case": case_label(fields), "sample": fields["sample"], "x_m": x_m, "target_m": target_m,
        # Without a stored continuous profile, the FEM is seen through the voxelised target.
        "fem_m": fem_m if fem_m is not None else target_m,
        "no_deformation_m": np.where(np.isfinite(target_m), 0.0, np.nan),
        "predicted_m": method_profiles.get(methods[0].name) if methods else None,
    }
    if baselines.has_beam_geometry(meta):
        profile["euler_bernoulli_m"] = baselines.euler_bernoulli_profile_m(meta, x_m)
    return profile


# ----------------------------------------------------------------------------- summaries


def method_summaries(result: Evaluation) -> dict[str, dict]:
    out = {}
    for name, rows in result.rows.items():
        if not rows:
            continue
        keys = GRID_KEYS if "iou" in (rows[0] if rows else {}) else DEFLECTION_KEYS
        out[name] = metrics.summarise(rows, keys)
        if name in result.predict_seconds:
            out[name]["predict_seconds_per_sample"] = result.predict_seconds[name]
    return out


def margins_over_baselines(summaries: dict[str, dict], model: str = "gan") -> dict:
    """By how much the model's mean max-deflection error (voxels) beats each baseline."""
    if model not in summaries:
        return {}
    mine = summaries[model].get("deflection_error_vox_mean", math.nan)
    out = {}
    for name, summary in summaries.items():
        if name == model:
            continue
        theirs = summary.get("deflection_error_vox_mean", math.nan)
        out[name] = {
            "baseline_error_vox": theirs, "model_error_vox": mine,
            "improvement_vox": theirs - mine,
            "ratio": theirs / mine if mine and math.isfinite(mine) and mine > 0 else math.nan,
            "model_beats_baseline": bool(mine < theirs) if math.isfinite(mine + theirs) else None,
        }
    return out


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


def json_safe(value):
    """NaN/inf become null (strict JSON; DVC reads it), numpy scalars become Python numbers."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _fmt(value, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return f"{value:.{digits}f}"
    return str(value)


def _safe_word(value) -> str:
    return "—" if value is None else ("safe" if value else "UNSAFE")


def _method_order(names) -> list[str]:
    preferred = ["gan", "autoencoder", "no_deformation", "euler_bernoulli", "target_grid"]
    return [n for n in preferred if n in names] + [n for n in names if n not in preferred]


def methods_markdown(metrics_json: dict) -> list[str]:
    methods = metrics_json.get("methods", {})
    lines = ["| method | IoU | Chamfer (mm) | defl. err vs FEM (vox) | (cm) | vs target (vox) "
             "| location err (cm) |", "|---|---|---|---|---|---|---|"]
    for name in _method_order(methods):
        s = methods[name]
        lines.append(
            f"| {name} | {_fmt(s.get('iou_mean'), 3)} | {_fmt(_scale(s.get('chamfer_m_mean'), 1e3))} "
            f"| {_fmt(s.get('deflection_error_vox_mean'))} "
            f"| {_fmt(_scale(s.get('deflection_error_m_mean'), 100))} "
            f"| {_fmt(s.get('deflection_error_vs_target_vox_mean'))} "
            f"| {_fmt(_scale(s.get('location_error_m_mean'), 100))} |")
    return lines


def _scale(value, factor):
    return None if value is None or not math.isfinite(value) else value * factor


def margins_markdown(metrics_json: dict) -> list[str]:
    margins = metrics_json.get("gan_vs_baselines", {})
    if not margins:
        return ["No baseline results to compare."]
    if all(_fmt(m.get("baseline_error_vox")) == "—" for m in margins.values()):
        return ["No deflection to compare: the samples carry no FEM deflection (imported data)."]
    lines = ["| baseline | baseline err (vox) | GAN err (vox) | GAN better by (vox) | ratio |",
             "|---|---|---|---|---|"]
    for name in _method_order(margins):
        m = margins[name]
        lines.append(f"| {name} | {_fmt(m['baseline_error_vox'])} | {_fmt(m['model_error_vox'])} "
                     f"| {_fmt(m['improvement_vox'])} | {_fmt(m['ratio'])}× |")
    return lines


def _paper_order(item) -> tuple[int, str]:
    """Rows in the paper's order (wood, aluminium; unloaded first), other cases after."""
    (material, payload), _ = item
    order = list(scenarios.PAPER_TABLE_I_CM)
    key = (material, float(payload))
    return (order.index(key) if key in order else len(order), f"{material}{payload}")


def table_i_markdown(table: dict, methods: list[str]) -> list[str]:
    """Table I as in the paper (rows material x payload, columns 10/20/30 cm): paper, then ours."""
    positions = sorted({c["position_m"] for c in table["cells"].values()})
    lines = ["RMSE (cm) of the predicted max deformation vs the FEM, per load position:", "",
             "| case | method | " + " | ".join(f"{round(p * 100)} cm" for p in positions) + " |",
             "|" + "---|" * (2 + len(positions))]
    cases: dict[tuple, dict] = {}
    for cell in table["cells"].values():
        cases.setdefault((cell["material"], cell["payload_kg"]), {})[cell["position_m"]] = cell
    for (material, payload), by_position in sorted(cases.items(), key=_paper_order):
        label = (f"{scenarios.MATERIAL_LABELS.get(material, material)} - "
                 f"{'payload' if payload else 'no payload'}")
        counts = "/".join(str(by_position.get(p, {}).get("n", 0)) for p in positions)
        lines.append(f"| {label} (n={counts}) | paper | " + " | ".join(
            _fmt(by_position.get(p, {}).get("paper_rmse_cm"), 1) for p in positions) + " |")
        for method in methods:
            lines.append(f"| | {method} | " + " | ".join(
                _fmt(by_position.get(p, {}).get("rmse_cm", {}).get(method)) for p in positions)
                + " |")
    lines += ["", f"Safety verdicts (safe if max deflection < {table['clearance_m']} m):", "",
              "| case | paper | FEM worst (cm) | FEM | " + " | ".join(
                  f"{m} (cm / verdict)" for m in methods) + " |",
              "|" + "---|" * (4 + len(methods))]
    for verdict in sorted(table["verdicts"].values(),
                          key=lambda v: _paper_order(((v["material"], v["payload_kg"]), None))):
        label = (f"{scenarios.MATERIAL_LABELS.get(verdict['material'], verdict['material'])} - "
                 f"{'payload' if verdict['payload_kg'] else 'no payload'}")
        cells = [f"{_fmt(_scale(verdict['predicted_worst_m'].get(m), 100))} / "
                 f"{_safe_word(verdict['predicted_safe'].get(m))}"
                 f"{'' if verdict['correct'].get(m) in (None, True) else ' ✗'}" for m in methods]
        lines.append(f"| {label} | {_safe_word(verdict['paper_safe'])} | "
                     f"{_fmt(_scale(verdict['fem_worst_m'], 100))} | "
                     f"{_safe_word(verdict['fem_safe'])} | " + " | ".join(cells) + " |")
    correct = table.get("verdicts_correct", {})
    lines += ["", "Verdicts matching the FEM: " + ", ".join(
        f"{m} {correct[m]['correct']}/{correct[m]['cases']}" for m in methods if m in correct)]
    return lines


def foam_markdown(table: dict, methods: list[str]) -> list[str]:
    lines = [f"Sink per wheel and payload (cm; obstacle if sink ≥ {table['clearance_m']} m):", "",
             "| wheel | payload (kg) | n | FEM sink | " + " | ".join(
                 f"{m} sink / RMSE" for m in methods) + " | FEM obstacle | " + " | ".join(
                 f"{m} obstacle" for m in methods) + " |",
             "|" + "---|" * (5 + 2 * len(methods))]
    for cell in table["cells"].values():
        lines.append(
            f"| {cell['wheel']} | {_fmt(cell['payload_kg'], 0)} | {cell['n']} | "
            f"{_fmt(_scale(cell['fem_sink_m'], 100))} | " + " | ".join(
                f"{_fmt(_scale(cell['predicted_sink_m'].get(m), 100))} / "
                f"{_fmt(cell['rmse_cm'].get(m))}" for m in methods)
            + f" | {_fmt(cell['fem_obstacle'])} | "
            + " | ".join(_fmt(cell['predicted_obstacle'].get(m)) for m in methods) + " |")
    lines += ["", "| payload | paper route | FEM route | " + " | ".join(methods) + " |",
              "|" + "---|" * (3 + len(methods))]
    for name, route in table["routes"].items():
        lines.append(f"| {name} | {_fmt(route.get('paper'))} | {route['fem']} | "
                     + " | ".join(_fmt(route.get(m)) for m in methods) + " |")
    return lines


def generalisation_markdown(table: dict, methods: list[str]) -> list[str]:
    lines = ["Error at the point of max deformation on unseen lengths (|predicted − FEM|):", "",
             "| length | n | paper (vox / cm) | " + " | ".join(
                 f"{m} (vox / cm)" for m in methods) + " |", "|" + "---|" * (3 + len(methods))]
    for entry in table.values():
        lines.append(
            f"| {entry['length_m']:.2f} m | {entry['n']} | {_fmt(entry['paper_error_vox'], 0)} / "
            f"{_fmt(entry['paper_error_cm'], 1)} | " + " | ".join(
                f"{_fmt(entry['error_vox'].get(m))} / {_fmt(entry['error_cm'].get(m))}"
                for m in methods) + " |")
    return lines


def scenario_markdown(metrics_json: dict) -> list[str]:
    tables = metrics_json.get("scenario_tables", {})
    methods = _method_order(metrics_json.get("methods", {}))
    lines: list[str] = []
    if "table_i" in tables:
        lines += ["### Table I — bridge (paper §IV-A)", ""] + table_i_markdown(
            tables["table_i"], methods)
    if "foam" in tables:
        lines += ["### Foam sink and route (paper §IV-B)", ""] + foam_markdown(
            tables["foam"], methods)
    if "generalisation" in tables:
        lines += ["### Generalisation to unseen lengths (paper §IV-C)", ""] + \
            generalisation_markdown(tables["generalisation"], methods)
    if not lines:
        lines = [f"No paper table: scenario `{metrics_json.get('scenario')}` is none of the "
                 f"paper's ({', '.join(scenarios.SCENARIOS)}).", ""]
    return lines


def experiment_markdown(metrics_json: dict) -> str:
    env = metrics_json.get("environment", {})
    lines = [
        f"# Evaluation: {metrics_json['experiment']}", "",
        f"Scenario `{metrics_json['scenario']}`, split `{metrics_json['split']}`, "
        f"{metrics_json['n_samples']} samples, readout `{metrics_json['readout_kind']}`, "
        f"grid {metrics_json['grid']['resolution']}³ at {metrics_json['grid']['pitch_m'] * 100:.2f} "
        f"cm/voxel. Profile `{metrics_json.get('profile')}`; {env.get('platform')}, "
        f"{env.get('cpu') or str(env.get('cpu_count')) + ' CPUs'}, torch {env.get('torch')}.", "",
        f"- {metrics_json['binary_rule']}.", f"- {metrics_json['chamfer_rule']}.",
        "- Deflection errors are |predicted − FEM continuous max deflection|; `vs target` compares "
        "with the target grid's own readout; `target_grid` is that readout vs the FEM (the bound "
        "no model trained on these grids can beat).", "",
        "## Methods", "", *methods_markdown(metrics_json), "",
        "## GAN vs baselines (mean max-deflection error)", "", *margins_markdown(metrics_json), "",
        "## Scenario", "", *scenario_markdown(metrics_json), "",
        *targets_markdown({metrics_json["experiment"]: metrics_json}),
    ]
    plots_written = metrics_json.get("plots", [])
    if plots_written:
        lines += ["## Plots", ""] + [f"- [{p}]({p})" for p in plots_written] + [""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the run


#: Where training keeps its MLflow run id in the model dir (defonet.training.RUN_ID_FILE; not
#: imported, so evaluation does not pull in Lightning). tests/test_train.py holds them together.
TRAINING_RUN_ID_FILE = "mlflow_run_id"


def _mlflow_run_id(loaded, model_dir: Path) -> str | None:
    """The training run: from the checkpoint's extra, training's run-id file or its metrics."""
    extra = getattr(loaded, "extra", None) or {}
    for key in ("mlflow_run_id", "run_id"):
        if isinstance(extra, dict) and extra.get(key):
            return str(extra[key])
    id_file = model_dir / TRAINING_RUN_ID_FILE
    if id_file.is_file() and id_file.read_text().strip():
        return id_file.read_text().strip()
    path = model_dir / "train_metrics.json"
    if path.is_file():
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError:
            return None
        for key in ("mlflow_run_id", "run_id"):
            if isinstance(data, dict) and data.get(key):
                return str(data[key])
    return None


def mlflow_history(run_id: str | None, tracking_uri: str) -> dict[str, list[tuple[float, float]]]:
    """Per-step series of every training metric of a run ({} when there is no such run)."""
    if not run_id:
        return {}
    try:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=tracking_uri)
        names = [n for n in client.get_run(run_id).data.metrics if not n.startswith("eval/")]
        return {name: [(float(m.step), float(m.value))
                       for m in client.get_metric_history(run_id, name)] for name in names}
    except Exception:  # tracking is a side channel: no curves rather than no evaluation
        return {}


def _load_methods(checkpoint: Path, ae_checkpoint: Path | None, grid):
    from defonet.models.checkpoint import load_generator

    if not checkpoint.is_file():
        raise DataError(f"checkpoint not found: {checkpoint} (train the experiment first)")
    gan = load_generator(checkpoint, expect_grid=grid)
    methods = [method_from_checkpoint("gan", gan)]
    if ae_checkpoint is not None and ae_checkpoint.is_file():
        methods.append(method_from_checkpoint("autoencoder",
                                              load_generator(ae_checkpoint, expect_grid=grid)))
    return gan, methods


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
    gan, methods = _load_methods(checkpoint, ae_checkpoint, dataset.grid)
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
        "chamfer_rule": metrics.CHAMFER_RULE, "grid": dataset.grid.to_dict(),
        "dataset_hash": dataset.hash, "checkpoint": str(checkpoint),
        "autoencoder_checkpoint": str(ae_checkpoint) if len(methods) > 1 else None,
        "model": {"name": getattr(gan, "model_name", None),
                  "n_parameters": getattr(gan, "n_parameters", None)},
        # Headline numbers at the top level, so `dvc metrics show` lists them in one line.
        "iou": summaries["gan"].get("iou_mean"),
        "deflection_error_vox": summaries["gan"].get("deflection_error_vox_mean"),
        "deflection_error_cm": _scale(summaries["gan"].get("deflection_error_m_mean"), 100),
        "methods": summaries, "gan_vs_baselines": margins_over_baselines(summaries),
        "scenario_tables": scenarios.scenario_tables(scenario, all_rows, clearance_m),
        "environment": environment_info(),
    }
    run_id = _mlflow_run_id(gan, model_dir)
    tracking_uri = spec.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    history = plots.read_training_history(model_dir) or mlflow_history(run_id, tracking_uri)
    write_report_folder(out_dir, metrics_json, result, dataset.grid, history)
    metrics_json["mlflow"] = log_to_mlflow(out_dir, metrics_json, run_id, tracking_uri)
    return json_safe(metrics_json)


#: The output-marker kind of an evaluation report folder (defonet.outputs).
REPORT_KIND = "evaluation-report"
_REPORT_ENTRIES = {"metrics.json", "summary.md", "per_sample.json", "plots", outputs.MARKER}


def is_report_folder(folder: Path) -> bool:
    """A report written before output markers existed: exactly the files `evaluate` writes."""
    names = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
    return {"metrics.json", "summary.md"} <= names <= _REPORT_ENTRIES


def check_report_out(out_dir: Path) -> Path:
    return outputs.check_replaceable(out_dir, REPORT_KIND, "evaluate.out_dir", is_report_folder)


def write_report_folder(out_dir: Path, metrics_json: dict, result: Evaluation, grid,
                        history: dict | None = None) -> None:
    """Write everything into a marked staging sibling and swap it into place (only over a
    report folder of ours: anything else at `out_dir` is refused, not replaced)."""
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
        plots.write_atomic(staging / "per_sample.json", _json_bytes({"rows": rows}))
        plots.write_atomic(staging / "metrics.json", _json_bytes(metrics_json))
        plots.write_atomic(staging / "summary.md", experiment_markdown(
            json_safe(metrics_json)).encode())


def _json_bytes(data) -> bytes:
    return (json.dumps(json_safe(data), indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def flat_numbers(data: dict, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a nested dict with dotted keys (for MLflow metrics)."""
    out: dict[str, float] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_numbers(value, f"{name}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) \
                and math.isfinite(value):
            out[name] = float(value)
    return out


def log_to_mlflow(out_dir: Path, metrics_json: dict, run_id: str | None,
                  tracking_uri: str) -> str:
    """Log the metrics and files to the experiment's training run; a missing run is skipped."""
    if not run_id:
        return "skipped: no MLflow run id in the checkpoint or train_metrics.json"
    try:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=tracking_uri)
        client.get_run(run_id)
        from mlflow.entities import Metric

        wanted = {k: v for k, v in flat_numbers(metrics_json).items()
                  if k.startswith(("methods.", "gan_vs_baselines.", "iou", "deflection_error"))}
        # One batch, not one store transaction per metric (~100 metrics: seconds on sqlite).
        stamp = int(time.time() * 1000)
        batch = [Metric("eval/" + name.replace("@", "_"), value, stamp, 0)
                 for name, value in wanted.items()]
        for start in range(0, len(batch), 1000):  # MLflow's per-request limit
            client.log_batch(run_id, metrics=batch[start:start + 1000])
        client.log_artifacts(run_id, str(out_dir), artifact_path="eval")
    except Exception as exc:  # tracking is a side channel: never fail an evaluation on it
        return f"skipped: {one_line(exc)}"
    return f"logged to run {run_id}"


# ----------------------------------------------------------------------------- reports/summary.md


def load_experiment_metrics(eval_root: Path) -> dict[str, dict]:
    found = {}
    for path in sorted(Path(eval_root).glob("*/metrics.json")):
        try:
            found[path.parent.name] = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise DataError(f"{path} is not valid JSON: {exc}") from None
    return found


#: The issue's acceptance targets on the default profile.
GENERALISATION_TARGET_VOX = 0.5


def targets(experiments: dict[str, dict]) -> list[dict]:
    """Each acceptance target with the measured value and whether it is met (None: no data)."""
    out = []
    for name, data in experiments.items():
        margin = data.get("gan_vs_baselines", {}).get("no_deformation")
        if margin:
            out.append({"target": f"{name}: GAN beats no-deformation on max-deflection error",
                        "measured": f"{_fmt(margin['model_error_vox'])} vs "
                                    f"{_fmt(margin['baseline_error_vox'])} vox",
                        "met": margin.get("model_beats_baseline")})
        tables = data.get("scenario_tables", {})
        correct = tables.get("table_i", {}).get("verdicts_correct", {}).get("gan")
        if correct:
            out.append({"target": f"{name}: safety verdicts right for the four paper cases",
                        "measured": f"{correct['correct']}/{correct['cases']} (of 4)",
                        "met": correct["cases"] == 4 and correct["correct"] == 4})
        for entry in tables.get("generalisation", {}).values():
            error = entry.get("error_vox", {}).get("gan")
            if entry.get("paper_error_vox") is None:
                continue
            out.append({"target": f"{name}: error ≤ {GENERALISATION_TARGET_VOX} voxel at "
                                  f"{entry['length_m']:.2f} m (paper {entry['paper_error_vox']:g})",
                        "measured": f"{_fmt(error)} vox",
                        "met": None if error is None else error <= GENERALISATION_TARGET_VOX})
    return out


def targets_markdown(experiments: dict[str, dict]) -> list[str]:
    rows = targets(experiments)
    if not rows:
        return []
    lines = ["## Targets", "", "| target | measured | met |", "|---|---|---|"]
    for row in rows:
        word = "—" if row["met"] is None else ("yes" if row["met"] else "**no**")
        lines.append(f"| {row['target']} | {row['measured']} | {word} |")
    return lines + [""]


def summary_markdown(experiments: dict[str, dict], environment: dict | None = None,
                     profile: str | None = None) -> str:
    environment = environment or next(
        (m.get("environment") for m in experiments.values() if m.get("environment")), {})
    profiles = sorted({str(m.get("profile")) for m in experiments.values()})
    lines = [
        "# Defo-Net reproduction: summary", "",
        f"Profile: `{profile or ', '.join(profiles) or 'unknown'}`. Hardware: "
        f"{environment.get('platform')}, "
        f"{environment.get('cpu') or str(environment.get('cpu_count')) + ' CPUs'}, "
        f"GPU {environment.get('cuda') or 'none'}; "
        f"Python {environment.get('python')}, torch {environment.get('torch')}.", "",
        "Paper numbers are beside ours in every table (Table I in cm; §IV-C: 1 voxel / 2.2 cm "
        "at 0.9 m and 2 voxels / 4.4 cm at 1.2 m).", "",
    ]
    lines += targets_markdown(experiments)
    if not experiments:
        lines += ["No evaluated experiments found (run `python src/evaluate.py "
                  "+experiment=NAME` first).", ""]
    for name, data in experiments.items():
        lines += [f"## {name}", "", f"{data.get('n_samples')} test samples, readout "
                  f"`{data.get('readout_kind')}`. {data.get('binary_rule')}.", "",
                  *methods_markdown(data), "", "GAN vs baselines:", "",
                  *margins_markdown(data), "", *scenario_markdown(data), ""]
    return "\n".join(lines)


def write_summary(eval_root: str | Path = "reports/eval",
                  out_path: str | Path = "reports/summary.md",
                  profile: str | None = None) -> Path:
    """Join every reports/eval/*/metrics.json into one markdown summary (atomic write)."""
    experiments = load_experiment_metrics(Path(eval_root))
    recorded = next((m["environment"] for m in experiments.values() if m.get("environment")), None)
    text = summary_markdown(experiments, recorded or environment_info(), profile)
    out_path = Path(out_path)
    plots.write_atomic(out_path, text.encode())
    return out_path
