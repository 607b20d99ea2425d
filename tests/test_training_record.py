"""reports/training/<model>.json: the identity a rerun is checked against, and the plateau rule."""

from __future__ import annotations

import json

import pytest

from defonet.evaluation.training_record import (
    on_plateau,
    training_record,
    validation_curve,
    write_training_records,
)


def curve(*values, initial=None):
    out = [] if initial is None else [{"epoch": -1, "value": initial}]
    return out + [{"epoch": i, "value": v} for i, v in enumerate(values)]


def test_a_lucky_epoch_is_no_plateau():
    # The capped bridge IcGAN's curve: its best, the third epoch, never came back.
    assert on_plateau(curve(0.74, 0.64, 0.41, 0.46, 0.72, 0.47, 0.47, 0.47)) is False


def test_a_curve_that_settles_is_a_plateau_by_either_tolerance():
    assert on_plateau(curve(0.9, 0.5, 0.31, 0.30, 0.305, 0.31, 0.30, 0.302)) is True
    # 0.02 voxel absolute, where 5 % of a small best is tighter.
    assert on_plateau(curve(0.5, 0.2, 0.10, 0.15, 0.13, 0.12, 0.118, 0.119)) is True
    assert on_plateau(curve(0.5, 0.2, 0.10, 0.15, 0.13, 0.13, 0.125, 0.13)) is False


def test_the_initial_weights_count_for_the_best_not_as_a_trained_epoch():
    # A fine-tune that never beats its autoencoder but stays within tolerance of it.
    assert on_plateau(curve(0.11, 0.12, 0.115, 0.112, initial=0.10)) is True
    assert on_plateau(curve(0.2, 0.2, 0.2, 0.2, initial=0.10)) is False
    assert on_plateau(curve(initial=0.1)) is None
    assert on_plateau(curve(0.5, 0.8, 0.9, 0.91), mode="max") is True


def test_the_record_joins_training_and_test_without_paths_or_timings(tmp_path):
    model = tmp_path / "bridge"
    model.mkdir()
    trained = {"monitor": "val/deflection_error_vox", "monitor_mode": "min", "best_value": 0.1,
               "best_epoch": 1, "epochs_run": 2, "weights_sha256": "ab" * 32, "cpu": "X (2 cores)",
               "torch": "2.13.0", "steps": 132, "train_seconds": 12.5, "samples_per_s": 20.0,
               "history": [{"epoch": 1, "val/deflection_error_vox": 0.1, "train/loss": 1.0},
                           {"epoch": -1, "val/deflection_error_vox": 0.2},
                           {"epoch": 0, "val/deflection_error_vox": 0.15}]}
    (model / "train_metrics.json").write_text(json.dumps(trained))
    test = {"deflection_error_vox_mean": 0.09, "iou_mean": 0.8, "location_error_m_mean": 0.01}
    interval = {"calibrated": True, "coverage": 0.9, "n": 40, "width_at_clearance_cm": 0.7,
                "verdicts": {"safe": 30, "unsafe": 6, "uncertain": 4}, "quantile": 0.3}
    record = training_record(model, "d" * 64, test, interval)
    assert record["model"] == "bridge" and record["weights_sha256"] == "ab" * 32
    assert [e["epoch"] for e in record["validation_curve"]] == [-1, 0, 1]
    assert record["validation_curve"][0]["value"] == 0.2 and record["plateau"] is True
    assert record["test"]["deflection_error_vox_mean"] == 0.09
    assert "location_error_m_mean" not in record["test"]
    assert record["test"]["interval"]["width_at_clearance_cm"] == 0.7
    text = json.dumps(record)
    assert str(tmp_path) not in text and "train_seconds" not in text and "samples_per_s" not in text
    [path] = write_training_records(tmp_path / "reports", [record])
    assert path.name == "bridge.json" and json.loads(path.read_text()) == record
    # Written twice from the same inputs: the same bytes.
    first = path.read_bytes()
    write_training_records(tmp_path / "reports", [training_record(model, "d" * 64, test, interval)])
    assert path.read_bytes() == first


@pytest.mark.parametrize("interval", [None, {"calibrated": False, "note": "none"}])
def test_an_uncalibrated_model_claims_no_interval(tmp_path, interval):
    record = training_record(tmp_path, "d" * 64, {"iou_mean": 0.5}, interval)
    assert "interval" not in record["test"] and record["validation_curve"] == []
    assert validation_curve({}) == []
