"""The shared dataset format: round trip, determinism, atomicity, corruption, refusal."""

import json

import numpy as np
import pytest

from defonet.data.dataset import ConditionField, Dataset, Sample, open_dataset, write_dataset
from defonet.errors import DataError
from defonet.geometry.grid import GridSpec

GRID = GridSpec(8, (0.0, 0.0, 0.0), 0.01)
FIELDS = [ConditionField("force_n", unit="N"), ConditionField("material", "categorical", categories=("plywood", "aluminium"))]


def make_samples(count=5, seed=0):
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(count):
        frac = rng.random(GRID.shape).astype(np.float32)
        samples.append(Sample(
            name=f"s{i}", split="train" if i < 3 else "test",
            input_occupancy=rng.random(GRID.shape) > 0.7,
            target_fraction=frac, target_binary=frac > 0,
            undeformed_fraction=frac[::-1].copy(), undeformed_binary=frac[::-1] > 0.5,
            condition={"force_n": 10.0 * i, "material": "plywood" if i % 2 else "aluminium"},
            target_tsdf=(rng.random(GRID.shape).astype(np.float32) - 0.5) * 6,
            undeformed_tsdf=np.zeros(GRID.shape, np.float32),
            meta={"max_deflection_m": 0.001 * i},
        ))
    return samples


def test_round_trip_preserves_grids_conditions_and_meta(tmp_path):
    samples = make_samples()
    write_dataset(tmp_path / "ds", samples, GRID, FIELDS, samples_per_shard=2)
    ds = Dataset(tmp_path / "ds")
    assert len(ds) == 5 and len(ds.manifest["shards"]) == 3
    assert ds.indices("test") == [3, 4]
    assert ds.grid == GRID and ds.has_tsdf
    for i, original in enumerate(samples):
        back = ds.sample(i)
        np.testing.assert_array_equal(back.input_occupancy, original.input_occupancy)
        np.testing.assert_array_equal(back.target_binary, original.target_binary)
        np.testing.assert_allclose(back.target_fraction, original.target_fraction, atol=1e-3)
        np.testing.assert_allclose(back.target_tsdf, original.target_tsdf, atol=3e-3)
        assert back.condition == original.condition and back.meta == original.meta
    np.testing.assert_array_equal(ds.condition_matrix()[:, 0], [0, 10, 20, 30, 40])
    np.testing.assert_array_equal(ds.condition_matrix()[:, 1], [1, 0, 1, 0, 1])


def test_same_content_gives_identical_bytes(tmp_path):
    for name in ("a", "b"):
        write_dataset(tmp_path / name, make_samples(), GRID, FIELDS, samples_per_shard=2)
    for path in sorted((tmp_path / "a").iterdir()):
        assert path.read_bytes() == (tmp_path / "b" / path.name).read_bytes(), path.name


def test_corrupt_shard_is_refused_with_its_name(tmp_path):
    write_dataset(tmp_path / "ds", make_samples(), GRID, FIELDS, samples_per_shard=2)
    shard = tmp_path / "ds" / "shard-00001.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DataError, match="shard-00001.npz is corrupt"):
        Dataset(tmp_path / "ds")


def test_missing_dataset_and_missing_manifest_are_clear(tmp_path):
    with pytest.raises(DataError, match="not found"):
        Dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="manifest.json"):
        Dataset(tmp_path / "empty")


def test_existing_folder_is_not_overwritten_and_failure_leaves_nothing(tmp_path):
    out = tmp_path / "ds"
    write_dataset(out, make_samples(), GRID, FIELDS)
    before = (out / "manifest.json").read_bytes()
    with pytest.raises(DataError, match="already exists"):
        write_dataset(out, make_samples(seed=1), GRID, FIELDS)
    assert (out / "manifest.json").read_bytes() == before

    def exploding():
        yield from make_samples(2)
        raise RuntimeError("simulator crashed")

    with pytest.raises(RuntimeError):
        write_dataset(tmp_path / "other", exploding(), GRID, FIELDS, samples_per_shard=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_grid_mismatch_and_unknown_category_are_refused(tmp_path):
    write_dataset(tmp_path / "ds", make_samples(), GRID, FIELDS)
    with pytest.raises(DataError, match="8³ grid, the model expects 16³"):
        open_dataset(tmp_path / "ds", expect_grid=GridSpec(16, (0, 0, 0), 0.01))
    bad = make_samples(1)
    bad[0].condition["material"] = "cheese"
    with pytest.raises(DataError, match="cheese"):
        write_dataset(tmp_path / "bad", bad, GRID, FIELDS)


def test_manifest_holds_no_pickles_and_is_plain_json(tmp_path):
    write_dataset(tmp_path / "ds", make_samples(), GRID, FIELDS)
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 3, "test": 2}
    with np.load(tmp_path / "ds" / "shard-00000.npz", allow_pickle=False) as archive:
        assert all(archive[k].dtype != object for k in archive.files)


def test_staging_left_by_a_killed_writer_is_cleared_but_a_live_one_is_kept(tmp_path):
    import os
    import subprocess
    import sys

    finished = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True)
    dead_pid = int(finished.stdout)  # exited, so no process has this pid (barring reuse)
    from defonet import outputs

    # Staging folders are ours only when marked (see test_output_safety for lookalikes).
    abandoned = tmp_path / f"ds.partial-{dead_pid}-0a1b2c3d"
    abandoned.mkdir()
    outputs.mark(abandoned, "dataset")
    (abandoned / "shard-00000.npz").write_bytes(b"half written")
    live = tmp_path / f"ds.partial-{os.getppid()}-0a1b2c3d"
    live.mkdir()
    outputs.mark(live, "dataset")
    write_dataset(tmp_path / "ds", make_samples(), GRID, FIELDS)
    assert not abandoned.exists()
    assert live.exists()
    assert len(Dataset(tmp_path / "ds")) == 5


@pytest.mark.parametrize("spoil, culprit", [
    (lambda m: m["shards"][0].update(file="../../outside.npz"), "inside the dataset folder"),
    (lambda m: m["shards"][0].update(file="/etc/passwd"), "inside the dataset folder"),
    (lambda m: m.pop("grid"), "'grid' is missing"),
    (lambda m: m.update(samples={"not": "a list"}), "'samples' is missing or not a list"),
    (lambda m: m["samples"][0].pop("shard"), "lacks one of"),
    (lambda m: m["samples"][0].update(shard=7), r"shard list \(3 shards"),
    (lambda m: m["grid"].pop("pitch_m"), "grid or condition_fields is malformed"),
])
def test_a_malformed_manifest_is_one_line_naming_what_is_wrong(tmp_path, spoil, culprit):
    write_dataset(tmp_path / "ds", make_samples(), GRID, FIELDS, samples_per_shard=2)
    (tmp_path / "outside.npz").write_bytes(b"not yours to read")
    path = tmp_path / "ds" / "manifest.json"
    manifest = json.loads(path.read_text())
    spoil(manifest)
    path.write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=culprit) as info:
        Dataset(tmp_path / "ds")
    assert "\n" not in str(info.value)


def test_a_manifest_that_is_not_utf8_is_one_line(tmp_path):
    write_dataset(tmp_path / "ds", make_samples(), GRID, FIELDS)
    path = tmp_path / "ds" / "manifest.json"
    path.write_bytes(path.read_bytes().replace(b'"train"', b'"tr\xffin"', 1))
    with pytest.raises(DataError, match="not valid UTF-8 JSON"):
        Dataset(tmp_path / "ds")
