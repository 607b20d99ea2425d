"""Scoring: every grid method and the baselines on one split of a dataset, per sample, and
the per-method summaries (means, maxima, margins over the baselines)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from defonet.data.dataset import Dataset
from defonet.errors import DataError
from defonet.evaluation import baselines, metrics

GRID_KEYS = ("iou", "chamfer_m", "unseen_iou", "surface_ratio", "deflection_error_m",
             "deflection_error_vox", "deflection_error_vs_target_m",
             "deflection_error_vs_target_vox", "location_error_m")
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
        # a paper case's draw (load position jitter, depth noise) and its nominal position
        "case_draw": meta.get("case_draw"),
        "case_position_m": meta.get("case_position_m"),
        "pitch_m": pitch_m,
        # planks: the plank in physical units and the held-out bands it lies in
        "youngs_modulus_pa": meta.get("youngs_modulus_pa", condition.get("youngs_modulus_pa")),
        "thickness_m": meta.get("thickness_m", condition.get("thickness_m")),
        "held_out": list(meta.get("held_out") or []),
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
                                    arrays["target_binary"], arrays["input"], grid,
                                    method.readout_kind, fem_max_m, fem_x_m).to_dict()
        add(method.name, scored, scored["predicted_max_deflection_m"])
        if len(result.profiles) < n_profiles:
            method_profiles[method.name] = metrics.deflection_profile_m(
                m_undeformed, values, grid, method.readout_kind)
        if method is methods[0] and len(result.renders) < n_renders:
            result.renders.append({"label": case_label(fields), "input": arrays["input"],
                                   "prediction": binary, "truth": arrays["target_binary"]})
    still_values, still_binary = baselines.no_deformation_grids(arrays, kind)
    still = metrics.score_grid(still_values, still_binary, undeformed, target,
                               arrays["target_binary"], arrays["input"], grid, kind, fem_max_m,
                               fem_x_m, target_reading).to_dict()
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


