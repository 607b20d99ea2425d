"""A trained model's record, `reports/training/<model>.json`: what a rerun is checked against.

The evaluation writes one per scored checkpoint (the IcGAN and its autoencoder) when
`evaluate.training_report_dir` is set, as the pipeline does. It joins what the training recorded
in `train_metrics.json` (the digest of the exported weights, the CPU, the epochs and steps, the
validation curve) with the test figures just measured. The file holds nothing that varies from
run to run for the same weights (no paths, no run ids, no wall-clock seconds), so a rerun on a
machine with the same CPU model reproduces it byte for byte, and `git diff` shows any drift.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from defonet import outputs
from defonet.evaluation.markdown import json_safe

#: The test figures copied from a method's summary (the others stay in metrics.json).
TEST_KEYS = ("deflection_error_vox_mean", "deflection_error_vox_max", "deflection_error_m_mean",
             "iou_mean", "unseen_iou_mean", "surface_ratio_mean", "chamfer_m_mean")
#: The interval figures copied from a method's coverage summary.
INTERVAL_KEYS = ("nominal", "coverage", "n", "width_at_clearance_cm", "verdicts",
                 "fem_unsafe_called_safe")
#: What the training recorded that identifies the model and how it was trained.
TRAINING_KEYS = ("weights_sha256", "cpu", "torch", "steps", "epochs_run", "best_epoch",
                 "monitor", "best_value")


def validation_curve(train_metrics: Mapping) -> list[dict]:
    """(epoch, monitored value) per validation, the initial weights' (epoch -1) first."""
    monitor = train_metrics.get("monitor")
    return [{"epoch": entry["epoch"], "value": entry.get(monitor)}
            for entry in sorted(train_metrics.get("history", []), key=lambda e: e["epoch"])
            if monitor in entry]


#: The plateau rule: the best validation in the last quarter of the epochs is within 5 % (or
#: 0.02 voxel) of the overall best, so the exported model is a plateau, not a lucky epoch.
PLATEAU_RELATIVE = 0.05
PLATEAU_ABSOLUTE = 0.02


def on_plateau(curve: list[dict], mode: str = "min") -> bool | None:
    """The plateau rule over a validation curve (the initial weights' entry counts for the
    overall best, not as a trained epoch); None without trained epochs."""
    trained = [e["value"] for e in curve if e["epoch"] >= 0 and e["value"] is not None]
    every = [e["value"] for e in curve if e["value"] is not None]
    if not trained:
        return None
    tail = trained[-max(1, round(len(trained) / 4)):]
    best, best_tail = (min(every), min(tail)) if mode == "min" else (max(every), max(tail))
    gap = abs(best_tail - best)
    return bool(gap <= max(PLATEAU_ABSOLUTE, PLATEAU_RELATIVE * abs(best)))


def training_record(model_dir: Path, dataset_hash: str, test: Mapping,
                    interval: Mapping | None) -> dict:
    """The record of the model in `model_dir` (its train_metrics.json) with its test figures."""
    path = Path(model_dir) / "train_metrics.json"
    try:
        trained = json.loads(path.read_text())
    except FileNotFoundError:
        trained = {}
    record = {"model": Path(model_dir).name, "dataset_hash": dataset_hash,
              **{key: trained.get(key) for key in TRAINING_KEYS},
              "validation_curve": validation_curve(trained),
              "plateau": on_plateau(validation_curve(trained), trained.get("monitor_mode", "min")),
              "test": {key: test[key] for key in TEST_KEYS if key in test}}
    if interval and interval.get("calibrated"):
        record["test"]["interval"] = {key: interval[key] for key in INTERVAL_KEYS
                                      if key in interval}
    return record


def write_training_records(out_dir: Path, records: list[dict]) -> list[Path]:
    """Each record to `<out_dir>/<model>.json` (atomic, sorted keys)."""
    written = []
    for record in records:
        path = Path(out_dir) / f"{record['model']}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(json_safe(record), indent=1, sort_keys=True, allow_nan=False) + "\n"
        outputs.write_bytes_atomic(path, text.encode())
        written.append(path)
    return written
