"""Fuzzing every file a user hands in: a mutated input is read correctly or refused in one line.

Each target starts from a valid file (a dataset manifest and shard, a camera YAML, a terrain map,
a depth image in .npy and .png, a checkpoint, a COMSOL export and its conditions CSV) and
Hypothesis mutates it: bytes flipped, inserted, deleted or cut short, and, for the structured
files, a key dropped or a value swapped for one of another type (None, NaN, a huge number,
text, a list, a mapping). The reader must either succeed or raise `UserError` with a one-line
message (what the entry points print as `<program>: error: …`); any other exception is a
traceback a user would have seen. Nothing but the scratch copy may change.

Profiles: `make test` runs a fast one (`DEFONET_FUZZ` unset: 25 inputs per target, the same
ones every run); `make fuzz` the long one (`DEFONET_FUZZ=long`: 1,000 per target, drawn from the
seed it prints, `--hypothesis-seed`). The counts a run tried are printed at the end of the
session (`-s`). A failure replays: `make fuzz
FUZZ_SEED=<seed>` draws the same inputs, the long run keeps failing examples in the project's
`.hypothesis/` (tried first next time), and Hypothesis prints a `@reproduce_failure` blob.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.database import DirectoryBasedExampleDatabase  # noqa: E402

from defonet.errors import UserError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LONG = os.environ.get("DEFONET_FUZZ") == "long"
EXAMPLES = 1000 if LONG else 25
# The fast profile keeps no database (nothing written into the project by `make test`); the
# long one keeps its failing examples under the project, wherever pytest is started from.
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not LONG,
                database=(DirectoryBasedExampleDatabase(str(ROOT / ".hypothesis" / "examples"))
                          if LONG else None),
                print_blob=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow, HealthCheck.data_too_large])
TRIED: dict[str, int] = {}


# -- mutations ------------------------------------------------------------------------------
ODD_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**63), st.just(10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.integers(-5, 5), max_size=4), st.dictionaries(st.text(max_size=4), st.integers(),
                                                              max_size=2))


@st.composite
def mutated_bytes(draw, original: bytes) -> bytes:
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete" and data:
            del data[at:at + draw(st.integers(1, 16))]
        elif kind == "truncate":
            del data[at:]
    return bytes(data)


def _paths(node, prefix=()):
    """Every (path, value) of a nested dict/list."""
    yield prefix, node
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _paths(value, prefix + (index,))


@st.composite
def mutated_tree(draw, original):
    """A copy of a parsed YAML/JSON document with one to three values replaced or dropped."""
    tree = copy.deepcopy(original)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p, _ in _paths(tree) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = tree
        for key in path[:-1]:
            parent = parent[key]
        if isinstance(parent, dict) and draw(st.booleans()):
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(ODD_VALUES)
    return tree


def _dump_json(tree) -> bytes:
    return json.dumps(tree, allow_nan=True, default=str).encode()


def _dump_yaml(tree) -> bytes:
    return yaml.safe_dump(tree, allow_unicode=True).encode()


@st.composite
def mutated_document(draw, text: bytes, parse, dump):
    """Either a byte-level or a structure-level mutation of a JSON/YAML file."""
    if draw(st.booleans()):
        return draw(mutated_bytes(text))
    return dump(draw(mutated_tree(parse(text))))


def fingerprint(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        digest.update(str(path.relative_to(folder)).encode())
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def read_or_refuse(target: str, read) -> None:
    """`read()` succeeds, or fails as a user error in one line; anything else fails the test."""
    TRIED[target] = TRIED.get(target, 0) + 1
    try:
        read()
    except UserError as exc:
        assert "\n" not in str(exc), exc


# -- seeds ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    from defonet.data.dataset import write_dataset
    from defonet.geometry.depth import save_depth_png
    from predictor_support import camera, tiny_checkpoint
    from test_dataset_format import FIELDS, GRID, make_samples

    root = tmp_path_factory.mktemp("seeds")
    dataset = write_dataset(root / "ds", make_samples(3), GRID, FIELDS, samples_per_shard=2)
    cam = camera()
    (root / "camera.yaml").write_text(yaml.safe_dump(cam.to_dict()))
    depth = np.full((cam.height_px, cam.width_px), 0.9, np.float32)
    depth[: cam.height_px // 2] = 1.2
    np.save(root / "depth.npy", depth)
    save_depth_png(root / "depth.png", depth)
    checkpoint = tiny_checkpoint(root / "ckpt.pt")
    comsol = _comsol_seed(root)
    before = fingerprint(root)
    yield {"root": root, "dataset": dataset, "camera": cam, "checkpoint": checkpoint, **comsol}
    assert fingerprint(root) == before, "a reader changed one of the seed files"


def _comsol_seed(root: Path) -> dict:
    from test_import_comsol import plank, write_csv, write_export

    export = write_export(root / "export.txt", [plank(1), plank(2)])
    conditions = write_csv(root / "conditions.csv", [{"force_n": 10.0, "material": "plywood"},
                                                     {"force_n": 20.0, "material": "plywood"}])
    return {"export": export, "conditions": conditions}


def _write(folder: Path, name: str, data: bytes) -> Path:
    path = folder / name
    path.write_bytes(data)
    return path


# -- targets --------------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_fuzz_dataset_manifest(seeds, tmp_path_factory, data):
    from defonet.data.dataset import Dataset

    original = (seeds["dataset"] / "manifest.json").read_bytes()
    mutated = data.draw(mutated_document(original, json.loads, _dump_json))
    folder = tmp_path_factory.mktemp("ds")
    shutil.copytree(seeds["dataset"], folder, dirs_exist_ok=True)
    _write(folder, "manifest.json", mutated)

    def read():
        dataset = Dataset(folder)
        for index in range(len(dataset)):
            dataset.arrays(index)
        dataset.condition_matrix()

    read_or_refuse("dataset manifest", read)


@FUZZ
@given(data=st.data())
def test_fuzz_dataset_shard(seeds, tmp_path_factory, data):
    from defonet.data.dataset import Dataset

    shard = sorted(seeds["dataset"].glob("shard-*.npz"))[0]
    folder = tmp_path_factory.mktemp("ds")
    shutil.copytree(seeds["dataset"], folder, dirs_exist_ok=True)
    _write(folder, shard.name, data.draw(mutated_bytes(shard.read_bytes())))

    def read():
        dataset = Dataset(folder, verify=data.draw(st.booleans()))
        for index in range(len(dataset)):
            dataset.arrays(index)

    read_or_refuse("dataset shard", read)


@FUZZ
@given(data=st.data())
def test_fuzz_camera_yaml(seeds, tmp_path, data):
    from defonet.geometry.camera import PinholeCamera

    original = (seeds["root"] / "camera.yaml").read_bytes()
    path = _write(tmp_path, "camera.yaml", data.draw(mutated_document(original, yaml.safe_load,
                                                                     _dump_yaml)))
    read_or_refuse("camera YAML", lambda: PinholeCamera.from_yaml(path))


@FUZZ
@given(data=st.data())
def test_fuzz_terrain_map(seeds, tmp_path, data):
    from defonet.planning.route import plan_route
    from defonet.planning.terrain import load_terrain

    original = (ROOT / "conf" / "maps" / "paper_route.yaml").read_bytes()
    path = _write(tmp_path, "map.yaml", data.draw(mutated_document(original, yaml.safe_load,
                                                                  _dump_yaml)))

    def read():
        terrain = load_terrain(path)
        plan_route(terrain, lambda region, payload_kg: 0.0, payload_kg=0.0)

    read_or_refuse("terrain map", read)


@FUZZ
@given(data=st.data())
def test_fuzz_depth_npy(seeds, tmp_path, data):
    from defonet.geometry.depth import load_depth_image

    original = (seeds["root"] / "depth.npy").read_bytes()
    if data.draw(st.booleans()):
        mutated = data.draw(mutated_bytes(original))
    else:  # a well-formed .npy of another shape or dtype
        shape = data.draw(st.lists(st.integers(0, 5), min_size=0, max_size=3))
        dtype = data.draw(st.sampled_from(["f4", "f8", "i4", "u2", "c8", "O", "U3", "bool"]))
        buffer = io.BytesIO()
        array = np.zeros(shape, dtype=dtype if dtype != "O" else object)
        np.save(buffer, array, allow_pickle=True)
        mutated = buffer.getvalue()
    path = _write(tmp_path, "depth.npy", mutated)
    read_or_refuse("depth .npy", lambda: load_depth_image(path, seeds["camera"]))


@FUZZ
@given(data=st.data())
def test_fuzz_depth_png(seeds, tmp_path, data):
    from defonet.geometry.depth import load_depth_image

    original = (seeds["root"] / "depth.png").read_bytes()
    path = _write(tmp_path, "depth.png", data.draw(mutated_bytes(original)))
    read_or_refuse("depth .png", lambda: load_depth_image(path, seeds["camera"]))


@FUZZ
@given(data=st.data())
def test_fuzz_checkpoint(seeds, tmp_path, data):
    from defonet.models.checkpoint import load_generator

    original = seeds["checkpoint"].read_bytes()
    path = _write(tmp_path, "generator.pt", data.draw(mutated_bytes(original)))
    read_or_refuse("checkpoint", lambda: load_generator(path))


@FUZZ
@given(data=st.data())
def test_fuzz_comsol_export(seeds, tmp_path, data):
    from defonet.data.importers.comsol import read_comsol_export

    path = _write(tmp_path, "export.txt", data.draw(mutated_bytes(seeds["export"].read_bytes())))
    read_or_refuse("COMSOL export", lambda: read_comsol_export(path))


@FUZZ
@given(data=st.data())
def test_fuzz_comsol_conditions(seeds, tmp_path, data):
    from defonet.data.importers.comsol import read_conditions

    original = seeds["conditions"].read_bytes()
    if data.draw(st.booleans()):
        mutated = data.draw(mutated_bytes(original))
    else:  # rows with extra, blank or non-numeric cells, NaN
        cells = st.one_of(st.just(""), st.just("nan"), st.just("inf"), st.text(
            alphabet="0123456789.-eplywood,", max_size=6))
        rows = data.draw(st.lists(st.lists(cells, min_size=1, max_size=4), min_size=1,
                                  max_size=4))
        mutated = ("force_n,material\n" + "\n".join(",".join(r) for r in rows)).encode()
    path = _write(tmp_path, "conditions.csv", mutated)
    read_or_refuse("COMSOL conditions CSV", lambda: read_conditions(path))


def test_fuzz_campaign_tried_every_target():
    """Runs last in this module: every target was exercised at least `EXAMPLES` times."""
    targets = {"dataset manifest", "dataset shard", "camera YAML", "terrain map", "depth .npy",
               "depth .png", "checkpoint", "COMSOL export", "COMSOL conditions CSV"}
    if set(TRIED) != targets:
        pytest.skip("run the whole module for the campaign's counts")
    assert all(count >= EXAMPLES for count in TRIED.values()), TRIED
    total = sum(TRIED.values())
    print(f"\nfuzz campaign ({'long' if LONG else 'fast'}): {total} mutated inputs, "
          + ", ".join(f"{k} {v}" for k, v in sorted(TRIED.items())))


# -- what the campaign found, pinned as plain cases -----------------------------------------
def test_found_conditions_csv_rows_that_do_not_fit_the_header(tmp_path):
    from defonet.data.importers.comsol import read_conditions

    cases = {
        "force_n,material\n10,plywood,extra\n": "more cells than the header",
        "force_n,material\n10,\n": "no value for 'material'",
        "force_n,material\n10,plywood\n1O,plywood\n": "mixes numbers and text",
        "force_n,material\nnan,plywood\n": "continuous but holds 'nan'",
        "force_n,\n10,plywood\n": "blank or repeated column",
    }
    for number, (text, culprit) in enumerate(cases.items()):
        path = tmp_path / f"c{number}.csv"
        path.write_text(text)
        with pytest.raises(UserError, match=culprit):
            read_conditions(path)
    latin = tmp_path / "latin.csv"
    latin.write_bytes("force_n,material\n10,pl\xe4wood\n".encode("latin-1"))
    with pytest.raises(UserError, match="not a UTF-8 CSV"):
        read_conditions(latin)


def test_found_yaml_keys_that_are_not_text(tmp_path):
    """YAML reads `null:`, `1:` or `yes:` as None, an int or a bool; a camera file with one
    crashed the unknown-key message (sorting None beside strings). Refused in one line, at any
    depth, for cameras and maps alike."""
    from defonet.geometry.camera import PinholeCamera
    from defonet.planning.terrain import load_terrain

    camera = "fx: 131.25\nposition_m: [0, 0, 1]\ntarget_m: [0, 0, 0]\n"
    route = (ROOT / "conf" / "maps" / "paper_route.yaml").read_text()
    cases = [("camera", camera + "null: 131.25\n", "None"),
             ("camera", camera + "1: 2\n", "1"),
             ("map", route + "yes: 3\n", "True"),
             ("map", route.replace("  - name: wall\n", "  - name: wall\n    ~: 1\n", 1), "None")]
    for number, (kind, text, key) in enumerate(cases):
        path = tmp_path / f"{kind}{number}.yaml"
        path.write_text(text)
        read = PinholeCamera.from_yaml if kind == "camera" else load_terrain
        with pytest.raises(UserError, match=f"key {key} is not a name") as caught:
            read(path)
        assert "\n" not in str(caught.value) and str(path) in str(caught.value)


def test_found_a_map_that_claims_billions_of_cells(tmp_path):
    from defonet.planning.terrain import load_terrain

    data = yaml.safe_load((ROOT / "conf" / "maps" / "paper_route.yaml").read_text())
    data["size_m"] = [1e5, 1e5]  # the longest sides allowed, at 0.1 m cells: 10^12 cells
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(UserError, match="more than 4,000,000 cells"):
        load_terrain(path)
    data["size_m"] = [1e9, 1e9]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(UserError, match=r"size_m .* in \(0, 100,000\] m"):
        load_terrain(path)


def test_found_grids_and_cameras_of_numbers_too_large_or_of_the_wrong_type():
    from defonet.geometry.camera import PinholeCamera
    from defonet.geometry.grid import GridSpec
    from predictor_support import camera

    with pytest.raises(UserError, match="grid must be numbers"):
        GridSpec.from_dict({"resolution": 8, "origin_m": [10**400, 0, 0], "pitch_m": 0.01})
    with pytest.raises(UserError, match="grid.resolution"):
        GridSpec(10**6, (0.0, 0.0, 0.0), 0.01)
    bad = camera().to_dict()
    bad["world_from_camera"] = {"not": "a matrix"}
    with pytest.raises(UserError, match="world_from_camera"):
        PinholeCamera.from_dict(bad)
    bad = camera().to_dict()
    bad["fx"] = 10**400
    with pytest.raises(UserError, match="intrinsics"):
        PinholeCamera.from_dict(bad)


def test_found_a_map_of_huge_finite_coordinates(tmp_path):
    """1.8e307 is finite, but divided by a cell size it overflows to infinity: every map
    coordinate is checked against the map's extent first, in one line naming the key."""
    from defonet.planning.route import plan_route
    from defonet.planning.terrain import load_terrain

    huge = 1.797693134862316e307
    original = yaml.safe_load((ROOT / "conf" / "maps" / "paper_route.yaml").read_text())
    cases = [
        ({"start_m": [huge, 0.5]}, r"start_m .* outside the map: x must be in \[0, 5\) m"),
        ({"start_m": [-huge, 0.5]}, r"start_m .* outside the map"),
        ({"goal_m": [4.5, -huge]}, r"goal_m .* y in \[0, 4\) m"),
        ({"goal_m": [4.5, huge]}, r"goal_m .* outside the map"),
        ({"cell_m": huge}, r"cell_m .* must be in \(0, 4\] m"),
        ({"cell_m": 5e-324}, r"more than 4,000,000 cells"),
        ({"size_m": [huge, 4.0]}, r"size_m .* in \(0, 100,000\] m"),
        ({"size_m": [5.0, -huge]}, r"size_m .* in \(0, 100,000\] m"),
    ]
    for corner in range(4):
        box = list(original["regions"][1]["box_m"])
        box[corner] = huge if corner >= 2 else -huge
        regions = copy.deepcopy(original["regions"])
        regions[1]["box_m"] = box
        cases.append(({"regions": regions},
                      r"'foam_board' box_m .* x0 and x1 must be in \[0, 5\] m, y0 and y1 in "
                      r"\[0, 4\] m"))
    for number, (patch, message) in enumerate(cases):
        path = tmp_path / f"map{number}.yaml"
        path.write_text(yaml.safe_dump({**original, **patch}))
        with pytest.raises(UserError, match=message) as info:
            plan_route(load_terrain(path), lambda region, payload_kg: 0.0, payload_kg=0.0)
        assert "\n" not in str(info.value)
    # The last point inside the map still plans: the range ends where the cells do.
    path = tmp_path / "edge.yaml"
    path.write_text(yaml.safe_dump({**original, "goal_m": [4.999999, 0.5]}))
    plan = plan_route(load_terrain(path), lambda region, payload_kg: 0.0, payload_kg=0.0)
    assert plan.cells[-1] == (49, 5)


def test_found_cameras_and_grids_of_huge_finite_numbers():
    """Finite values that overflow once a pixel or a point is divided by them: each is refused
    in one line naming the key and its range, before any image or voxel index is computed."""
    from defonet.geometry.camera import PinholeCamera
    from defonet.geometry.grid import GridSpec
    from predictor_support import camera

    huge = 1.797693134862316e307
    for key, value, message in [
        ("fx", huge, r"camera\.fx .* in \[0\.01, 1e\+07\] px"),
        ("fy", 1e-308, r"camera\.fy .* in \[0\.01, 1e\+07\] px"),
        ("fx", float("inf"), r"camera\.fx"),
        ("cx", huge, r"camera\.cx must be in \[-\d+, \d+\] px"),
        ("cy", float("nan"), r"camera\.cy must be in"),
        ("width_px", 1e12, r"camera\.width_px must be an integer in \[1, 16384\] px"),
        ("height_px", 10**30, r"camera\.height_px must be an integer in \[1, 16384\] px"),
    ]:
        bad = camera().to_dict()
        bad[key] = value
        with pytest.raises(UserError, match=message) as info:
            PinholeCamera.from_dict(bad)
        assert "\n" not in str(info.value)
    for spec, message in [
        ({"origin_m": [huge, 0.0, 0.0], "pitch_m": 0.01}, r"grid\.origin_m .* outside \[-1e\+06"),
        ({"origin_m": [0.0, -huge, 0.0], "pitch_m": 0.01}, r"grid\.origin_m"),
        ({"origin_m": [0.0, 0.0, 0.0], "pitch_m": huge}, r"grid\.pitch_m must be in \[1e-09, "),
        ({"origin_m": [0.0, 0.0, 0.0], "pitch_m": 1e-300}, r"grid\.pitch_m must be in \[1e-09, "),
    ]:
        with pytest.raises(UserError, match=message):
            GridSpec.from_dict({"resolution": 8, **spec})
