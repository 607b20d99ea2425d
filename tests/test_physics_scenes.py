"""Materials, loads, closed forms and scene validation: clear one-line errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from defonet.errors import ConfigError
from defonet.physics import beam
from defonet.physics.fem import solve
from defonet.physics.indentation import layered_centre_sink_m
from defonet.physics.loads import (
    TURTLEBOT2_CLEARANCE_M,
    WHEEL_LOAD_SHARE,
    robot_weight_n,
    wheel_force_n,
)
from defonet.physics.materials import MATERIALS, Material, get_material
from defonet.physics.scenes import BridgeScene, PressurePatchFoamScene


def test_registry_has_the_papers_materials_with_sources():
    for name in ("aluminium", "plywood", "solid_wood", "steel", "pu_foam_soft", "pu_foam_firm"):
        material = get_material(name)
        assert material.source and 0 <= material.poisson_ratio < 0.5
    assert get_material("aluminium").youngs_modulus_pa == pytest.approx(69e9, rel=0.05)
    custom = Material("mine", 1e9, 0.2, 500.0)
    assert get_material(custom) is custom


def test_unknown_material_is_one_line_listing_known_names():
    with pytest.raises(ConfigError) as info:
        get_material("unobtainium")
    message = str(info.value)
    assert "\n" not in message and "unobtainium" in message
    assert all(name in message for name in MATERIALS)


@pytest.mark.parametrize("nu", [0.5, 0.7, -1.0])
def test_poisson_ratio_out_of_range_is_rejected(nu):
    with pytest.raises(ConfigError, match="poisson_ratio"):
        Material("bad", 1e9, nu, 500.0)


@pytest.mark.parametrize("field, kwargs", [
    ("length_m", dict(length_m=0.0)), ("width_m", dict(width_m=-0.3)),
    ("thickness_m", dict(thickness_m=0.0)), ("load_position_m", dict(load_position_m=0.7)),
    ("load_position_m", dict(load_position_m=0.01)), ("force_n", dict(force_n=-1.0)),
    ("load_patch_m", dict(load_patch_m=(0.04, 0.5))),
])
def test_bad_bridge_values_name_the_field(field, kwargs):
    args = dict(length_m=0.6, width_m=0.3, thickness_m=0.006, material="plywood", force_n=100.0,
                load_position_m=0.3)
    args.update(kwargs)
    with pytest.raises(ConfigError, match=field) as info:
        BridgeScene(**args)
    assert "\n" not in str(info.value)


def test_bad_foam_values_name_the_field():
    with pytest.raises(ConfigError, match="wheel"):
        PressurePatchFoamScene(0.4, 0.4, 0.08, "pu_foam_soft", 10.0, 0.2, wheel="track")
    with pytest.raises(ConfigError, match="material"):
        PressurePatchFoamScene(0.4, 0.4, 0.08, "jelly", 10.0, 0.2)


def test_robot_forces():
    assert robot_weight_n(5.0) == pytest.approx(11.3 * 9.81)
    # Two side wheels and two castors carry the whole robot.
    total = 2 * wheel_force_n("side", 5.0) + 2 * wheel_force_n("castor", 5.0)
    assert total == pytest.approx(robot_weight_n(5.0))
    assert sum(2 * s for s in WHEEL_LOAD_SHARE.values()) == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="payload_kg"):
        robot_weight_n(-1.0)


def test_beam_formula_classic_cases_and_reciprocity():
    e, i, length = 70e9, 1e-8, 0.8
    mid = beam.simply_supported_deflection_m(length / 2, length, 100.0, length / 2, e, i)
    assert mid == pytest.approx(100.0 * length**3 / (48 * e * i), rel=1e-12)
    # Maxwell–Betti: deflection at x from a load at a equals deflection at a from a load at x.
    w_xa = beam.simply_supported_deflection_m(0.2, length, 100.0, 0.5, e, i)
    w_ax = beam.simply_supported_deflection_m(0.5, length, 100.0, 0.2, e, i)
    assert w_xa == pytest.approx(w_ax, rel=1e-12)
    assert beam.simply_supported_deflection_m(np.array([0.0, length]), length, 100.0, 0.3, e,
                                              i) == pytest.approx([0.0, 0.0], abs=1e-15)
    patch = beam.patch_load_deflection_m(0.3, length, 100.0, 0.3, 1e-4, e, i)
    point = beam.simply_supported_deflection_m(0.3, length, 100.0, 0.3, e, i)
    assert patch == pytest.approx(point, rel=1e-6)
    assert beam.rectangular_second_moment_m4(0.3, 0.01) == pytest.approx(0.3 * 1e-6 / 12)


def test_layered_estimate_tends_to_half_space_square_footing():
    # Centre of a square on a half-space: s = 1.12 q B (1 − ν²) / E (Bowles, table 5-2).
    q, b, e, nu = 1e4, 0.1, 1e6, 0.3
    deep = layered_centre_sink_m(q * b * b, (b, b), 1e3, e, nu)
    assert deep == pytest.approx(1.122 * q * b * (1 - nu**2) / e, rel=0.005)
    shallow = layered_centre_sink_m(q * b * b, (b, b), 0.05, e, nu)
    assert shallow < deep  # a thin layer on a rigid floor is stiffer


def test_paper_bridge_outcome_only_loaded_plywood_exceeds_clearance():
    # The bridge dataset's dimensions (conf/dataset/bridge.yaml): worst case = mid-span.
    thickness = {"plywood": 0.006, "aluminium": 0.005}
    unsafe = set()
    for material in ("plywood", "aluminium"):
        for payload in (0.0, 5.0):
            scene = BridgeScene(0.6, 0.3, thickness[material], material, robot_weight_n(payload),
                                0.3)
            if solve(scene).max_deflection_m > TURTLEBOT2_CLEARANCE_M:
                unsafe.add((material, payload))
    assert unsafe == {("plywood", 5.0)}
    aluminium = solve(BridgeScene(0.6, 0.3, 0.005, "aluminium", robot_weight_n(5.0), 0.3))
    assert 0.001 < aluminium.max_deflection_m < 0.004  # "~2 mm"
    assert math.isfinite(aluminium.seconds) and aluminium.n_unknowns > 1000


def test_the_public_foam_scene_is_the_one_the_foam_dataset_simulates():
    """`defonet.physics` exports the scene conf/dataset/foam.yaml plans (a rigid wheel on
    finite-strain foam), and a reach for the old public name points to it, not to the
    small-strain pressure-patch model."""
    import yaml

    import defonet.physics as physics
    from defonet.data.foam_paths import plan_foam_paths

    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "conf" / "dataset"
                          / "foam.yaml").read_text())
    paths = plan_foam_paths(cfg, 24, np.random.default_rng(0))
    scenes = [spec.scene for path in paths for spec in path]
    assert scenes and all(type(s) is physics.WheelOnFoamScene for s in scenes)
    assert {s.physics_model for s in scenes} == {"hyperelastic"}
    assert "WheelOnFoamScene" in physics.__all__ and "solve_wheel_path" in physics.__all__
    assert not any("Patch" in name for name in physics.__all__)
    with pytest.raises(AttributeError, match="WheelOnFoamScene"):
        physics.FoamScene  # noqa: B018
    for name in physics.__all__:  # every exported name resolves
        assert getattr(physics, name) is not None
