"""3D-PhysNet TFRecords → defonet dataset, on fixture files written here (tiny grids)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from defonet.config import compose
from defonet.data.dataset import open_dataset
from defonet.data.importers import import_dataset
from defonet.data.importers.physnet import (
    import_physnet,
    resolve_tfrecord_inputs,
    tsdf_from_binary,
)
from defonet.data.importers.tfrecord import write_records
from defonet.errors import DataError, UserError
from factories import physnet_options
from physnet_support import physnet_example, write_physnet_dir

ROOT = Path(__file__).resolve().parents[1]
RES = 12


@pytest.fixture
def physnet_dir(tmp_path) -> Path:
    return write_physnet_dir(tmp_path / "physnet")


def small_options(**changes):
    return physnet_options(**{"resolution": RES, "val_fraction": 0.2, **changes})


def test_import_keeps_file_splits_and_carves_val_from_train(physnet_dir, tmp_path):
    out = import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options())
    dataset = open_dataset(out)
    assert dataset.manifest["splits"] == {"train": 8, "val": 2, "test": 3}
    file_split = {m["name"]: m["meta"]["file_split"] for m in dataset.samples_meta}
    assert all(
        file_split[m["name"]] == "train" for m in dataset.samples_meta if m["split"] == "val"
    )
    assert sorted(m["name"] for m in dataset.samples_meta if m["split"] == "test") == [
        "3D_output11_5",
        "3D_output19_5",
        "3D_output3_5",
    ]
    # The same seed chooses the same val samples; another seed another set.
    again = open_dataset(
        import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds2", small_options())
    )
    assert again.manifest["samples"] == dataset.manifest["samples"]
    other = open_dataset(
        import_physnet(
            resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds3", small_options(seed=7)
        )
    )
    val = {m["name"] for m in dataset.samples_meta if m["split"] == "val"}
    val_other = {m["name"] for m in other.samples_meta if m["split"] == "val"}
    assert len(val_other) == 2 and val_other != val


def test_grids_and_conditions_follow_the_records(physnet_dir, tmp_path):
    dataset = open_dataset(
        import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options())
    )
    assert dataset.grid.resolution == RES
    assert [f.name for f in dataset.condition_fields] == [
        "label_0",
        "label_1",
        "label_2",
        "label_3",
    ]
    assert dataset.manifest["provenance"]["varying_label_columns"] == [1, 2]
    for index, entry in enumerate(dataset.samples_meta):
        arrays = dataset.arrays(index)
        level_a, level_b = entry["meta"]["label_origin"][1:3]
        np.testing.assert_allclose(
            arrays["condition"], [1, (level_a - 1) / 19, (level_b - 1) / 19, 1], rtol=1e-6
        )
        # input = undeformed = the full bar; the target's middle sags by level_b // 3 voxels
        assert np.array_equal(arrays["input"], arrays["undeformed_binary"])
        assert arrays["undeformed_binary"].sum() == 8 * 3 * 3
        sag = int(level_b) // 3
        top_middle = np.flatnonzero(arrays["target_binary"][6, 5]).max()
        top_end = np.flatnonzero(arrays["target_binary"][2, 5]).max()
        assert top_end - top_middle == sag
        assert np.array_equal(arrays["target_fraction"] > 0.5, arrays["target_binary"])


def test_derived_tsdf_thresholds_back_to_the_binary_grid(physnet_dir, tmp_path):
    dataset = open_dataset(
        import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options())
    )
    arrays = dataset.arrays(0)
    for kind in ("target", "undeformed"):
        binary, tsdf = arrays[f"{kind}_binary"], arrays[f"{kind}_tsdf"]
        # the occupancy rule of TSDF models (below half a voxel) gives back the binary grid
        assert np.array_equal(tsdf < 0.5, binary)
        assert np.all(np.abs(tsdf - 0.5) >= 0.5 - 1e-3)  # half a voxel of margin (float16)
    assert "derived" in dataset.manifest["provenance"]["tsdf"]


def test_tsdf_from_binary_puts_the_surface_on_the_outer_voxel_centres():
    binary = np.zeros((16, 16, 16), dtype=bool)
    binary[4:12, 4:12, 6:10] = True  # occupied layers z = 6..9: outer centres at 6.5 and 9.5
    tsdf = tsdf_from_binary(binary, truncation_voxels=3.0)
    centres_z = np.arange(16) + 0.5
    # along a vertical line through the middle, the top and bottom layers are nearest
    expected = np.where(centres_z > 8, centres_z - 9.5, 6.5 - centres_z)
    expected = np.clip(expected, -3, 3)
    np.testing.assert_allclose(tsdf[8, 8], expected, atol=1e-6)
    np.testing.assert_allclose(tsdf[8, 8, 6:10], [0.0, -1.0, -1.0, 0.0], atol=1e-6)
    # off a corner the distance is Euclidean to the corner voxel's centre
    assert tsdf[3, 3, 10] == pytest.approx(np.sqrt(3.0))
    assert tsdf.max() == pytest.approx(3.0) and tsdf.min() >= -3.0


def test_unknown_feature_key_is_one_line(physnet_dir, tmp_path):
    write_records(
        physnet_dir / "test.tfrecord", [physnet_example(3, 5, "odd", extra={"pressure": b"\x00"})]
    )
    with pytest.raises(
        DataError, match=r"test.tfrecord record 0: unknown feature keys \['pressure'\]"
    ):
        import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options())
    assert not (tmp_path / "ds").exists()
    out = import_physnet(
        resolve_tfrecord_inputs(physnet_dir),
        tmp_path / "ok",
        small_options(allow_unknown_keys=True),
    )
    assert open_dataset(out).manifest["splits"]["test"] == 1


def test_indices_outside_the_configured_grid_are_refused(physnet_dir, tmp_path):
    with pytest.raises(DataError, match=r"outside the 8³ grid"):
        import_physnet(
            resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options(resolution=8)
        )


def test_truncated_file_is_one_line(physnet_dir, tmp_path):
    path = physnet_dir / "train.tfrecord"
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(DataError, match="truncated"):
        import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options())


def test_no_deformation_baseline_iou_is_preserved(physnet_dir, tmp_path):
    """IoU(input, target) on the imported test split equals the IoU of the raw index sets."""
    dataset = open_dataset(
        import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "ds", small_options())
    )
    for index in dataset.indices("test"):
        arrays = dataset.arrays(index)
        iou = (arrays["input"] & arrays["target_binary"]).sum() / (
            arrays["input"] | arrays["target_binary"]
        ).sum()
        level_b = int(dataset.samples_meta[index]["meta"]["label_origin"][2])
        sag = level_b // 3  # the middle 4 of 8 columns move down by `sag` of 3 voxels
        moved = 4 * 3 * min(sag, 3)
        assert iou == pytest.approx((72 - moved) / (72 + moved))


def test_hydra_entry_imports_and_reports_errors_in_one_line(physnet_dir, tmp_path):
    cfg = compose(
        "import_dataset",
        [f"path={physnet_dir}", f"out={tmp_path / 'ds'}", f"source.resolution={RES}"],
    )
    summary = import_dataset(cfg)
    assert summary["splits"] == {"train": 9, "val": 1, "test": 3}
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "src" / "import_dataset.py"),
            "source=tfrecord",
            f"path={tmp_path / 'missing.tfrecord'}",
            f"out={tmp_path / 'x'}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "missing.tfrecord" in result.stderr


def test_condition_columns_keep_only_the_chosen_labels(physnet_dir, tmp_path):
    out = import_physnet(
        resolve_tfrecord_inputs(physnet_dir),
        tmp_path / "ds",
        small_options(condition_columns=(1, 2)),
    )
    dataset = open_dataset(out)
    assert [f.name for f in dataset.condition_fields] == ["label_1", "label_2"]
    for index, entry in enumerate(dataset.samples_meta):
        np.testing.assert_allclose(
            dataset.condition_matrix([index])[0], entry["meta"]["label"][1:3]
        )
    with pytest.raises(UserError, match="condition_columns"):
        import_physnet(
            resolve_tfrecord_inputs(physnet_dir),
            tmp_path / "bad",
            small_options(condition_columns=(4,)),
        )


def test_same_files_and_seed_give_byte_identical_datasets(physnet_dir, tmp_path):
    first = import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "a", small_options())
    second = import_physnet(resolve_tfrecord_inputs(physnet_dir), tmp_path / "b", small_options())
    names = sorted(p.name for p in first.iterdir())
    assert names == sorted(p.name for p in second.iterdir())
    for name in names:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name


def test_split_of_an_unnamed_file_must_be_given(physnet_dir, tmp_path):
    single = tmp_path / "sweep.tfrecord"
    single.write_bytes((physnet_dir / "test.tfrecord").read_bytes())
    with pytest.raises(UserError, match="cannot tell the split of sweep.tfrecord"):
        resolve_tfrecord_inputs(single)
    assert resolve_tfrecord_inputs(single, split="test") == [(single, "test")]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match=r"no \*.tfrecord files"):
        resolve_tfrecord_inputs(empty)
