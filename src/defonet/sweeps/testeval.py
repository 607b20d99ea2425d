"""Test-split metrics of one trial's checkpoint, for the ablation table.

The same readout the training validation uses (`geometry.readout`): max deflection in voxels of
the prediction vs the target, each against the undeformed body, plus the IoU of the binary
grids and the evaluation's realism measures (unseen IoU, surface ratio, Chamfer distance:
`evaluation.metrics`); for a calibrated checkpoint, its intervals' coverage and width and its
three-way verdicts at the robot's clearance against the FEM's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from defonet.errors import DataError


def generator_path(cfg: DictConfig, result) -> Path:
    """`generator.pt` of a trial: the returned checkpoint, or the one in its model folder."""
    path = Path(result.checkpoint_path)
    if path.suffix == ".pt" and path.is_file():
        return path
    for candidate in (path.parent / "generator.pt", path / "generator.pt",
                      Path(str(OmegaConf.select(cfg, "paths.model_dir", default="."))) / "generator.pt"):
        if candidate.is_file():
            return candidate
    raise DataError(f"no generator.pt next to the trial's checkpoint {path}")


#: The per-sample errors (in test-split order, NaN where unreadable) that let an ablation
#: compare groups over seeds × samples (evaluation.significance).
PER_SAMPLE_KEY = "test/deflection_errors_vox"


def evaluate_test_split(cfg: DictConfig, result, batch_size: int = 8) -> dict:
    """{"test/deflection_error_vox", "test/iou", "test/unseen_iou", "test/surface_ratio",
    "test/chamfer_vox", "test/n"} on the dataset's test split (means; the unseen IoU and the
    Chamfer distance over the samples where they are defined), the per-sample errors under
    `PER_SAMPLE_KEY` (a list) and, for a calibrated checkpoint, `interval_metrics`."""
    import torch

    from defonet.data.dataset import open_dataset
    from defonet.evaluation import metrics
    from defonet.geometry.readout import max_deflection, max_deflection_voxels_torch
    from defonet.models.checkpoint import load_generator

    model = load_generator(generator_path(cfg, result))
    dataset = open_dataset(str(cfg.data.path), expect_grid=model.grid)
    indices = dataset.indices("test")
    if not indices:
        raise DataError(f"dataset {cfg.data.path} has no test split to evaluate")
    kind = model.readout_kind
    errors, ious, unseen, surface, chamfer, predicted_m = [], [], [], [], [], []
    for start in range(0, len(indices), batch_size):
        rows = [dataset.arrays(i) for i in indices[start:start + batch_size]]
        inputs = np.stack([r["input"] for r in rows])
        conditions = np.stack([r["condition"] for r in rows])
        output = model.predict(inputs, conditions)
        reference_key, target_key = (("undeformed_tsdf", "target_tsdf") if kind == "tsdf"
                                     else ("undeformed_fraction", "target_fraction"))
        reference = torch.from_numpy(np.stack([r[reference_key] for r in rows]))
        target = torch.from_numpy(np.stack([r[target_key] for r in rows]))
        predicted = max_deflection_voxels_torch(reference, torch.from_numpy(output), kind)
        truth = max_deflection_voxels_torch(reference, target, kind)
        errors.extend(torch.abs(predicted - truth).tolist())
        occupied = np.asarray(model.occupancy(output), dtype=bool)
        for k, row in enumerate(rows):
            ious.append(metrics.iou(occupied[k], row["target_binary"]))
            unseen.append(metrics.unseen_iou(occupied[k], row["target_binary"], row["input"]))
            surface.append(metrics.surface_ratio(occupied[k], row["target_binary"]))
            chamfer.append(metrics.chamfer_distance_m(occupied[k], row["target_binary"],
                                                      dataset.grid) / dataset.grid.pitch_m)
            if model.calibration is not None:
                predicted_m.append(max_deflection(row[reference_key], output[k], dataset.grid,
                                                  kind).max_m)
    intervals = {} if model.calibration is None else interval_metrics(
        model.calibration, dataset, indices, predicted_m)
    return {
        "test/deflection_error_vox": _finite_mean(errors),
        "test/iou": float(np.mean(ious)),
        "test/unseen_iou": _finite_mean(unseen),
        "test/surface_ratio": _finite_mean(surface),
        "test/chamfer_vox": _finite_mean(chamfer),
        "test/n": float(len(indices)),
        PER_SAMPLE_KEY: [float(e) if np.isfinite(e) else None for e in errors],
        **intervals,
    }


def interval_metrics(calibration, dataset, indices, predicted_m) -> dict:
    """{"test/coverage", "test/interval_width_cm", "test/verdict_accuracy",
    "test/verdicts_uncertain", "test/unsafe_called_safe"}: the fraction of test samples whose
    FEM max deflection lies in the calibrated interval around the prediction, the intervals'
    mean full width (NaN when every one is unbounded: a margin from too few samples), and the
    three-way verdicts at the robot's clearance (`planning.safety`): the share decided and
    agreeing with the FEM, the share uncertain, and how many the FEM calls unsafe were called
    safe. Refuses a margin measured on any of these samples."""
    from defonet.evaluation.coverage import check_disjoint
    from defonet.evaluation.scenarios import CLEARANCE_M
    from defonet.models.calibration import covered
    from defonet.planning.safety import SAFE, UNCERTAIN, UNSAFE, assess

    entries = [dataset.samples_meta[i] for i in indices]
    check_disjoint(calibration, [e["name"] for e in entries], "the trial's generator.pt")
    conditions = [e.get("condition", {}) for e in entries]
    fem_m = [float(e.get("meta", {}).get("max_deflection_m", np.nan)) for e in entries]
    half_m = np.asarray([calibration.half_width_m(p, c)
                         for p, c in zip(predicted_m, conditions, strict=True)])
    statuses = [assess(p, CLEARANCE_M, h, calibration.confidence).status
                for p, h in zip(predicted_m, half_m, strict=True)]
    fem_unsafe = [bool(np.isfinite(f) and f >= CLEARANCE_M) for f in fem_m]
    right = [(s == SAFE and not u) or (s == UNSAFE and u)
             for s, u in zip(statuses, fem_unsafe, strict=True)]
    return {"test/coverage": float(np.mean(covered(calibration, predicted_m, fem_m, conditions))),
            "test/interval_width_cm": _finite_mean(200.0 * half_m),
            "test/verdict_accuracy": float(np.mean(right)),
            "test/verdicts_uncertain": float(np.mean([s == UNCERTAIN for s in statuses])),
            "test/unsafe_called_safe": float(sum(s == SAFE and u for s, u in zip(
                statuses, fem_unsafe, strict=True)))}


def _finite_mean(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")
