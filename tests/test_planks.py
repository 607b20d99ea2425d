"""The planks scenario: any plank a robot meets, conditioned on its stiffness and thickness.

The dataset draws E and t in range, rejects and counts the planks outside the small-strain
model's validity, and keeps its held-out bands out of training and validation; the FEM agrees
with Euler-Bernoulli at the range's corners; the material table has a source for every number
and maps a name (and an override) to the expected condition; a tiny training learns that a
stiffer plank sags less; the robot's CLI refuses what the model cannot answer in one line.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math

import numpy as np
import pytest
import yaml

from defonet.config import compose
from defonet.data import simulate as sim
from defonet.data.conditions import build_encoder, untrained_levels
from defonet.data.dataset import open_dataset
from defonet.errors import ConfigError, UserError
from defonet.physics import beam
from defonet.physics.fem import solve
from defonet.physics.materials import MATERIALS, PLANK_MATERIALS, Material, plank_condition
from defonet.physics.scenes import BridgeScene
from factories import tiny_train_overrides
from predictor_support import run_cli

#: The robot's world: the materials a plank table must name.
TABLE = ("acrylic", "aluminium", "mdf", "osb", "pine", "plywood", "polycarbonate", "steel")


def planks_cfg(*overrides: str) -> dict:
    return sim._plain(compose("simulate", ["dataset=planks", *overrides]))["dataset"]


# --- the dataset -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plan():
    cfg = planks_cfg()
    rejected: dict = {}
    return cfg, sim.plan_samples(cfg, seed=0, rejected=rejected), rejected


def test_planks_are_drawn_in_range_log_uniform_in_modulus(plan):
    cfg, specs, _ = plan
    drawn = [s for s in specs if not s.robot_case and not s.extra_meta.get("anchor")]
    modulus = np.array([s.scene.material.youngs_modulus_pa for s in drawn])
    thickness = np.array([s.scene.thickness_m for s in drawn])
    anchors = [s for s in specs if s.extra_meta.get("anchor")]
    assert len(specs) == cfg["n_samples"]
    assert len(drawn) + len(anchors) == cfg["n_samples"] - 60  # 12 named cases x 5 draws
    assert 2e9 <= modulus.min() and modulus.max() <= 210e9
    assert 0.003 <= thickness.min() and thickness.max() <= 0.015
    assert all(s.scene.material.poisson_ratio == 0.3 for s in drawn)
    # log-uniform: every decade-wide third of the log range holds planks, and both ends of
    # the range are reached (the sag limits cut the soft-thin and stiff-thick corners only)
    thirds = np.histogram(np.log(modulus), bins=3, range=(np.log(2e9), np.log(210e9)))[0]
    assert thirds.min() >= 0.1 * len(drawn)
    assert modulus.min() < 4e9 and modulus.max() > 100e9


def test_out_of_validity_planks_are_rejected_counted_and_replaced_by_seed(plan, tmp_path):
    cfg, specs, rejected = plan
    pitch = cfg["grid"]["pitch_m"]
    assert rejected["sag_above_max"] > 0 and rejected["sag_below_min"] > 0
    for spec in specs:
        if spec.robot_case:
            continue
        case = {"thickness_m": spec.scene.thickness_m, "force_n": spec.scene.force_n,
                "youngs_modulus_pa": spec.scene.material.youngs_modulus_pa,
                "position": spec.scene.load_position_m}
        sag_m, strain = sim.plank_sag_and_strain(cfg, case)
        assert 0.1 * pitch <= sag_m <= 0.06 and strain <= 0.01
    again: dict = {}
    assert [s.scene for s in sim.plan_samples(cfg, 0, again)] == [s.scene for s in specs]
    assert again == rejected
    # a strain limit inside the range rejects by strain too, and nothing beyond it is kept
    strict = planks_cfg("dataset.validity.max_bending_strain=0.002")
    counted: dict = {}
    kept = sim.plan_samples(strict, 0, counted)
    assert counted["strain_above_max"] > 0
    assert max(sim.plank_sag_and_strain(strict, {
        "thickness_m": s.scene.thickness_m, "force_n": s.scene.force_n,
        "youngs_modulus_pa": s.scene.material.youngs_modulus_pa,
        "position": s.scene.load_position_m})[1] for s in kept if not s.robot_case) <= 0.002
    # limits no plank can meet are one config error, not an endless draw
    with pytest.raises(ConfigError, match="rejects nearly every plank"):
        sim.plan_samples(planks_cfg("dataset.body.youngs_modulus_pa=[200e9,210e9]",
                                    "dataset.body.thickness_m=[0.014,0.015]",
                                    "dataset.anchor_share=0.0", "dataset.n_samples=80"), 0)


def test_a_share_of_the_training_planks_are_the_named_planks_under_random_loads(plan):
    cfg, specs, _ = plan
    anchors = [s for s in specs if s.extra_meta.get("anchor")]
    kept = [s for s in specs if not s.robot_case]
    # 0.15 of the draws, kept far more often than drawn planks: about a quarter of the kept
    assert 0.15 <= len(anchors) / len(kept) <= 0.35
    thickness = cfg["cases"]["thickness_m"]
    for spec in anchors:
        named = MATERIALS[spec.scene.material.name]
        # the table's material itself (its own Poisson's ratio), at the paper's thickness
        assert spec.scene.material == named and spec.scene.thickness_m == thickness[named.name]
        assert spec.split in ("train", "val") and not spec.extra_meta["held_out"]
    assert {s.scene.material.name for s in anchors} == {"plywood", "aluminium"}
    forces = [s.scene.force_n for s in anchors]
    assert min(forces) < 100 and max(forces) > 200
    # no anchors: the draw is the dataset without them
    plain = sim.plan_samples(planks_cfg("dataset.anchor_share=0.0"), seed=0)
    assert not any(s.extra_meta.get("anchor") for s in plain)
    with pytest.raises(ConfigError, match="anchor_share"):
        sim.plan_samples(planks_cfg("dataset.anchor_share=1.0"), seed=0)


def test_held_out_bands_and_named_planks_are_test_only(plan):
    cfg, specs, _ = plan
    splits = collections.Counter(s.split for s in specs)
    assert splits["train"] > 100 and splits["val"] > 15
    for spec in specs:
        modulus, thickness = spec.scene.material.youngs_modulus_pa, spec.scene.thickness_m
        in_band = 12e9 <= modulus <= 25e9 or 0.010 <= thickness <= 0.012
        assert bool(spec.extra_meta["held_out"]) == in_band
        if in_band or spec.robot_case:
            assert spec.split == "test", spec.name
        else:  # validation comes from the training bands; the test split is bands + names
            assert spec.split in ("train", "val"), spec.name
    named = {(s.scene.material.name, s.scene.thickness_m) for s in specs if s.robot_case}
    assert named == {("plywood", 0.0055), ("aluminium", 0.005)}
    assert sum(bool(s.extra_meta["held_out"]) for s in specs) > 40


def test_a_simulated_planks_dataset_holds_physical_conditions_and_its_rejections(tmp_path):
    cfg = planks_cfg("dataset.grid.resolution=16", "dataset.grid.pitch_m=0.04",
                     "dataset.n_samples=5", "dataset.cases.draws=1", "dataset.cases.payload_kg=[5.0]",
                     "dataset.cases.load_position_m=[0.3]", "dataset.camera.width_px=80",
                     "dataset.camera.height_px=60")
    out = sim.simulate_dataset(cfg, tmp_path / "planks", seed=0, progress=False)
    dataset = open_dataset(out)
    fields = {f.name: f for f in dataset.condition_fields}
    assert list(fields) == ["youngs_modulus_pa", "thickness_m", "force_n", "load_position_m"]
    assert fields["youngs_modulus_pa"].scale == "log" and fields["thickness_m"].scale == "linear"
    rejected = dataset.manifest["provenance"]["rejected"]
    assert set(rejected) == set(sim.VALIDITY_REASONS) and rejected["sag_below_min"] > 0
    matrix = dataset.condition_matrix()
    for row, entry in zip(matrix, dataset.samples_meta, strict=True):
        meta = entry["meta"]
        assert row[0] == pytest.approx(meta["youngs_modulus_pa"], rel=1e-6)
        assert row[1] == pytest.approx(meta["thickness_m"], rel=1e-6)
        # the FEM truth agrees with the beam (3 %, the bridge's physics tolerance)
        assert meta["max_deflection_m"] == pytest.approx(meta["beam_max_deflection_m"], rel=0.03)


# --- the physics over the new range -----------------------------------------------------------

@pytest.mark.parametrize("modulus_pa, thickness_m, force_n, position_m", [
    (2e9, 0.003, 20.0, 0.1),       # softest and thinnest: ~3 cm of sag
    (2e9, 0.015, 300.0, 0.3),      # softest, thickest
    (210e9, 0.003, 300.0, 0.3),    # stiffest, thinnest
    (210e9, 0.015, 300.0, 0.2),    # stiffest, thickest: a thick plate, shear matters most
])
def test_fem_matches_euler_bernoulli_at_the_corners_of_the_range(modulus_pa, thickness_m,
                                                                force_n, position_m):
    # A full-width strip load, as in tests/test_physics_fem.py: the case beam theory describes.
    scene = BridgeScene(0.6, 0.3, thickness_m, Material("plank", modulus_pa, 0.3, 1000.0),
                        force_n, position_m, load_patch_m=(0.04, 0.3))
    solution = solve(scene)
    expected_m, expected_x_m = beam.max_deflection_m(
        0.6, force_n, position_m, modulus_pa, scene.second_moment_m4, patch_length_m=0.04)
    assert solution.max_deflection_m == pytest.approx(expected_m, rel=0.03)
    assert solution.max_deflection_x_m == pytest.approx(expected_x_m, abs=0.006)


# --- the condition encoding -------------------------------------------------------------------

def test_log_scale_encodes_decades_evenly_and_a_hat_node_in_a_held_out_band_goes_untrained(plan):
    cfg, specs, _ = plan
    fields = sim.condition_fields(cfg)
    rows = np.array([[s.scene.material.youngs_modulus_pa, s.scene.thickness_m, s.scene.force_n,
                      s.scene.load_position_m] for s in specs])
    train = rows[[s.split == "train" for s in specs]]
    mixed = build_encoder("hat", fields, rows, bins=16,
                          kinds={"youngs_modulus_pa": "continuous", "thickness_m": "continuous"})
    low, high = mixed.codes[0].low, mixed.codes[0].high
    geometric_mean = math.sqrt(low * high)
    probe = np.array([[low, 0.005, 100, 0.3], [geometric_mean, 0.005, 100, 0.3],
                      [high, 0.005, 100, 0.3]])
    assert mixed.encode(probe)[:, 0] == pytest.approx([0.0, 0.5, 1.0], abs=1e-6)
    assert mixed.decode(mixed.encode(probe))[:, :2] == pytest.approx(probe[:, :2], rel=1e-5)
    assert mixed.dim == 1 + 1 + 16 + 16
    # the chosen encoding leaves nothing untrained; hat on E and t would, inside the bands
    assert untrained_levels(mixed, train) == []
    all_hat = build_encoder("hat", fields, rows, bins=16)
    untrained = untrained_levels(all_hat, train)
    assert any(u.startswith("thickness_m at 0.01") for u in untrained), untrained
    assert any(u.startswith("youngs_modulus_pa at 1.") for u in untrained), untrained
    # a checkpoint's encoder round-trips the per-field kinds and the scale
    again = type(mixed).from_dict(json.loads(json.dumps(mixed.to_dict())))
    assert np.array_equal(again.encode(probe), mixed.encode(probe))
    with pytest.raises(UserError, match=r"youngs_modulus_pa=1e\+12 Pa is outside the training "
                                        r"range \[2\.\d+e\+09, 2\.\d+e\+11\]"):
        mixed.encode(np.array([[1e12, 0.005, 100, 0.3]]))
    with pytest.raises(ConfigError, match="condition.kinds.stiffness"):
        build_encoder("hat", fields, rows, kinds={"stiffness": "continuous"})


# --- the material table -----------------------------------------------------------------------

def test_every_plank_material_has_its_numbers_and_sources():
    assert set(TABLE) <= set(PLANK_MATERIALS)
    for name in TABLE:
        material = MATERIALS[name]
        assert material.source and len(material.source) > 40, name
        assert 1e9 < material.youngs_modulus_pa < 300e9, name
        assert 0.2 <= material.poisson_ratio <= 0.4 and 300 < material.density_kg_m3 < 8000
        assert 0.002 <= material.typical_thickness_m <= 0.02, name
        # the source names a handbook, a standard or a data sheet (no bare numbers)
        assert any(word in material.source for word in
                   ("Handbook", "EN ", "data sheet", "ASM", "ISO")), name
    assert MATERIALS["steel"].youngs_modulus_pa > MATERIALS["aluminium"].youngs_modulus_pa \
        > MATERIALS["pine"].youngs_modulus_pa > MATERIALS["mdf"].youngs_modulus_pa \
        > MATERIALS["polycarbonate"].youngs_modulus_pa


def test_a_lookup_and_an_override_give_the_expected_condition():
    assert plank_condition("mdf") == {"youngs_modulus_pa": 3.5e9, "thickness_m": 0.012}
    assert plank_condition("mdf", thickness_m=0.009) == {"youngs_modulus_pa": 3.5e9,
                                                          "thickness_m": 0.009}
    assert plank_condition(None, 30e9, 0.004) == {"youngs_modulus_pa": 30e9,
                                                  "thickness_m": 0.004}
    for args, culprit in [(("unobtainium",), "unknown plank material 'unobtainium'"),
                          (("mdf", None, -0.005), "thickness_m must be a positive number"),
                          ((None, 30e9), "needs --thickness-m"),
                          ((None, None, 0.005), "needs --material NAME or --youngs-modulus-pa"),
                          ((None, -1e9, 0.005), "youngs_modulus_pa must be a positive")]:
        with pytest.raises(UserError, match=culprit) as info:
            plank_condition(*args)
        assert "\n" not in str(info.value)


# --- a tiny training and the robot's interface ------------------------------------------------

@pytest.fixture(scope="module")
def tiny_planks(tmp_path_factory):
    """A few 16³ planks of a 0.3 m span on 2 cm voxels, 3.2 mm thick, loaded at mid-span
    (E 3-30 GPa and 200-300 N: sags of 0.4-3 voxels), and an autoencoder trained on them. The
    thickness and the load position stay fixed: two dozen samples teach one trend, not four."""
    from defonet.training import train

    work = tmp_path_factory.mktemp("planks")
    cfg = planks_cfg("dataset.grid.resolution=16", "dataset.grid.pitch_m=0.02",
                     "dataset.grid.origin_m=[-0.0125,-0.1625,-0.1625]", "dataset.body.length_m=0.3",
                     "dataset.n_samples=40", "dataset.body.youngs_modulus_pa=[3.0e9,30.0e9]",
                     "dataset.body.thickness_m=[0.0032,0.0032]", "dataset.load.force_n=[200.0,300.0]",
                     "dataset.load.load_position_m=[0.15,0.15]", "~dataset.held_out",
                     "~dataset.cases", "dataset.anchor_share=0.0", "dataset.val_fraction=0.2",
                     "dataset.camera.width_px=80", "dataset.camera.height_px=60")
    data = sim.simulate_dataset(cfg, work / "data", seed=0, progress=False)
    overrides = [o for o in tiny_train_overrides(data, work) if o != "+experiment=bridge"]
    train_cfg = compose("train", ["+experiment=planks", *overrides, "loss=autoencoder",
                                  "condition.bins=4", "optim.lr_gamma=1.0", "trainer.max_epochs=80",
                                  "image_every_n_epochs=0", "logger=none"])
    train(train_cfg)
    return data, work / "model" / "generator.pt", cfg


def test_a_tiny_training_learns_that_a_stiffer_plank_sags_less(tiny_planks):
    from defonet.geometry.readout import max_deflection
    from defonet.models.checkpoint import load_generator

    data, checkpoint, _ = tiny_planks
    loaded = load_generator(checkpoint)
    dataset = open_dataset(data)
    assert [c.kind for c in loaded.encoder.codes] == ["continuous", "continuous", "", ""]
    index = dataset.indices("train")[0]
    arrays = dataset.arrays(index)
    sags = {}
    for modulus in (5e9, 10e9, 25e9):
        raw = np.array([[modulus, 0.0032, 250.0, 0.15]])
        output = loaded.predict(arrays["input"][None], raw)[0]
        sags[modulus] = max_deflection(arrays["undeformed_tsdf"], output, dataset.grid,
                                       loaded.readout_kind).max_m
    # beam theory: 4.9, 2.5 and 1.0 cm (sag ~ 1/E); the model keeps the order
    assert sags[5e9] > sags[10e9] > sags[25e9], sags
    assert sags[5e9] - sags[25e9] > 0.01, sags


@pytest.fixture(scope="module")
def view(tiny_planks, tmp_path_factory):
    """A depth PNG of an undeformed 3.2 mm plank from the dataset's camera, and its YAML."""
    from defonet.geometry.depth import render_depth, save_depth_png

    _, _, cfg = tiny_planks
    folder = tmp_path_factory.mktemp("view")
    scene = BridgeScene(0.3, 0.3, 0.0032, "pine", 200.0, 0.15)
    # the robot's full-size frame: enough points for the readout's 3x3 columns
    full = dataclasses.replace(sim.view_from_config(cfg), width_px=320, height_px=240)
    camera = sim.camera_for_scene(scene, full)
    png = save_depth_png(folder / "plank.png", render_depth(scene.undeformed_mesh(), camera))
    camera_yaml = folder / "camera.yaml"
    camera_yaml.write_text(yaml.safe_dump(camera.to_dict()))
    return png, camera_yaml


def _predict(tiny_planks, view, out, *plank):
    png, camera_yaml = view
    return ["predict", "--checkpoint", tiny_planks[1], "--depth", png, "--camera", camera_yaml,
            "--force-n", "250", "--load-position-m", "0.15", "--json", out / "result.json",
            "--precision", "fp32", *plank]


def test_predict_takes_a_material_with_its_override_or_the_physical_values(
        tiny_planks, view, tmp_path, capsys):
    for plank, expected in [
        (["--material", "pine", "--thickness-m", "0.0032"],
         {"youngs_modulus_pa": 10e9, "thickness_m": 0.0032}),
        (["--youngs-modulus-pa", "2e10", "--thickness-m", "0.0032"],
         {"youngs_modulus_pa": 2e10, "thickness_m": 0.0032}),
    ]:
        code, out, err = run_cli(_predict(tiny_planks, view, tmp_path, *plank), capsys)
        assert code == 0, err
        result = json.loads((tmp_path / "result.json").read_text())
        assert {k: result["condition"][k] for k in expected} == expected
        # the sag is read off the view, and the verdict follows it
        assert 0 < result["max_deflection_m"] < 0.1
        assert result["verdict"]["status"] in ("safe", "unsafe", "uncertain")
    code, out, err = run_cli(["assess-bridge", "--checkpoint", tiny_planks[1], "--depth",
                              view[0], "--camera", view[1], "--material", "pine",
                              "--thickness-m", "0.0032", "--payload-kg", "15", "20",
                              "--load-position-m", "0.15", "--precision", "fp32"], capsys)
    assert code == 0, err
    lines = out.strip().splitlines()
    assert "pine, t=0.0032 m" in lines[0] and len(lines) == 2 + 2
    # the heavier payload sags the same plank more
    assert float(lines[3].split()[2]) > float(lines[2].split()[2]), out


@pytest.mark.parametrize("plank, culprit", [
    # the table's pine board is 18 mm: outside the model's planks, refused, not extrapolated
    (["--material", "pine"], "thickness_m=0.018 m is outside the training range [0.003"),
    (["--material", "steel"], "youngs_modulus_pa=2e+11 Pa is outside the training range [3"),
    (["--material", "unobtainium"], "unknown plank material 'unobtainium'"),
    (["--material", "pine", "--thickness-m", "-0.003"],
     "thickness_m must be a positive number, got -0.003"),
    (["--youngs-modulus-pa", "2e10"], "--youngs-modulus-pa needs --thickness-m"),
])
def test_predict_refuses_what_the_planks_model_cannot_answer_in_one_line(
        tiny_planks, view, tmp_path, capsys, plank, culprit):
    code, out, err = run_cli(_predict(tiny_planks, view, tmp_path, *plank), capsys)
    assert code == 2 and culprit in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "result.json").exists()


# --- the evaluation's held-out-planks table ---------------------------------------------------

def _row(method, sample, predicted_m, fem_m, held_out=(), robot_case=False, material="plank",
         payload_kg=None, position_m=0.3):
    return {"method": method, "sample": sample, "scene": "bridge", "material": material,
            "payload_kg": payload_kg, "load_position_m": position_m, "robot_case": robot_case,
            "predicted_max_m": predicted_m, "fem_max_m": fem_m, "pitch_m": 0.01,
            "held_out": list(held_out)}


def test_the_held_out_planks_table_scores_errors_verdicts_and_coverage():
    from defonet.evaluation import scenarios
    from defonet.evaluation.markdown import scenario_markdown
    from defonet.evaluation.results import results_digest
    from defonet.models.calibration import Calibration

    rows = [
        # E band: 1 mm and 3 mm errors; the second plank is FEM-unsafe and predicted safe
        _row("gan", "p1", 0.011, 0.010, ["youngs_modulus_pa"]),
        _row("gan", "p2", 0.014, 0.017, ["youngs_modulus_pa"]),
        # t band: exact
        _row("gan", "p3", 0.004, 0.004, ["thickness_m"]),
        # not held out (a training-band plank), and a named paper plank
        _row("gan", "p4", 0.030, 0.001),
        _row("gan", "n1", 0.020, 0.0207, robot_case=True, material="plywood", payload_kg=5.0),
    ]
    absolute = Calibration(alpha=0.1, score="absolute", scale_floor_m=0.0, quantile=0.002, n=20,
                           split="val", samples=("v1",))
    table = scenarios.scenario_tables("planks", rows, calibrations={"gan": absolute})["planks"]
    held = table["held_out"]
    assert set(held) == {"all", "youngs_modulus_pa", "thickness_m"}
    assert held["all"]["n"] == 3 and held["youngs_modulus_pa"]["n"] == 2
    assert held["all"]["error_vox"]["gan"] == pytest.approx((0.1 + 0.3 + 0.0) / 3)
    assert held["youngs_modulus_pa"]["error_cm"]["gan"] == pytest.approx(0.2)
    assert held["all"]["verdicts"]["gan"] == {"correct": 2, "cases": 3,
                                              "fem_unsafe_called_safe": 1}
    interval = held["all"]["intervals"]["gan"]
    # +-2 mm holds p1 and p3, not p2 (3 mm off): 2 of 3
    assert interval["coverage"] == pytest.approx(2 / 3)
    # p2's interval (12-16 mm) straddles the 15 mm clearance: uncertain, not a wrong "safe"
    assert interval["verdicts"] == {"safe": 2, "unsafe": 0, "uncertain": 1}
    assert interval["fem_unsafe_called_safe"] == 0
    named = table["named"]["cells"]["plywood_payload5kg_at30cm"]
    assert named["n"] == 1 and named["rmse_cm"]["gan"] == pytest.approx(0.07)
    targets = {t["target"]: t for t in scenarios.planks_targets(table)}
    # 0.13 voxel mean error, no verdict wrong (uncertain is none), coverage 67 % < 85 %
    assert [t["met"] for t in targets.values()] == [True, True, False]
    text = "\n".join(scenario_markdown({"scenario_tables": {"planks": table},
                                        "methods": {"gan": {}}}))
    assert "Held-out planks" in text and "E band" in text and "66.7%" in text
    digest = results_digest({"planks": {"scenario_tables": {"planks": table}}}, {}, "cpu", None)
    measures = [r["measure"] for r in digest["rows"]]
    assert "max-deflection error (voxels), E band planks (n=2)" in measures
    assert scenarios.paper_scenario("planks", {"bridge"}) == "planks"


def test_a_bridge_checkpoint_refuses_a_modulus_it_was_not_trained_on(tmp_path, capsys):
    from predictor_support import roi_flat, tiny_checkpoint, write_view

    png, camera_yaml = write_view(tmp_path)
    checkpoint = tiny_checkpoint(tmp_path / "generator.pt")
    argv = ["predict", "--checkpoint", checkpoint, "--depth", png, "--camera", camera_yaml,
            "--payload-kg", "5", "--load-position-m", "0.3", "--roi", *roi_flat()]
    code, out, err = run_cli([*argv, "--material", "plywood", "--youngs-modulus-pa", "5e9"],
                             capsys)
    assert code == 2 and "not conditioned on a Young's modulus" in err
    assert len(err.strip().splitlines()) == 1
    # its categorical material, as before
    code, out, err = run_cli([*argv, "--material", "plywood"], capsys)
    assert code == 0 and "material=plywood" in out, err
    code, out, err = run_cli([*argv, "--material", "mdf"], capsys)
    assert code == 2 and "material='mdf' is not one the model was trained on" in err


def test_the_paper_planks_through_the_planks_model_are_held_to_the_bridge_model():
    from defonet.evaluation.markdown import named_planks_target, targets_markdown

    def cells(rmse_cm):
        return {"cells": {f"c{i}": {"n": 1, "rmse_cm": {"gan": v}} for i, v in enumerate(rmse_cm)}}

    bridge = {"grid": {"pitch_m": 0.01}, "scenario_tables": {"table_i": cells([0.1, 0.3])}}
    close = {"grid": {"pitch_m": 0.01},
             "scenario_tables": {"planks": {"named": cells([0.2, 0.3]), "held_out": {}}}}
    far = {"grid": {"pitch_m": 0.01},
           "scenario_tables": {"planks": {"named": cells([0.4, 0.3]), "held_out": {}}}}
    # bridge 0.2 voxel; planks 0.25 (within 0.05) and 0.35 (not)
    assert named_planks_target({"bridge": bridge, "planks": close})[0]["met"] is True
    assert named_planks_target({"bridge": bridge, "planks": far})[0]["met"] is False
    assert named_planks_target({"planks": far}) == []
    assert "0.350 vs 0.200 vox" in "\n".join(targets_markdown({"bridge": bridge, "planks": far}))
    # the README's row: the planks model's figure, the bridge model's beside it
    from defonet.evaluation.results import _named_planks_rows, results_digest

    row, = _named_planks_rows({"bridge": bridge, "planks": far})
    assert row["gan"] == pytest.approx(0.35) and row["autoencoder"] is None
    assert row["measure"].endswith("mean of the cells; bridge model 0.200")
    alone, = [r for r in results_digest({"planks": far}, {}, "cpu", None)["rows"]
              if r["measure"].startswith("the paper's two planks")]
    assert alone["measure"].endswith("mean of the cells")


def test_the_route_planner_conditions_a_planks_model_on_the_maps_plank(tmp_path):
    import types

    from defonet.planning.safety import Estimate
    from defonet.predictor import model_deformation

    calls = []

    class Recorder:
        """Answers like a Predictor and keeps what it was asked."""

        def predict(self, depth, camera, **kwargs):
            calls.append(kwargs)
            return types.SimpleNamespace(max_deflection_m=0.01, condition=kwargs)

        def estimate(self, sag_m, condition):
            return Estimate(sag_m)

    region = types.SimpleNamespace(name="shelf", kind="bridge", material="pine",
                                   thickness_m=0.012, span_m=0.6,
                                   params={"view": {"depth": "d.png", "camera": "c.yaml"}})
    deformation = model_deformation({"bridge": Recorder()}, tmp_path)
    assert deformation(region, 5.0).deflection_m == 0.01
    assert calls[0]["material"] == "pine" and calls[0]["thickness_m"] == 0.012
    assert calls[0]["load_position_m"] == 0.3
