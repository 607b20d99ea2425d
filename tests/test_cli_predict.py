"""`defonet predict` and `defonet assess-bridge --checkpoint`: round trips and user errors."""

from __future__ import annotations

import json

import pytest
import trimesh

from defonet.physics.loads import robot_weight_n
from defonet.planning.safety import assess
from predictor_support import (
    FemOracle,
    fem_truth,
    roi_flat,
    run_cli,
    tiny_checkpoint,
    write_view,
)

run = run_cli


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    png, cam = write_view(folder)
    return {"png": png, "camera": cam, "checkpoint": tiny_checkpoint(folder / "generator.pt")}


def predict_argv(files, out_dir, *extra, payload="5"):
    return ["predict", "--checkpoint", files["checkpoint"], "--depth", files["png"],
            "--camera", files["camera"], "--material", "plywood", "--payload-kg", payload,
            "--load-position-m", "0.3", "--roi", *roi_flat(), "--json", out_dir / "out.json",
            *extra]


def test_predict_writes_json_and_prints_a_summary(files, tmp_path, capsys):
    code, out, err = run(predict_argv(files, tmp_path), capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "out.json").read_text())
    assert data["model"] == "tiny"
    assert data["condition"] == {"material": "plywood", "force_n": robot_weight_n(5.0),
                                 "load_position_m": 0.3}
    assert data["grid"]["resolution"] == 16 and data["input_voxels"] > 0
    assert "verdict" in out and len(out.splitlines()) < 25  # one screen


@pytest.mark.parametrize("change, culprit", [
    ({"--payload-kg": "40"}, "force_n"),
    ({"--material": "granite"}, "granite"),
    ({"--depth": "missing.png"}, "missing.png"),
    ({"--camera": "missing.yaml"}, "missing.yaml"),
    ({"--checkpoint": "missing.pt"}, "missing.pt"),
])
def test_predict_user_errors_exit_2_and_write_nothing(files, tmp_path, capsys, change, culprit):
    argv = predict_argv(files, tmp_path, "--mesh", tmp_path / "out.ply")
    for flag, value in change.items():
        argv[argv.index(flag) + 1] = value
    code, out, err = run(argv, capsys)
    assert code == 2 and err.count("\n") == 1 and culprit in err
    assert list(tmp_path.iterdir()) == []


def test_predict_bad_mesh_suffix_is_refused_before_work(files, tmp_path, capsys):
    code, _, err = run(predict_argv(files, tmp_path, "--mesh", tmp_path / "out.xyz"), capsys)
    assert code == 2 and ".xyz" in err
    assert list(tmp_path.iterdir()) == []


def test_predict_with_fem_oracle_matches_fem_and_exports_mesh(files, tmp_path, capsys,
                                                              monkeypatch):
    monkeypatch.setattr("defonet.models.checkpoint.load_generator",
                        lambda path, expect_model=None, expect_grid=None: FemOracle())
    for payload in ("0", "5"):
        out_dir = tmp_path / payload
        code, out, err = run(predict_argv(files, out_dir, "--mesh", out_dir / "out.ply",
                                          payload=payload), capsys)
        assert code == 0, err
        data = json.loads((out_dir / "out.json").read_text())
        fem_m, _ = fem_truth("plywood", robot_weight_n(float(payload)), 0.3)
        assert data["verdict"]["safe"] == assess(fem_m).safe
        mesh = trimesh.load(out_dir / "out.ply")
        assert len(mesh.faces) > 0
        assert mesh.bounds[0][0] >= data["grid"]["origin_m"][0] - 1e-6
    assert "UNSAFE" in out  # 5 kg on plywood


def test_assess_bridge_with_a_model_gives_a_verdict_per_payload(files, tmp_path, capsys,
                                                                monkeypatch):
    monkeypatch.setattr("defonet.models.checkpoint.load_generator",
                        lambda path, expect_model=None, expect_grid=None: FemOracle())
    code, out, err = run(["assess-bridge", "--checkpoint", files["checkpoint"], "--depth",
                          files["png"], "--camera", files["camera"], "--material", "plywood",
                          "--payload-kg", "0", "5", "--load-position-m", "0.3",
                          "--roi", *roi_flat(), "--json", tmp_path / "a.json"], capsys)
    assert code == 0, err
    rows = json.loads((tmp_path / "a.json").read_text())["rows"]
    verdicts = {row["payload_kg"]: row["verdict"]["safe"] for row in rows}
    assert verdicts == {
        p: assess(fem_truth("plywood", robot_weight_n(p), 0.3)[0]).safe for p in (0.0, 5.0)
    }
    assert verdicts == {0.0: True, 5.0: False}


def test_route_with_a_model_view_blocks_the_bridge_only_when_loaded(files, tmp_path, capsys,
                                                                    monkeypatch):
    """`route --checkpoint bridge=...`: the plank's sag comes from its depth view + the model."""
    import yaml

    monkeypatch.setattr("defonet.models.checkpoint.load_generator",
                        lambda path, expect_model=None, expect_grid=None: FemOracle())
    plank = {"name": "plank", "kind": "bridge", "box_m": [1.2, 0.0, 1.8, 0.5],
             "material": "plywood", "thickness_m": 0.005, "width_m": 0.4,
             "view": {"depth": str(files["png"]), "camera": str(files["camera"]),
                      "roi": roi_flat()}}
    terrain = {"cell_m": 0.1, "size_m": [3.0, 2.0], "start_m": [0.25, 0.25],
               "goal_m": [2.75, 0.25], "regions": [
                   {"name": "wall", "kind": "wall", "box_m": [1.2, 0.5, 1.8, 1.5]},
                   plank]}
    map_path = tmp_path / "map.yaml"
    map_path.write_text(yaml.safe_dump(terrain))
    plans = {}
    for payload in (0.0, 5.0):
        js = tmp_path / f"route{payload:g}.json"
        code, out, err = run(["route", "--map", map_path, "--payload-kg", payload,
                              "--checkpoint", f"bridge={files['checkpoint']}", "--json", js],
                             capsys)
        assert code == 0, err
        plans[payload] = json.loads(js.read_text())
    fem_light = fem_truth("plywood", robot_weight_n(0.0), 0.3)[0]
    fem_heavy = fem_truth("plywood", robot_weight_n(5.0), 0.3)[0]
    assert assess(fem_light).safe and not assess(fem_heavy).safe
    assert "plank" in plans[0.0]["regions_crossed"]
    assert plans[5.0]["obstacles"] == ["plank"] and "plank" not in plans[5.0]["regions_crossed"]
    assert plans[5.0]["verdicts"]["plank"]["deflection_m"] == pytest.approx(fem_heavy, abs=2.5e-3)


def test_route_checkpoint_argument_is_checked(tmp_path, capsys):
    from pathlib import Path

    paper_map = Path(__file__).resolve().parents[1] / "conf" / "maps" / "paper_route.yaml"
    code, _, err = run(["route", "--map", paper_map, "--checkpoint", "lava=x.pt"], capsys)
    assert code == 2 and "lava=x.pt" in err


def test_predict_help_describes_every_output(files, tmp_path, capsys):
    """`predict --help` names the deflection and its interval, the verdict's three values, and
    every field the --json file holds (read from a real run, so a new field must be described)."""
    from defonet.planning.safety import SAFE, UNCERTAIN, UNSAFE

    code, out, err = run(["predict", "--help"], capsys)
    assert code == 0, err
    help_text = " ".join(out.split())  # argparse rewraps: compare with single spaces
    for words in ("max deflection", "interval", "split-conformal", "clearance", "exit status"):
        assert words in help_text
    for status in (SAFE, UNSAFE, UNCERTAIN):
        assert f'"{status}"' in help_text and status.upper() in help_text
    code, _, err = run(predict_argv(files, tmp_path), capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "out.json").read_text())
    for key, value in data.items():
        assert key in help_text, key
        if isinstance(value, dict) and key == "verdict":
            for inner in value:
                assert f"verdict.{inner}" in help_text, inner
    assert set(data["timings_ms"]) <= set(help_text.replace(",", " ").split())


def test_predict_json_and_summary_say_which_precision_ran(files, tmp_path, capsys):
    code, out, err = run(predict_argv(files, tmp_path, "--precision", "fp32"), capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "out.json").read_text())
    assert (data["precision"], data["precision_source"]) == ("fp32", "given")
    assert "precision      fp32 (given)" in out


def test_predict_survives_a_corrupt_precision_cache(files, tmp_path, capsys, monkeypatch):
    """`--precision auto` reads its cached choice; a cache file gone bad (a crash mid-write by
    another tool, a full disk) is measured again, not a failed prediction."""
    from defonet import hardware

    monkeypatch.setattr(hardware, "native_bf16", lambda: True)
    cache = tmp_path / "cache"
    monkeypatch.setenv("DEFONET_CACHE_DIR", str(cache))
    sources = []
    for spoil in (False, True, False):
        if spoil:
            for path in cache.glob("precision-*.json"):
                path.write_bytes(b'{"key": {"cpu_model": "trunc')
        code, out, err = run(predict_argv(files, tmp_path / "out"), capsys)
        assert code == 0, err
        sources.append(json.loads((tmp_path / "out" / "out.json").read_text())
                       ["precision_source"])
    assert sources == ["measured", "measured", "cached"]
