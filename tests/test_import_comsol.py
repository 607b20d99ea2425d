"""COMSOL regular-grid sweep exports → defonet dataset, on small fixture exports (8³)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from defonet.config import compose
from defonet.data.dataset import open_dataset
from defonet.data.importers import import_dataset
from defonet.data.importers.comsol import import_comsol, read_comsol_export
from defonet.errors import DataError, UserError
from factories import comsol_options

RES = 8
PITCH_M = 0.01
FIRST_CENTRE_M = np.array([-0.035, 0.1, 0.2])  # centres of voxel 0 on each axis


def plank(sag_voxels: int) -> np.ndarray:
    """A 6×4×2 plank whose middle columns sit `sag_voxels` lower."""
    grid = np.zeros((RES,) * 3, dtype=bool)
    grid[1:7, 2:6, 4:6] = True
    if sag_voxels:
        grid[3:5, 2:6, :] = False
        grid[3:5, 2:6, 4 - sag_voxels : 6 - sag_voxels] = True
    return grid


def write_export(
    path: Path, columns: list[np.ndarray], *, shuffle_rng=None, header_lines=9, resolution=RES
) -> Path:
    """Rows x fastest, then y, then z (COMSOL's order); value 1 inside, NaN outside."""
    iz, iy, ix = np.meshgrid(*[np.arange(resolution)] * 3, indexing="ij")
    ijk = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1)
    xyz = FIRST_CENTRE_M + ijk * PITCH_M
    values = np.stack([np.where(c[tuple(ijk.T)], 1.0, np.nan) for c in columns], axis=1)
    rows = np.concatenate([xyz, values], axis=1)
    if shuffle_rng is not None:
        rows = rows[shuffle_rng.permutation(len(rows))]
    header = [
        "% Model: fixture.mph",
        "% Version: COMSOL 5.3",
        "% Date: today",
        "% Dimension: 3",
        f"% Nodes: {len(rows)}",
        f"% Expressions: {len(columns)}",
        "% Description: indicator",
        "% Length unit: m",
    ][: header_lines - 1]
    labels = "  ".join(["x", "y", "z"] + [f"ind (1) @ F={10 * k}" for k in range(len(columns))])
    lines = header + [f"% {labels}"] + [" ".join(f"{v:.6g}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_csv(path: Path, rows: list[dict]) -> Path:
    keys = list(rows[0])
    path.write_text("\n".join([",".join(keys)] + [",".join(str(r[k]) for k in keys) for r in rows]))
    return path


@pytest.fixture
def sweep(tmp_path):
    export = write_export(tmp_path / "sweep.txt", [plank(0), plank(1), plank(2), plank(3)])
    conditions = write_csv(
        tmp_path / "sweep.csv",
        [
            {"name": "f10", "split": "train", "force_n": 10.0, "material": "plywood"},
            {"name": "f20", "split": "val", "force_n": 20.0, "material": "plywood"},
            {"name": "f30", "split": "test", "force_n": 30.0, "material": "aluminium"},
        ],
    )
    return export, conditions


OPTIONS = comsol_options(expect_resolution=RES, undeformed_column=0)


def test_grid_spec_comes_from_the_coordinates(sweep):
    export = read_comsol_export(sweep[0], OPTIONS)
    assert export.grid.resolution == RES
    assert export.grid.pitch_m == pytest.approx(PITCH_M)
    np.testing.assert_allclose(export.grid.origin_m, FIRST_CENTRE_M - PITCH_M / 2, atol=1e-9)
    np.testing.assert_allclose(export.grid.centres_m(0)[0], FIRST_CENTRE_M[0], atol=1e-9)
    assert export.column_labels[1] == "ind (1) @ F=10"


def test_one_sample_per_sweep_column_with_conditions(sweep, tmp_path):
    dataset = open_dataset(import_comsol(*sweep, tmp_path / "ds", OPTIONS))
    assert [m["name"] for m in dataset.samples_meta] == ["f10", "f20", "f30"]
    assert dataset.manifest["splits"] == {"train": 1, "val": 1, "test": 1}
    material = next(f for f in dataset.condition_fields if f.name == "material")
    assert material.kind == "categorical" and material.categories == ("aluminium", "plywood")
    matrix = dataset.condition_matrix()
    np.testing.assert_allclose(matrix[:, 0], [10, 20, 30])
    np.testing.assert_allclose(matrix[:, 1], [1, 1, 0])  # index into the categories
    for index, sag in enumerate((1, 2, 3)):
        arrays = dataset.arrays(index)
        assert np.array_equal(arrays["target_binary"], plank(sag))
        assert np.array_equal(arrays["input"], plank(0))
        assert np.array_equal(arrays["undeformed_binary"], plank(0))
        assert np.array_equal(arrays["target_tsdf"] < 0.5, plank(sag))
        assert dataset.samples_meta[index]["meta"]["column"] == index + 1


def test_voxels_are_placed_by_coordinates_not_row_order(sweep, tmp_path, rng):
    shuffled = write_export(
        tmp_path / "shuffled.txt", [plank(0), plank(1), plank(2), plank(3)], shuffle_rng=rng
    )
    ordered = read_comsol_export(sweep[0], OPTIONS)
    scrambled = read_comsol_export(shuffled, OPTIONS)
    assert np.array_equal(ordered.occupancy, scrambled.occupancy)


def test_condition_count_mismatch_is_one_line(sweep, tmp_path):
    export, _ = sweep
    short = write_csv(tmp_path / "short.csv", [{"force_n": 10}, {"force_n": 20}])
    with pytest.raises(
        DataError,
        match=r"short.csv has 2 condition rows but sweep.txt has 3 "
        r"sweep columns besides undeformed column 0",
    ):
        import_comsol(export, short, tmp_path / "ds", OPTIONS)
    assert not (tmp_path / "ds").exists()


def test_separate_undeformed_export_and_yaml_conditions(tmp_path):
    export = write_export(tmp_path / "deformed.txt", [plank(1), plank(2)])
    reference = write_export(tmp_path / "undeformed.txt", [plank(0)])
    conditions = tmp_path / "c.yaml"
    conditions.write_text(
        yaml.safe_dump(
            {
                "fields": [{"name": "force_n", "unit": "N"}],
                "samples": [{"force_n": 5.0}, {"force_n": 9.0}],
            }
        )
    )
    options = comsol_options(expect_resolution=RES, val_fraction=0.0, test_fraction=0.5, seed=3)
    dataset = open_dataset(
        import_comsol(export, conditions, tmp_path / "ds", options, undeformed_path=reference)
    )
    assert dataset.condition_fields[0].unit == "N"
    assert sorted(dataset.manifest["splits"].items()) == [("test", 1), ("train", 1)]
    assert np.array_equal(dataset.arrays(0)["undeformed_binary"], plank(0))
    assert np.array_equal(dataset.arrays(1)["target_binary"], plank(2))
    assert [m["name"] for m in dataset.samples_meta] == ["deformed-col000", "deformed-col001"]


def test_grid_other_than_expected_is_refused(sweep):
    with pytest.raises(DataError, match=r"the grid is 8³, expected 64³"):
        read_comsol_export(sweep[0], comsol_options())


def test_ragged_rows_and_non_cubic_grids_are_refused(sweep, tmp_path):
    text = sweep[0].read_text().splitlines()
    text[20] = text[20] + " 1.0"
    ragged = tmp_path / "ragged.txt"
    ragged.write_text("\n".join(text))
    with pytest.raises(DataError, match="ragged.txt: rows do not all hold the same"):
        read_comsol_export(ragged, OPTIONS)
    flat = tmp_path / "flat.txt"
    # drop the top z layer: an 8×8×7 grid
    data = [
        line
        for line in sweep[0].read_text().splitlines()
        if line.startswith("%") or abs(float(line.split()[2]) - (0.2 + 7 * PITCH_M)) > 1e-6
    ]
    flat.write_text("\n".join(data))
    with pytest.raises(DataError, match="8×8×7; defonet grids are cubic"):
        read_comsol_export(flat, OPTIONS)


def test_missing_undeformed_choice_is_a_user_error(sweep, tmp_path):
    with pytest.raises(UserError, match="undeformed_column"):
        import_comsol(*sweep, tmp_path / "ds", comsol_options(expect_resolution=RES))


def test_hydra_source_comsol(sweep, tmp_path):
    export, conditions = sweep
    cfg = compose(
        "import_dataset",
        [
            "source=comsol",
            f"path={export}",
            f"out={tmp_path / 'ds'}",
            f"source.conditions={conditions}",
            "source.undeformed_column=0",
            f"source.expect_resolution={RES}",
        ],
    )
    summary = import_dataset(cfg)
    assert summary["samples"] == 3 and summary["splits"] == {"train": 1, "val": 1, "test": 1}


def test_coordinates_rounded_in_the_text_still_make_one_grid(sweep, tmp_path):
    lines = sweep[0].read_text().splitlines()
    jittered = []
    for number, line in enumerate(lines):
        if line.startswith("%") or number % 3:
            jittered.append(line)
            continue
        x, rest = line.split(" ", 1)
        jittered.append(f"{float(x) * (1 + 1e-9):.12g} {rest}")
    path = tmp_path / "jittered.txt"
    path.write_text("\n".join(jittered))
    export = read_comsol_export(path, OPTIONS)
    assert np.array_equal(export.occupancy, read_comsol_export(sweep[0], OPTIONS).occupancy)
