"""Route planning on a grid map: the paper's two outcomes and the planner's geometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from defonet.errors import UserError
from defonet.planning.route import NoRouteError, format_route, plan_route, plot_route
from defonet.planning.safety import TURTLEBOT2_CLEARANCE_M
from defonet.planning.terrain import load_terrain, terrain_from_dict

PAPER_MAP = Path(__file__).resolve().parents[1] / "conf" / "maps" / "paper_route.yaml"
G_M_S2 = 9.81
ROBOT_KG = 6.3


def layer_compression_sink_m(region, payload_kg, youngs_pa=150e3, wheel_share=0.25,
                             patch_m2=0.02 * 0.04):
    """Uniaxial compression of a foam layer under one wheel patch: sink = p h / E."""
    if region.kind != "foam":
        raise AssertionError("only foam regions here")
    force_n = wheel_share * (ROBOT_KG + payload_kg) * G_M_S2
    return force_n / patch_m2 * region.thickness_m / youngs_pa


def test_loaded_robot_goes_around_the_foam():
    terrain = load_terrain(PAPER_MAP)
    plan = plan_route(terrain, layer_compression_sink_m, payload_kg=5.0)
    assert plan.obstacles == ["foam_board"]
    assert "foam_board" not in plan.regions_crossed
    straight_m = math.dist(terrain.start_m, terrain.goal_m)
    assert plan.length_m > 1.5 * straight_m  # the detour round the wall


def test_unloaded_robot_goes_over_the_foam_and_is_faster():
    terrain = load_terrain(PAPER_MAP)
    light = plan_route(terrain, layer_compression_sink_m, payload_kg=0.0)
    heavy = plan_route(terrain, layer_compression_sink_m, payload_kg=5.0)
    assert light.obstacles == []
    assert "foam_board" in light.regions_crossed
    # straight along a row of cells: length equals the start-goal distance exactly
    assert light.length_m == pytest.approx(math.dist(terrain.start_m, terrain.goal_m))
    assert light.travel_time_s < heavy.travel_time_s


@pytest.mark.parametrize("half_width_m, policy, crosses", [
    (0.001, True, True),     # 10 ± 1 mm: safe, crossed
    (0.008, True, False),    # 10 ± 8 mm straddles 15 mm: uncertain, an obstacle by default
    (0.008, False, True),    # ... unless the planner acts on the point estimate (10 mm, safe)
    (math.inf, True, False),  # an unbounded margin: uncertain
])
def test_an_uncertain_region_is_an_obstacle_unless_told_otherwise(half_width_m, policy, crosses):
    """A model's estimate with its calibrated margin: an interval straddling the clearance
    makes the foam an obstacle (the safe default), or not when the planner is told to act
    on the point estimate."""
    from defonet.planning.safety import Estimate

    terrain = load_terrain(PAPER_MAP)

    def model(region, payload_kg):
        return Estimate(0.010, half_width_m, 0.9)

    plan = plan_route(terrain, model, payload_kg=0.0, uncertain_is_obstacle=policy)
    assert ("foam_board" in plan.regions_crossed) == crosses
    assert plan.obstacles == ([] if crosses else ["foam_board"])
    expected = "safe" if half_width_m == 0.001 else "uncertain"
    assert plan.verdicts["foam_board"].status == expected
    assert plan.to_dict()["uncertain_is_obstacle"] is policy
    assert expected.upper() in format_route(plan)


def test_travel_time_uses_region_speeds():
    terrain = load_terrain(PAPER_MAP)
    plan = plan_route(terrain, layer_compression_sink_m, payload_kg=0.0)
    foam = terrain.region("foam_board")
    foam_m = foam.size_m[0]
    expected_s = (plan.length_m - foam_m) / terrain.speed_m_s + foam_m / foam.speed_m_s
    assert plan.travel_time_s == pytest.approx(expected_s, rel=1e-9)


def test_heavier_payload_never_gives_a_faster_route():
    terrain = load_terrain(PAPER_MAP)
    times = [plan_route(terrain, layer_compression_sink_m, p).travel_time_s
             for p in (0.0, 2.0, 5.0, 8.0)]
    assert all(a <= b + 1e-9 for a, b in zip(times, times[1:]))


def _open_map(**extra):
    data = {"cell_m": 0.1, "size_m": [3.0, 1.0], "start_m": [0.25, 0.45],
            "goal_m": [2.75, 0.45], "speed_m_s": 0.5}
    data.update(extra)
    return terrain_from_dict(data)


def test_diagonal_route_has_euclidean_length():
    terrain = terrain_from_dict({"cell_m": 0.1, "size_m": [1.0, 1.0], "start_m": [0.05, 0.05],
                                 "goal_m": [0.95, 0.95]})
    plan = plan_route(terrain, lambda region, payload: 0.0, payload_kg=0.0)
    assert plan.length_m == pytest.approx(math.hypot(0.9, 0.9))
    assert plan.travel_time_s == pytest.approx(plan.length_m / terrain.speed_m_s)


def test_bridge_closed_form_blocks_only_when_loaded():
    """Euler-Bernoulli mid-span sag of a 6 mm plywood plank over the clearance only at 5 kg."""
    terrain = _open_map(regions=[
        {"name": "wall_top", "kind": "wall", "box_m": [1.0, 0.2, 2.0, 1.0]},
        {"name": "wall_bottom", "kind": "wall", "box_m": [1.0, 0.0, 2.0, 0.1]},
        {"name": "plank", "kind": "bridge", "box_m": [1.2, 0.1, 1.8, 0.2],
         "material": "plywood", "thickness_m": 0.006},
    ])

    def beam_sag_m(region, payload_kg):
        force_n = (ROBOT_KG + payload_kg) * G_M_S2
        width_m = 0.2  # the plank is wider than its one-cell footprint on this map
        second_moment_m4 = width_m * region.thickness_m**3 / 12
        return force_n * region.span_m**3 / (48 * 8e9 * second_moment_m4)

    plank = terrain.region("plank")
    assert beam_sag_m(plank, 0.0) < TURTLEBOT2_CLEARANCE_M < beam_sag_m(plank, 5.0)
    assert plan_route(terrain, beam_sag_m, 0.0).regions_crossed == ["plank"]
    with pytest.raises(NoRouteError, match="no route"):
        plan_route(terrain, beam_sag_m, 5.0)


def test_unknown_deflection_blocks_the_region():
    terrain = load_terrain(PAPER_MAP)
    plan = plan_route(terrain, lambda region, payload: float("nan"), payload_kg=0.0)
    assert plan.obstacles == ["foam_board"]


def test_route_png_and_summary(tmp_path):
    terrain = load_terrain(PAPER_MAP)
    plan = plan_route(terrain, layer_compression_sink_m, payload_kg=5.0)
    png = plot_route(terrain, plan, tmp_path / "route.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["route.png"]
    text = format_route(plan)
    assert "UNSAFE" in text and f"{plan.length_m:.2f} m" in text
    assert np.allclose(plan.points_m[0], terrain.centre_m(terrain.cell_of(terrain.start_m)))


@pytest.mark.parametrize("patch, message", [
    ({"cell_m": 0}, "cell_m"),
    ({"regions": [{"name": "f", "kind": "lava", "box_m": [0, 0, 1, 1]}]}, "kind"),
    ({"regions": [{"name": "f", "kind": "foam", "box_m": [0, 0, 1, 1]}]}, "material"),
    ({"regions": [{"name": "w", "kind": "wall", "box_m": [0, 0, 1, 1]}]}, "start_m"),
    ({"goal_m": [9.0, 0.5]}, "outside"),
])
def test_bad_maps_are_one_line_user_errors(patch, message):
    with pytest.raises(UserError, match=message) as info:
        _open_map(**patch)
        plan_route(_open_map(**patch), lambda r, p: 0.0, 0.0)
    assert "\n" not in str(info.value)


def test_paper_outcomes_with_the_physics_closed_forms():
    """Our soft PU foam and Turtlebot wheel loads: castor sink crosses 15 mm only when loaded."""
    from defonet.planning.route import closed_form_deformation

    terrain = load_terrain(PAPER_MAP)
    deformation = closed_form_deformation()
    foam = terrain.region("foam_board")
    assert deformation(foam, 0.0) < TURTLEBOT2_CLEARANCE_M < deformation(foam, 5.0)
    assert "foam_board" in plan_route(terrain, deformation, 0.0).regions_crossed
    assert "foam_board" not in plan_route(terrain, deformation, 5.0).regions_crossed


def test_closed_form_bridge_sag_scales_with_load_and_cube_of_span():
    from defonet.planning.route import closed_form_deformation

    terrain = _open_map(regions=[
        {"name": "short", "kind": "bridge", "box_m": [0.5, 0.0, 1.1, 0.3],
         "material": "plywood", "thickness_m": 0.006},
        {"name": "long", "kind": "bridge", "box_m": [1.5, 0.0, 2.7, 0.3],
         "material": "plywood", "thickness_m": 0.006},
    ])
    sag = closed_form_deformation()
    short, long_ = terrain.region("short"), terrain.region("long")
    ratio_load = sag(short, 5.0) / sag(short, 0.0)
    assert ratio_load == pytest.approx((6.3 + 5.0) / 6.3, rel=1e-9)  # linear elasticity
    # doubling the span: ~8x for a point load (the 4 cm axle patch makes it slightly more)
    assert 7.9 < sag(long_, 0.0) / sag(short, 0.0) < 8.3


def test_paper_outcomes_with_fem_truth():
    """The same two outcomes when the planner asks the FEM (the paper's ground truth)."""
    from defonet.planning.route import fem_deformation

    terrain = load_terrain(PAPER_MAP)
    deformation = fem_deformation()
    light, heavy = (plan_route(terrain, deformation, p) for p in (0.0, 5.0))
    assert "foam_board" in light.regions_crossed and light.obstacles == []
    assert heavy.obstacles == ["foam_board"] and "foam_board" not in heavy.regions_crossed


def test_waypoints_keep_start_turns_and_goal():
    from defonet.planning.route import waypoints_m

    terrain = load_terrain(PAPER_MAP)
    light = plan_route(terrain, layer_compression_sink_m, payload_kg=0.0)
    assert len(waypoints_m(light)) == 2  # a straight run: start and goal only
    heavy = plan_route(terrain, layer_compression_sink_m, payload_kg=5.0)
    corners = waypoints_m(heavy)
    assert np.allclose(corners[0], heavy.points_m[0]) and np.allclose(corners[-1],
                                                                      heavy.points_m[-1])
    # the polyline through the corners has the route's length (straight runs in between)
    assert np.linalg.norm(np.diff(corners, axis=0), axis=1).sum() == pytest.approx(heavy.length_m)
