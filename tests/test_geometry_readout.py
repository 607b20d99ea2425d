"""Surface-height and deflection readouts from TSDF / fraction / binary grids, numpy and torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from defonet.errors import UserError
from defonet.geometry.grid import GridSpec
from defonet.geometry.readout import (
    max_deflection,
    max_deflection_voxels_torch,
    surface_heights_m,
)
from defonet.geometry.voxelize import voxelize_mesh

GRID = GridSpec(32, (-0.05, -0.35, -0.35), 0.7 / 32)
LENGTH_M, WIDTH_M, THICKNESS_M = 0.6, 0.3, 0.03


def plank(shift_z_m: float = 0.0) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(LENGTH_M, WIDTH_M, THICKNESS_M))
    box.apply_translation((LENGTH_M / 2, 0.0, -THICKNESS_M / 2 + shift_z_m))
    return box


def sagging_plank(max_sag_m: float, peak_x_m: float) -> trimesh.Trimesh:
    """A plank bent down along a parabola through 0 at both ends with its vertex at peak_x_m."""
    mesh = plank()
    for _ in range(5):
        mesh = mesh.subdivide()
    x = mesh.vertices[:, 0]
    left = np.clip(x / peak_x_m, 0, 1)
    right = np.clip((LENGTH_M - x) / (LENGTH_M - peak_x_m), 0, 1)
    sag = max_sag_m * np.where(x <= peak_x_m, 1 - (1 - left) ** 2, 1 - (1 - right) ** 2)
    vertices = mesh.vertices.copy()
    vertices[:, 2] -= sag
    return trimesh.Trimesh(vertices, mesh.faces, process=False)


def test_top_height_of_a_plank_from_each_readout():
    grids = voxelize_mesh(plank(), GRID)
    inner = (slice(6, 24), slice(12, 20))
    tsdf = surface_heights_m(grids.tsdf, GRID, "tsdf")[inner]
    fraction = surface_heights_m(grids.fraction, GRID, "fraction")[inner]
    binary = surface_heights_m(grids.binary, GRID, "binary")[inner]
    assert np.max(np.abs(tsdf)) < 0.05 * GRID.pitch_m
    assert np.max(np.abs(fraction)) < 0.05 * GRID.pitch_m
    assert np.all((binary >= 0) & (binary < GRID.pitch_m + 1e-12))  # quantised upwards
    empty = surface_heights_m(grids.tsdf, GRID, "tsdf")
    assert np.isnan(empty[0, 0]) and np.isnan(empty[:, 0]).all()


@pytest.mark.parametrize("shift_vox", [0.3, 0.7, 1.45])
def test_shifting_a_plank_down_reads_as_that_deflection(shift_vox):
    before = voxelize_mesh(plank(), GRID)
    after = voxelize_mesh(plank(-shift_vox * GRID.pitch_m), GRID)
    tsdf = max_deflection(before.tsdf, after.tsdf, GRID, "tsdf")
    assert tsdf.max_voxels == pytest.approx(shift_vox, abs=0.05)
    assert tsdf.max_m == pytest.approx(shift_vox * GRID.pitch_m, abs=0.05 * GRID.pitch_m)
    fraction = max_deflection(before.fraction, after.fraction, GRID, "fraction")
    assert fraction.max_voxels == pytest.approx(shift_vox, abs=0.05)
    # binary can only see whole voxels
    binary = max_deflection(before.binary, after.binary, GRID, "binary")
    assert (
        min(
            abs(binary.max_voxels - np.floor(shift_vox)),
            abs(binary.max_voxels - np.ceil(shift_vox)),
        )
        < 1e-9
    )


def test_parabolic_sag_reads_its_maximum_and_location():
    sag_m, peak_x_m = 2.4 * GRID.pitch_m, 0.22
    before = voxelize_mesh(plank(), GRID)
    after = voxelize_mesh(sagging_plank(sag_m, peak_x_m), GRID)
    result = max_deflection(before.tsdf, after.tsdf, GRID, "tsdf")
    assert result.max_m == pytest.approx(sag_m, abs=0.1 * GRID.pitch_m)
    assert abs(result.x_m - peak_x_m) <= 1.5 * GRID.pitch_m
    assert abs(result.y_m) < WIDTH_M / 2
    profile = result.profile_m[np.isfinite(result.profile_m)]
    assert profile.max() == pytest.approx(result.max_m)
    # sag falls off towards the supports
    assert profile[0] < 0.5 * sag_m and profile[-1] < 0.5 * sag_m


def test_torch_readout_equals_numpy_for_every_kind():
    before = voxelize_mesh(plank(), GRID)
    afters = [voxelize_mesh(sagging_plank(s * GRID.pitch_m, 0.3), GRID) for s in (0.4, 1.7)]
    empty = np.zeros(GRID.shape, np.float32)
    for kind, field in (("tsdf", "tsdf"), ("fraction", "fraction"), ("binary", "binary")):
        und = np.stack([getattr(before, field)] * 3).astype(np.float32)
        deformed = [getattr(a, field).astype(np.float32) for a in afters]
        deformed.append(empty + (3.0 if kind == "tsdf" else 0.0))
        dfm = np.stack(deformed)
        got = max_deflection_voxels_torch(torch.from_numpy(und), torch.from_numpy(dfm), kind)
        assert got.shape == (3,)
        expected = [max_deflection(und[i], dfm[i], GRID, kind).max_voxels for i in range(3)]
        assert np.allclose(got[:2].numpy(), expected[:2], atol=1e-4)
        assert np.isnan(got[2]) and np.isnan(expected[2])


def test_bad_kind_and_shape_are_user_errors():
    with pytest.raises(UserError, match="kind"):
        surface_heights_m(np.zeros(GRID.shape), GRID, "centroid")
    with pytest.raises(UserError, match="shape"):
        surface_heights_m(np.zeros((4, 4, 4)), GRID, "tsdf")


def test_one_ragged_column_does_not_become_the_max_deflection():
    """A single column a voxel too low is an outlier of the prediction, not the body's sag."""
    import torch

    from defonet.geometry.readout import max_deflection, max_deflection_voxels_torch

    grid = GridSpec(16, (0.0, 0.0, 0.0), 0.01)
    z = (np.arange(16) + 0.5)[None, None, :]
    flat = np.broadcast_to(z - 8.0, grid.shape).astype(np.float32)  # top surface at 8 voxels
    sagged = flat + 0.4  # the whole top lowered by 0.4 voxel
    ragged = sagged.copy()
    ragged[7, 7, :] += 1.0  # one column another voxel lower
    plain = max_deflection(flat, ragged, grid, "tsdf", smoothing_voxels=0)
    robust = max_deflection(flat, ragged, grid, "tsdf")
    assert plain.max_voxels == pytest.approx(1.4, abs=0.05)
    assert robust.max_voxels == pytest.approx(0.4, abs=0.05)
    as_torch = max_deflection_voxels_torch(torch.from_numpy(flat)[None],
                                           torch.from_numpy(ragged)[None], "tsdf")
    assert float(as_torch[0]) == pytest.approx(robust.max_voxels, abs=1e-4)


def test_median_smoothing_equals_numpys_nanmedian_of_each_window(rng):
    import warnings

    from numpy.lib.stride_tricks import sliding_window_view

    from defonet.geometry.readout import median_smoothed

    for radius in (1, 2):
        sag = rng.normal(size=(2, 17, 13))
        sag[rng.random(sag.shape) < 0.35] = np.nan  # windows with 0..9 defined values
        sag[0, :4, :4] = np.nan  # an all-NaN window
        padded = np.pad(sag, [(0, 0), (radius, radius), (radius, radius)],
                        constant_values=np.nan)
        windows = sliding_window_view(padded, (2 * radius + 1,) * 2, axis=(-2, -1))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            expected = np.nanmedian(windows, axis=(-2, -1))
        expected = np.where(np.isnan(sag), np.nan, expected)
        np.testing.assert_array_equal(median_smoothed(sag, radius), expected)
    assert median_smoothed(sag, 0) is sag


def test_the_nine_value_sorting_network_sorts_every_input():
    """0-1 principle: a comparator network that sorts all 2⁹ binary inputs sorts any input."""
    from defonet.geometry.readout import SORT9

    bits = (np.arange(2**9)[:, None] >> np.arange(9)) & 1
    planes = [bits[:, i] for i in range(9)]
    for a, b in SORT9:
        planes[a], planes[b] = np.minimum(planes[a], planes[b]), np.maximum(planes[a], planes[b])
    np.testing.assert_array_equal(np.stack(planes, axis=1), np.sort(bits, axis=1))


def test_a_float32_tsdf_reads_exactly_like_its_float64_copy(rng):
    """The TSDF readout reads a float32 grid in place; only the gathered values go to
    float64, which must give the heights of the float64 copy bit for bit."""
    from defonet.geometry.readout import surface_heights_voxels

    r = 24
    z = np.arange(r) + 0.5
    surface = 9.0 + rng.normal(0, 2.0, size=(r, r, 1))
    tsdf = np.clip(z - surface, -3, 3).astype(np.float32)
    tsdf[:3, :3] = 3.0  # empty columns
    tsdf[5, 5, 12] = 0.2  # a thin body that holds no centre
    heights32 = surface_heights_voxels(tsdf, "tsdf")
    heights64 = surface_heights_voxels(tsdf.astype(np.float64), "tsdf")
    assert np.isnan(heights32[:3, :3]).all() and np.isfinite(heights32[6:, 6:]).all()
    np.testing.assert_array_equal(heights32, heights64)


@pytest.mark.parametrize("depth", [1, 7, 8, 63, 64, 65, 130])
def test_the_topmost_true_of_every_column_matches_a_plain_scan(rng, depth):
    """The bit-packed topmost index against a loop over z, for one and several 64-bit words."""
    from defonet.geometry.readout import _topmost

    mask = rng.random((6, 5, depth)) < rng.random((6, 5, 1))  # empty to full columns
    mask[0, 0] = False
    mask[0, 1] = True
    index, has = _topmost(mask)
    for column in np.ndindex(mask.shape[:2]):
        hits = np.flatnonzero(mask[column])
        assert has[column] == bool(len(hits))
        assert index[column] == (hits[-1] if len(hits) else 0)


def test_the_peak_of_the_median_map_is_found_without_filtering_every_column(rng):
    """`max_of_median_smoothed` (medians only where they can reach the maximum) gives the
    value and the first column `median_smoothed` + `np.nanargmax` give, ties included."""
    from defonet.geometry.readout import max_of_median_smoothed, median_smoothed

    checked = 0
    for trial in range(300):
        shape = tuple(rng.integers(1, 16, size=2))
        sag = rng.normal(size=shape)
        if trial % 3 == 0:
            sag = np.round(sag, 1)  # many equal medians
        if trial % 5 == 0:
            sag = np.full(shape, 0.5)  # every median equal: the first column must win
        sag[rng.random(shape) < rng.random()] = np.nan
        for radius in (0, 1, 2):
            full = median_smoothed(sag, radius)
            peak = max_of_median_smoothed(sag, radius)
            if np.isnan(full).all():
                assert peak is None
                continue
            ix, iy = np.unravel_index(np.nanargmax(full), shape)
            assert peak == (full[ix, iy], ix, iy)
            checked += 1
    assert checked > 300
