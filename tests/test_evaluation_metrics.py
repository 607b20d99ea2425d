"""Evaluation metrics on hand-made grids whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from defonet.evaluation import metrics
from defonet.geometry.grid import GridSpec

GRID = GridSpec(16, (0.0, 0.0, 0.0), 0.01)


def box(lower, upper, resolution=16):
    grid = np.zeros((resolution,) * 3, dtype=bool)
    grid[lower[0]:upper[0], lower[1]:upper[1], lower[2]:upper[2]] = True
    return grid


def test_iou_of_two_overlapping_boxes_is_their_volume_ratio():
    a = box((0, 0, 0), (4, 4, 4))  # 64 voxels
    b = box((2, 0, 0), (6, 4, 4))  # 64 voxels, overlap 2*4*4 = 32
    overlap, union = 2 * 4 * 4, 64 + 64 - 2 * 4 * 4
    assert metrics.iou(a, b) == pytest.approx(overlap / union)
    assert metrics.iou(a, a) == 1.0
    assert metrics.iou(a, box((8, 8, 8), (10, 10, 10))) == 0.0


def test_iou_of_two_empty_grids_is_perfect():
    empty = np.zeros((16,) * 3, dtype=bool)
    assert metrics.iou(empty, empty) == 1.0


def test_surface_of_a_solid_box_is_its_shell():
    solid = box((2, 2, 2), (7, 7, 7))  # 5³
    shell = metrics.surface_voxels(solid)
    assert shell.sum() == 5**3 - 3**3
    assert not shell[4, 4, 4]
    # A box touching the grid's border still has its border faces as surface.
    assert metrics.surface_voxels(box((0, 0, 0), (16, 16, 1))).all(where=box((0, 0, 0), (16, 16, 1)))


@pytest.mark.parametrize("shift_voxels", [1, 3])
def test_chamfer_of_a_plate_shifted_along_its_normal_is_the_shift(shift_voxels):
    # A one-voxel plate spanning the grid: every surface voxel's nearest partner is straight above.
    plate = box((0, 0, 4), (16, 16, 5))
    shifted = np.roll(plate, shift_voxels, axis=2)
    assert metrics.chamfer_distance_m(plate, shifted, GRID) == pytest.approx(
        shift_voxels * GRID.pitch_m)
    assert metrics.chamfer_distance_m(plate, plate, GRID) == 0.0


def test_chamfer_is_symmetric_and_undefined_for_an_empty_grid():
    a = box((2, 2, 2), (6, 6, 6))
    b = box((3, 2, 2), (9, 5, 6))
    assert metrics.chamfer_distance_m(a, b, GRID) == pytest.approx(
        metrics.chamfer_distance_m(b, a, GRID))
    assert math.isnan(metrics.chamfer_distance_m(a, np.zeros_like(a), GRID))


def test_deflection_scores_are_absolute_errors_in_metres_and_voxels():
    scores = metrics.deflection_scores(predicted_max_m=0.031, predicted_x_m=0.29,
                                       target_max_m=0.028, fem_max_m=0.025, fem_x_m=0.30,
                                       pitch_m=0.02)
    assert scores["deflection_error_m"] == pytest.approx(0.006)
    assert scores["deflection_error_vox"] == pytest.approx(0.006 / 0.02)
    assert scores["deflection_error_vs_target_vox"] == pytest.approx(0.003 / 0.02)
    assert scores["location_error_m"] == pytest.approx(0.01)


def slab_tsdf(top_m: np.ndarray, thickness_m: float, grid: GridSpec, truncation=3.0):
    """Vertical signed distance (voxel units) of a slab with top height `top_m[ix]`."""
    z = grid.centres_m(2)[None, None, :]
    top = np.asarray(top_m)[:, None, None]
    distance_m = np.maximum(z - top, (top - thickness_m) - z)
    tsdf = np.clip(distance_m / grid.pitch_m, -truncation, truncation).astype(np.float32)
    return np.broadcast_to(tsdf, grid.shape).copy()


def test_deflection_error_of_a_shifted_surface_is_the_shift():
    pytest.importorskip("defonet.geometry.readout")
    grid = GridSpec(16, (0.0, 0.0, -0.08), 0.01)
    x = grid.centres_m(0)
    flat = np.full(16, 0.0013)  # off the voxel-centre planes
    sag = 0.02 * np.sin(np.pi * x / 0.16)
    undeformed = slab_tsdf(flat, 0.012, grid)
    target = slab_tsdf(flat - sag, 0.012, grid)
    extra_m = 0.004  # the prediction sags 0.4 voxel further everywhere
    predicted = slab_tsdf(flat - sag - extra_m, 0.012, grid)
    binary = predicted < 0.5
    fem_max_m = float(sag.max())
    fem_x_m = float(x[np.argmax(sag)])
    observed = np.zeros(binary.shape, bool)
    scored = metrics.score_grid(predicted, binary, undeformed, target, target < 0.5, observed,
                                grid, "tsdf", fem_max_m, fem_x_m)
    assert scored.deflection_error_vs_target_m == pytest.approx(extra_m, abs=1e-4)
    assert scored.deflection_error_m == pytest.approx(extra_m, abs=1e-4)
    assert scored.deflection_error_vox == pytest.approx(extra_m / grid.pitch_m, abs=1e-2)
    assert scored.location_error_m <= grid.pitch_m
    profile = metrics.deflection_profile_m(undeformed, target, grid, "tsdf")
    np.testing.assert_allclose(profile, sag, atol=1e-4)


def test_unseen_iou_scores_only_what_the_view_did_not_observe():
    truth = np.zeros((12, 12, 12), bool)
    truth[2:10, 2:10, 2:6] = True              # a block; the view sees its top layer only
    observed = np.zeros_like(truth)
    observed[2:10, 2:10, 5] = True
    wrong_top = truth.copy()
    wrong_top[2:10, 2:10, 4:6] = False          # the seen top (and the layer under it) missing
    assert metrics.unseen_iou(wrong_top, truth, observed) == 1.0  # nothing unseen is wrong
    assert metrics.iou(wrong_top, truth) == pytest.approx(0.5)
    hollow = truth.copy()
    hollow[2:10, 2:10, 2:4] = False             # the unseen underside missing
    assert metrics.unseen_iou(hollow, truth, observed) == 0.0
    assert metrics.iou(hollow, truth) == pytest.approx(0.5)
    assert metrics.unseen_mask(observed)[5, 5, 3] and not metrics.unseen_mask(observed)[5, 5, 4]
    thin = np.zeros_like(truth)
    thin[2:10, 2:10, 5] = True                  # all of it seen: nothing to imagine
    assert np.isnan(metrics.unseen_iou(truth, thin, observed))


def test_surface_ratio_is_one_for_the_truth_and_grows_with_raggedness():
    truth = np.zeros((12, 12, 12), bool)
    truth[2:10, 2:10, 2:6] = True
    assert metrics.exposed_faces(truth) == 2 * (8 * 8 + 8 * 4 + 8 * 4)  # a box's area in faces
    assert metrics.surface_ratio(truth, truth) == 1.0
    ragged = truth.copy()
    ragged[2:10:2, 2:10:2, 5] = False           # pits in the top
    ragged[0, 0, 0] = True                      # and a floater
    assert metrics.surface_ratio(ragged, truth) > 1.1
    assert np.isnan(metrics.surface_ratio(truth, np.zeros_like(truth)))


def test_summarise_ignores_undefined_values_and_counts_them():
    rows = [{"e": 1.0}, {"e": 3.0}, {"e": math.nan}]
    summary = metrics.summarise(rows, ("e",))
    assert summary["e_mean"] == pytest.approx(2.0)
    assert summary["e_max"] == 3.0
    assert summary["e_undefined"] == 1
