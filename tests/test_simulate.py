"""Simulated datasets: determinism, contents and FEM truth, splits, corruption, bad input."""

from __future__ import annotations

import collections
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from defonet.config import compose
from defonet.data import simulate as sim
from defonet.data.dataset import open_dataset
from defonet.errors import ConfigError, DataError
from factories import folder_bytes

ROOT = Path(__file__).resolve().parents[1]
REQUIRED_META = ("scene", "material", "force_n", "payload_kg", "load_position_m", "length_m",
                 "width_m", "thickness_m", "youngs_modulus_pa", "second_moment_m4",
                 "max_deflection_m", "max_deflection_x_m", "fem_seconds")


def dataset_cfg(name: str, *overrides: str) -> dict:
    cfg = compose("simulate", [f"dataset={name}", *overrides])
    return sim._plain(cfg)["dataset"]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "tiny"
    sim.simulate_dataset(dataset_cfg("tiny"), out, seed=0, n_jobs=1, progress=False)
    return out



def test_same_seed_gives_byte_identical_dataset_even_in_parallel(tiny_dataset, tmp_path):
    again = sim.simulate_dataset(dataset_cfg("tiny"), tmp_path / "again", seed=0, n_jobs=2,
                                 progress=False)
    first_bytes, again_bytes = folder_bytes(tiny_dataset), folder_bytes(again)
    assert sorted(again_bytes) == sorted(first_bytes)
    assert [n for n in first_bytes if first_bytes[n] != again_bytes[n]] == []
    other = sim.plan_samples(dataset_cfg("tiny"), seed=1)
    first = sim.plan_samples(dataset_cfg("tiny"), seed=0)
    assert [s.scene.force_n for s in other] != [s.scene.force_n for s in first]


def test_samples_carry_fem_truth_and_consistent_grids(tiny_dataset):
    dataset = open_dataset(tiny_dataset)
    assert len(dataset) == 6 and dataset.has_tsdf
    assert dataset.grid.resolution == 16
    assert [f.name for f in dataset.condition_fields] == ["material", "force_n", "load_position_m"]
    for i, entry in enumerate(dataset.samples_meta):
        meta = entry["meta"]
        assert all(key in meta for key in REQUIRED_META)
        # The recorded FEM truth agrees with beam theory for this plank (within 3 %).
        assert meta["max_deflection_m"] == pytest.approx(meta["beam_max_deflection_m"], rel=0.03)
        assert 0 < meta["max_deflection_x_m"] < meta["length_m"]
        assert entry["condition"]["force_n"] == pytest.approx(meta["force_n"])
        arrays = dataset.arrays(i)
        assert arrays["target_binary"].any() and arrays["input"].any()
        # The deformed body keeps its volume (fractions sum to the plank's volume).
        volume_m3 = meta["length_m"] * meta["width_m"] * meta["thickness_m"]
        voxel_m3 = dataset.grid.pitch_m**3
        assert arrays["target_fraction"].sum() * voxel_m3 == pytest.approx(volume_m3, rel=0.02)
        # The input is a partial view of the UNDEFORMED body: (almost) all of its voxels lie
        # within one voxel of the undeformed body and it sees only part of it.
        near = _dilate(arrays["undeformed_binary"])
        inside = (arrays["input"] & near).sum() / arrays["input"].sum()
        assert inside > 0.95
        assert arrays["input"].sum() <= arrays["undeformed_binary"].sum() * 1.05
        # The sag moves the body down: the deformed body's lowest voxel is not above the
        # undeformed one's.
        z_def = np.nonzero(arrays["target_binary"].any(axis=(0, 1)))[0].min()
        z_und = np.nonzero(arrays["undeformed_binary"].any(axis=(0, 1)))[0].min()
        assert z_def <= z_und


def _dilate(grid: np.ndarray) -> np.ndarray:
    out = grid.copy()
    for axis in range(3):
        out |= np.roll(grid, 1, axis) | np.roll(grid, -1, axis)
    return out


def test_corrupt_shard_is_detected(tiny_dataset, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    shard = sorted(copy.glob("shard-*.npz"))[0]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DataError, match="corrupt"):
        open_dataset(copy)


def test_bridge_plan_puts_five_draws_of_each_table_one_case_in_test_split():
    specs = sim.plan_samples(dataset_cfg("bridge"), seed=0)
    assert len(specs) == 248
    draws = collections.defaultdict(list)
    for s in specs:
        if s.robot_case:
            draws[(s.scene.material.name, round(s.payload_kg, 6),
                   s.extra_meta["case_position_m"])].append(s)
    expected = {(m, p, x) for m in ("plywood", "aluminium") for p in (0.0, 5.0)
                for x in (0.1, 0.2, 0.3)}
    assert set(draws) == expected
    for (_, _, nominal), cell in draws.items():
        # five draws a cell: the load within ±1 cm of its mark, each with its own depth noise
        assert sorted(s.extra_meta["case_draw"] for s in cell) == [0, 1, 2, 3, 4]
        offsets = [s.scene.load_position_m - nominal for s in cell]
        assert max(abs(o) for o in offsets) <= 0.01 and np.ptp(offsets) > 0.002
        assert len({s.noise_seed for s in cell}) == 5
    assert all(s.split == "test" for s in specs if s.robot_case)
    # one draw without jitter is the paper's case exactly, as a dataset without draws gives
    single = sim.plan_samples(dataset_cfg("bridge", "dataset.cases.draws=1",
                                          "dataset.cases.position_jitter_m=0.0"), seed=0)
    assert sorted(s.scene.load_position_m for s in single if s.robot_case) == sorted(
        x for _, _, x in expected)
    splits = [s.split for s in specs]
    assert {"train", "val", "test"} <= set(splits)
    assert splits.count("train") > splits.count("val") > 0
    assert len({s.name for s in specs}) == len(specs)


@pytest.mark.parametrize("scene, n_cases", [("bridge", 12), ("foam", 4)])
def test_more_case_draws_never_redraw_the_random_samples(scene, n_cases):
    """The paper cases' jitter and further draws come from a stream of their own: five draws
    instead of one leave every random sample (its body, load, split and depth noise) and each
    case's first depth noise as the seed gave them."""
    def randoms(*overrides):
        specs = sim.plan_samples(dataset_cfg(scene, *overrides), seed=0)
        return [(s.scene, s.split, s.noise_seed, s.payload_kg) for s in specs if not s.robot_case]

    def first_noise(*overrides):
        specs = sim.plan_samples(dataset_cfg(scene, *overrides), seed=0)
        return [s.noise_seed for s in specs if s.robot_case and s.extra_meta["case_draw"] == 0]

    extra = 4 * n_cases  # the four draws more of each case
    one = randoms("dataset.cases.draws=1", f"dataset.n_samples={100 + n_cases}")
    five = randoms("dataset.cases.draws=5", f"dataset.n_samples={100 + n_cases + extra}")
    assert len(one) == len(five) == 100 and one == five
    assert first_noise("dataset.cases.draws=1", f"dataset.n_samples={100 + n_cases}") == \
        first_noise("dataset.cases.draws=5", f"dataset.n_samples={100 + n_cases + extra}")
    assert sim.plan_samples(dataset_cfg(scene), seed=1)[-1].noise_seed != \
        sim.plan_samples(dataset_cfg(scene), seed=0)[-1].noise_seed


def test_generalisation_plan_holds_out_lengths_and_loads_mid_span():
    specs = sim.plan_samples(dataset_cfg("generalisation"), seed=0)
    train_lengths = {s.scene.length_m for s in specs if s.split != "test"}
    test_lengths = {s.scene.length_m for s in specs if s.split == "test"}
    assert test_lengths == {0.9, 1.2}
    assert len(train_lengths) == 7 and min(train_lengths) == 0.8 and max(train_lengths) == 1.3
    assert all(s.scene.load_position_m == pytest.approx(s.scene.length_m / 2) for s in specs)
    payloads = {round(s.payload_kg, 6) for s in specs if s.robot_case}
    assert payloads == {0.0, 5.0}


def test_foam_plan_is_load_paths_with_the_paper_cases_in_test():
    cfg = dataset_cfg("foam")
    paths = sim.plan_paths(cfg, seed=0)
    specs = [spec for path in paths for spec in path]
    assert len(specs) == cfg["n_samples"]
    cases = collections.Counter((s.scene.wheel, round(s.payload_kg, 6))
                                for s in specs if s.robot_case)
    assert cases == {(w, p): 5 for w in ("castor", "side") for p in (0.0, 5.0)}
    assert all(s.split == "test" and abs(s.scene.contact_x_m - 0.2) <= 0.01
               and s.scene.thickness_m == 0.08 for s in specs if s.robot_case)
    # five draws of each wheel, each its own path: the wheel within ±1 cm of the board's
    # centre, with its own depth noise
    case_paths = [path for path in paths if path[0].robot_case]
    assert len(case_paths) == 10
    for wheel in ("castor", "side"):
        mine = [path for path in case_paths if path[0].scene.wheel == wheel]
        assert sorted(path[0].extra_meta["case_draw"] for path in mine) == [0, 1, 2, 3, 4]
        assert np.ptp([path[0].scene.contact_x_m for path in mine]) > 0.002
    assert len({s.noise_seed for s in specs if s.robot_case}) == 20
    for path in paths:
        first = path[0].scene
        # One board and wheel per path, forces rising, one split.
        assert len({(s.scene.thickness_m, s.scene.contact_x_m, s.scene.wheel, s.split)
                    for s in path}) == 1
        assert [s.scene.force_n for s in path] == sorted(s.scene.force_n for s in path)
        assert first.physics_model == "hyperelastic"
    assert {s.split for s in specs} == {"train", "val", "test"}
    # Some boards end inside the grid, and thicknesses vary.
    assert any(path[0].scene.edge_distance_m < 0.07 for path in paths)
    assert np.ptp([path[0].scene.thickness_m for path in paths]) > 0.03
    # Every board material and wheel gets a fair share of the random paths (±1), and the held-
    # out paths are not all one pair.
    randoms = [path[0] for path in paths if not path[0].robot_case]
    pairs = collections.Counter((s.scene.material.name, s.scene.wheel) for s in randoms)
    assert len(pairs) == 4 and max(pairs.values()) - min(pairs.values()) <= 1
    held_out = {(s.scene.material.name, s.scene.wheel) for s in randoms if s.split != "train"}
    assert len(held_out) >= 3
    # Thicknesses are stratified: every quarter of the range holds a path.
    low, high = cfg["board"]["thickness_m"]
    quarters = {int(4 * (s.scene.thickness_m - low) / (high - low)) for s in randoms}
    assert quarters >= {0, 1, 2, 3}
    assert [f.name for f in sim.condition_fields(cfg)] == [
        "material", "force_n", "wheel", "thickness_m"]
    sim.check_fits_grid(specs, sim.grid_from_config(cfg))


@pytest.mark.parametrize("override, culprit", [
    ("dataset.materials=[plywood,unobtainium]", "unobtainium"),
    ("dataset.grid.pitch_m=0.01", "dataset.grid"),
    ("dataset.load.load_position_m=[0.1,0.7]", "load_position_m"),
    ("dataset.body.width_m=-0.3", "width_m"),
    ("dataset.val_fraction=1.5", "val_fraction"),
    ("dataset.cases.materials=[steel]", "steel"),
    ("+dataset.cases.draws=0", "draws"),
    ("+dataset.cases.position_jitter_m=-0.01", "position_jitter_m"),
])
def test_bad_config_is_one_line_error_naming_the_culprit(override, culprit, tmp_path):
    with pytest.raises(ConfigError, match=culprit) as info:
        sim.simulate_dataset(dataset_cfg("tiny", override), tmp_path / "out", seed=0,
                             progress=False)
    assert "\n" not in str(info.value)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("path", ["val_fraction", "truncation_voxels", "samples_per_shard",
                                  "noise", "camera.width_px", "load.patch_m"])
def test_a_dataset_key_the_yaml_must_give_is_not_defaulted_in_python(path, tmp_path):
    # conf/dataset/*.yaml is the one home of these values: without one, simulate names it.
    cfg = dataset_cfg("tiny")
    *parents, key = path.split(".")
    node = cfg
    for parent in parents:
        node = node[parent]
    del node[key]
    with pytest.raises(ConfigError, match=key) as info:
        sim.simulate_dataset(cfg, tmp_path / "out", seed=0, progress=False)
    assert "\n" not in str(info.value)
    assert not any(tmp_path.iterdir())


def test_failure_mid_run_leaves_no_partial_output(tmp_path):
    # A force so large the deformed plank leaves the grid: found after the first samples.
    cfg = dataset_cfg("tiny", "dataset.load.force_n=[100000.0,100000.0]")
    with pytest.raises(DataError, match="leaves the grid"):
        sim.simulate_dataset(cfg, tmp_path / "out", seed=0, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_entry_script_exits_nonzero_with_one_line_and_no_output(tmp_path):
    out = tmp_path / "data"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    result = subprocess.run(
        [sys.executable, str(ROOT / "src" / "simulate.py"), "dataset=tiny",
         "dataset.materials=[unobtainium]", f"out={out}"],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "unobtainium" in lines[0] and "Traceback" not in result.stderr
    assert not out.exists()


def test_summary_reports_splits_and_deflection_range(tiny_dataset):
    dataset = open_dataset(tiny_dataset)
    metas = [e["meta"] for e in dataset.samples_meta]
    text = sim.summarise(metas, [e["split"] for e in dataset.samples_meta], dataset.grid, 1.0)
    assert "samples: 6" in text and "test" in text and "voxels" in text
    lo = min(m["max_deflection_m"] for m in metas)
    assert f"{lo:.4f}" in text


#: A foam dataset small enough for a test: 32³ voxels of 4.5 mm, a coarse FEM mesh.
SMALL_FOAM = ("dataset.grid.resolution=32", "dataset.grid.pitch_m=0.0045",
              "dataset.grid.origin_m=[-0.07425,-0.07425,-0.1251]", "dataset.fem.fine_step_m=0.008",
              "dataset.fem.coarse_step_m=0.03", "dataset.camera.width_px=320",
              "dataset.camera.height_px=240")


def test_foam_dataset_records_the_contact_and_its_grid_holds_the_sink(tmp_path):
    cfg = dataset_cfg("foam", "dataset.n_samples=7", "dataset.cases.draws=1", "dataset.load.forces_per_path=3",
                      "dataset.load.near_edge_fraction=1.0", *SMALL_FOAM)
    dataset = open_dataset(sim.simulate_dataset(cfg, tmp_path / "foam", seed=0, progress=False))
    names = [f.name for f in dataset.condition_fields]
    assert names == ["material", "force_n", "wheel", "thickness_m"]
    wheels = dataset.condition_fields[2].categories
    from defonet.geometry.readout import surface_heights_m

    for i, entry in enumerate(dataset.samples_meta):
        meta = entry["meta"]
        assert meta["scene"] == "foam" and meta["wheel"] in wheels
        assert dataset.condition_matrix([i])[0, 2] == wheels.index(meta["wheel"])
        assert dataset.condition_matrix([i])[0, 3] == pytest.approx(meta["thickness_m"])
        # The sink is deepest at the contact point, the grid's centre column.
        assert abs(meta["max_deflection_x_m"]) < 0.005 and abs(meta["max_deflection_y_m"]) < 0.011
        assert meta["contact_area_m2"] > 0 and meta["newton_iterations"] >= 1
        assert meta["max_strain"] > 0 and 0 < meta["min_volume_ratio"] < 1
        assert meta["floor_reaction_n"] == pytest.approx(meta["force_n"], rel=0.005)
        arrays = dataset.arrays(i)
        # The grid's centre column stands on the contact point, at the dent's bottom.
        centre = dataset.grid.resolution // 2
        before, after = (surface_heights_m(arrays[k], dataset.grid, "tsdf")[centre, centre]
                         for k in ("undeformed_tsdf", "target_tsdf"))
        assert before - after == pytest.approx(meta["max_deflection_m"], abs=0.001)
        assert arrays["input"].any()
    # Near a board end, that end is inside the grid: the input is not a flat slab.
    edges = [e["meta"]["edge_distance_m"] for e in dataset.samples_meta if not e["meta"]["robot_case"]]
    assert edges and max(edges) < 0.07


def test_a_load_the_foam_cannot_carry_is_one_line_and_writes_nothing(tmp_path):
    cfg = dataset_cfg("foam", "dataset.n_samples=5", "dataset.cases.draws=1",
                      "dataset.load.payload_kg=[400.0,400.0]",
                      *SMALL_FOAM)
    with pytest.raises(DataError, match="cannot carry") as info:
        sim.simulate_dataset(cfg, tmp_path / "foam", seed=0, progress=False)
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_a_joblib_backend_from_config_gives_the_same_dataset(tmp_path):
    """The cluster path (dask/ray register joblib backends) is joblib's: any registered backend
    must give byte-identical shards; an unknown one is a one-line config error."""
    from defonet.config import compose
    from defonet.data.simulate import simulate_from_config
    from defonet.errors import ConfigError

    base = ["dataset=tiny", "n_samples=4", "progress=false", "n_jobs=2"]
    local = simulate_from_config(compose("simulate", base + [f"out={tmp_path / 'local'}"]))
    threaded = simulate_from_config(compose("simulate", base + [
        f"out={tmp_path / 'threads'}", "joblib_backend=threading"]))
    for shard in sorted(local.glob("shard-*.npz")):
        assert (threaded / shard.name).read_bytes() == shard.read_bytes()
    with pytest.raises(ConfigError, match="joblib_backend"):
        simulate_from_config(compose("simulate", base + [
            f"out={tmp_path / 'bad'}", "joblib_backend=nonsense"]))
    assert not (tmp_path / "bad").exists()
