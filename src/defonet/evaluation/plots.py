"""Plots of an evaluation: deflection profiles, voxel renders and training curves.

Matplotlib runs headless (Agg). Every file goes to a temporary name first and is renamed into
place, so an interrupted run never leaves a half-written PNG or CSV.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from defonet import outputs
from defonet.geometry.grid import GridSpec

PROFILE_COLUMNS = ("case", "x_m", "predicted_m", "fem_m", "target_m", "no_deformation_m",
                   "euler_bernoulli_m")
#: More points than this in a voxel render are subsampled (a render is a picture, not data).
MAX_RENDER_POINTS = 6000


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save_figure(figure, path: Path) -> None:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    _pyplot().close(figure)
    outputs.write_bytes_atomic(path, buffer.getvalue())


def _csv_value(value) -> str:
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.6g}"
    return str(value)


def _profiles_csv_bytes(profiles: list[dict], with_case: bool = True) -> bytes:
    columns = PROFILE_COLUMNS if with_case else PROFILE_COLUMNS[1:]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for profile in profiles:
        for i, x_m in enumerate(profile["x_m"]):
            row = ([profile["case"]] if with_case else []) + [float(x_m)]
            for column in PROFILE_COLUMNS[2:]:
                values = profile.get(column)
                row.append(float(values[i]) if values is not None else math.nan)
            writer.writerow([_csv_value(v) for v in row])
    return buffer.getvalue().encode()


def write_profiles_csv(path: Path, profiles: list[dict], per_case_dir: Path | None = None) -> None:
    """Long format, one row per (case, x): predicted vs FEM deflection along the span (m).

    Each profile dict holds `case`, `x_m` (R,) and arrays for the other columns (NaN allowed).
    With `per_case_dir`, every case also gets its own `<sample>.csv` there, without the case
    column: a folder DVC plots draws as one curve set per file.
    """
    outputs.write_bytes_atomic(path, _profiles_csv_bytes(profiles))
    if per_case_dir is not None:
        for profile in profiles:
            name = "".join(c if c.isalnum() or c in "-_" else "_" for c in profile["sample"])
            outputs.write_bytes_atomic(per_case_dir / f"{name}.csv", _profiles_csv_bytes([profile], False))


def plot_profiles(path: Path, profiles: list[dict], max_cases: int = 12) -> None:
    """One panel per test case: predicted vs FEM sag along the span (cm, positive down)."""
    plt = _pyplot()
    shown = profiles[:max_cases]
    columns = min(3, max(1, len(shown)))
    rows = max(1, math.ceil(len(shown) / columns))
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.0 * rows), squeeze=False)
    styles = {"predicted_m": ("GAN", "-"), "fem_m": ("FEM", "--"), "target_m": ("target grid", ":"),
              "euler_bernoulli_m": ("Euler-Bernoulli", "-.")}
    for axis, profile in zip(axes.flat, shown):
        x_cm = 100 * np.asarray(profile["x_m"])
        for column, (label, style) in styles.items():
            values = profile.get(column)
            if values is not None and np.isfinite(values).any():
                axis.plot(x_cm, 100 * np.asarray(values), style, label=label)
        axis.invert_yaxis()
        axis.set_title(profile["case"], fontsize=7)
        axis.set_xlabel("x (cm)")
        axis.set_ylabel("deflection (cm, down)")
    for axis in list(axes.flat)[len(shown):]:
        axis.set_visible(False)
    if shown:
        axes.flat[0].legend(fontsize=7)
    figure.tight_layout()
    _save_figure(figure, path)


def _voxel_points(binary: np.ndarray, grid: GridSpec, rng: np.random.Generator) -> np.ndarray:
    index = np.argwhere(np.asarray(binary, dtype=bool))
    if len(index) > MAX_RENDER_POINTS:
        index = index[rng.choice(len(index), MAX_RENDER_POINTS, replace=False)]
    return grid.to_metres(index + 0.5)


def plot_voxel_render(path: Path, grids: dict[str, np.ndarray], grid: GridSpec, title: str) -> None:
    """Side by side 3-D scatter renders of occupied voxel centres (input / prediction / truth)."""
    plt = _pyplot()
    rng = np.random.default_rng(0)  # fixed: the same case renders the same picture
    figure = plt.figure(figsize=(4.0 * len(grids), 3.6))
    lower, upper = np.asarray(grid.origin_m), grid.upper_m
    for number, (name, binary) in enumerate(grids.items(), start=1):
        axis = figure.add_subplot(1, len(grids), number, projection="3d")
        points = _voxel_points(binary, grid, rng)
        if len(points):
            axis.scatter(points[:, 0], points[:, 1], points[:, 2], s=2, c=points[:, 2],
                         cmap="viridis", depthshade=False)
        for setter, dim in ((axis.set_xlim, 0), (axis.set_ylim, 1), (axis.set_zlim, 2)):
            setter(lower[dim], upper[dim])
        axis.set_title(f"{name} ({int(np.count_nonzero(binary))} voxels)", fontsize=8)
        axis.view_init(elev=20, azim=-60)
    figure.suptitle(title, fontsize=9)
    _save_figure(figure, path)


def read_training_history(model_dir: Path) -> dict[str, list[tuple[float, float]]]:
    """Per-metric (epoch or step, value) series from a model dir, if training left any.

    Understands `train_metrics.json` ({"history": [{"epoch": e, name: v, ...}, ...]} or
    {name: [v, ...]}) and a Lightning CSVLogger `metrics.csv` anywhere below the dir.
    """
    series: dict[str, list[tuple[float, float]]] = {}
    json_path = model_dir / "train_metrics.json"
    if json_path.is_file():
        try:
            data = json.loads(json_path.read_text())
        except json.JSONDecodeError:
            data = {}
        history = data.get("history") if isinstance(data, dict) else None
        if isinstance(history, list):
            for position, entry in enumerate(history):
                if isinstance(entry, dict):
                    _add_row(series, entry, position)
        elif isinstance(data, dict):
            for name, values in data.items():
                if isinstance(values, list) and all(isinstance(v, (int, float)) for v in values):
                    series[name] = [(float(i), float(v)) for i, v in enumerate(values)]
    for csv_path in sorted(model_dir.rglob("metrics.csv")) if model_dir.is_dir() else []:
        with open(csv_path, newline="") as handle:
            for position, entry in enumerate(csv.DictReader(handle)):
                _add_row(series, entry, position)
    return {name: points for name, points in series.items() if points}


def _add_row(series: dict, entry: dict, position: int) -> None:
    abscissa = _number(entry.get("epoch", entry.get("step", position)))
    for name, value in entry.items():
        number = _number(value)
        if name in ("epoch", "step") or number is None or abscissa is None:
            continue
        series.setdefault(name, []).append((abscissa, number))


def _number(value) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


#: The curves the training-curves figure shows when the history has them (the losses, the
#: critic's health and the validation scores); every other series stays in train_metrics.json
#: and MLflow. Each panel costs ~0.15 s to draw on a 2-core CPU, and the history has ~20.
CURVES = ("train/loss_ae", "train/loss_g", "train/loss_d", "train/wasserstein", "train/gp",
          "train/lr", "val/loss_ae", "val/iou", "val/deflection_error_vox")


def plot_training_curves(path: Path, history: dict[str, list[tuple[float, float]]]) -> bool:
    """One panel per metric of CURVES (all metrics if none of those is there); returns False
    (and writes nothing) if there is no history."""
    if not history:
        return False
    plt = _pyplot()
    names = [name for name in CURVES if name in history] or sorted(history)
    columns = min(3, len(names))
    rows = math.ceil(len(names) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.0 * columns, 2.8 * rows), squeeze=False)
    for axis, name in zip(axes.flat, names):
        points = np.asarray(history[name])
        axis.plot(points[:, 0], points[:, 1], ".-")
        axis.set_title(name, fontsize=8)
        axis.set_xlabel("epoch")
    for axis in list(axes.flat)[len(names):]:
        axis.set_visible(False)
    figure.tight_layout()
    _save_figure(figure, path)
    return True
