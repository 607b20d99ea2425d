"""`defonet route` and `defonet assess-bridge` (physics mode): round trips and user errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from defonet.physics.loads import TURTLEBOT2_MASS_KG
from defonet.physics.materials import get_material
from predictor_support import run_cli

PAPER_MAP = Path(__file__).resolve().parents[1] / "conf" / "maps" / "paper_route.yaml"
BRIDGE_DATASET = PAPER_MAP.parents[1] / "dataset" / "bridge.yaml"


run = run_cli


def test_route_loaded_goes_around_and_writes_png_and_json(tmp_path, capsys):
    png, js = tmp_path / "route.png", tmp_path / "route.json"
    code, out, err = run(["route", "--map", PAPER_MAP, "--payload-kg", 5, "--png", png,
                          "--json", js], capsys)
    assert code == 0, err
    data = json.loads(js.read_text())
    assert data["obstacles"] == ["foam_board"]
    assert "foam_board" not in data["regions_crossed"]
    assert f"length {data['length_m']:.2f} m" in out
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_route_unloaded_goes_over_the_foam_faster(tmp_path, capsys):
    light, heavy = tmp_path / "light.json", tmp_path / "heavy.json"
    assert run(["route", "--map", PAPER_MAP, "--payload-kg", 0, "--json", light], capsys)[0] == 0
    assert run(["route", "--map", PAPER_MAP, "--payload-kg", 5, "--json", heavy], capsys)[0] == 0
    light_data, heavy_data = json.loads(light.read_text()), json.loads(heavy.read_text())
    assert "foam_board" in light_data["regions_crossed"]
    assert light_data["travel_time_s"] < heavy_data["travel_time_s"]
    assert light_data["length_m"] < heavy_data["length_m"]


@pytest.mark.parametrize("argv, culprit", [
    (["route", "--map", "missing.yaml"], "missing.yaml"),
    (["route", "--map", PAPER_MAP, "--clearance-m", "-1"], "clearance"),
    (["assess-bridge", "--material", "unobtainium", "--length-m", 0.6, "--width-m", 0.3,
      "--thickness-m", 0.006], "unobtainium"),
    (["assess-bridge", "--material", "plywood", "--width-m", 0.3, "--thickness-m", 0.006],
     "--length-m"),
    (["assess-bridge", "--material", "plywood", "--length-m", 0.6, "--width-m", 0.3,
      "--thickness-m", 0.006, "--load-position-m", 0.9], "0.9"),
])
def test_user_errors_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, argv, culprit):
    out_json = tmp_path / "out.json"
    code, out, err = run(argv + ["--json", out_json], capsys)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("defonet: error:") and culprit in err
    assert list(tmp_path.iterdir()) == []


def test_assess_bridge_physics_matches_the_paper_outcome(tmp_path, capsys):
    """Paper §IV-A: of plywood/aluminium with/without 5 kg, only loaded plywood is unsafe.

    The bodies are the bridge dataset's (conf/dataset/bridge.yaml); robot at mid-span, where
    a simply supported span deflects most.
    """
    body = yaml.safe_load(BRIDGE_DATASET.read_text())["body"]
    rows = {}
    for material in ("plywood", "aluminium"):
        js = tmp_path / f"{material}.json"
        code, out, err = run(["assess-bridge", "--material", material,
                              "--length-m", body["length_m"], "--width-m", body["width_m"],
                              "--thickness-m", body["thickness_m"][material],
                              "--payload-kg", 0, 5, "--json", js], capsys)
        assert code == 0, err
        for row in json.loads(js.read_text())["rows"]:
            rows[material, row["payload_kg"]] = row
    unsafe = {key for key, row in rows.items() if not row["verdict"]["safe"]}
    assert unsafe == {("plywood", 5.0)}
    # linear elasticity: deflection ∝ weight
    ratio = rows["plywood", 5.0]["max_deflection_m"] / rows["plywood", 0.0]["max_deflection_m"]
    assert ratio == pytest.approx((TURTLEBOT2_MASS_KG + 5) / TURTLEBOT2_MASS_KG, rel=1e-6)


def test_deflection_scales_with_one_over_e_and_thickness_cubed(tmp_path, capsys):
    sags = {}
    for material, thickness in (("plywood", 0.006), ("aluminium", 0.006), ("plywood", 0.012)):
        js = tmp_path / "a.json"
        code, _, err = run(["assess-bridge", "--material", material, "--length-m", 0.6,
                            "--width-m", 0.3, "--thickness-m", thickness, "--payload-kg", 0,
                            "--json", js], capsys)
        assert code == 0, err
        sags[material, thickness] = json.loads(js.read_text())["rows"][0]["max_deflection_m"]
    stiffness_ratio = (get_material("aluminium").youngs_modulus_pa
                       / get_material("plywood").youngs_modulus_pa)
    assert sags["plywood", 0.006] / sags["aluminium", 0.006] == pytest.approx(stiffness_ratio)
    assert sags["plywood", 0.006] / sags["plywood", 0.012] == pytest.approx(8.0)


def test_no_command_prints_help_and_exits_2(capsys):
    code, out, err = run([], capsys)
    assert code == 2 and "predict" in err and "route" in err
