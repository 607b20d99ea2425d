"""Fastest route on a terrain map, with deformable regions judged by their predicted sink.

Paper §IV-B: the robot predicts how far its wheels would sink into a foam board (or how far a
bridge would sag) under its payload; a region whose deformation reaches the ground clearance is
marked as an obstacle, and the planner takes the fastest remaining route. The deformation of a
region comes from a callable `deformation(region, payload_kg) -> metres` so the same planner
runs on FEM truth, on a closed form or on a trained network's prediction.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defonet import outputs
from defonet.errors import UserError
from defonet.planning.safety import (
    TURTLEBOT2_CLEARANCE_M,
    Estimate,
    Verdict,
    assess_estimate,
    blocks,
)
from defonet.planning.terrain import Region, TerrainMap

#: (region, payload_kg) -> predicted worst sink/deflection under the robot, metres (down > 0),
#: bare or as an `Estimate` with a calibrated margin (a trained model's)
DeformationFn = Callable[[Region, float], float | Estimate]


class NoRouteError(UserError):
    """Start and goal are not connected once unsafe regions are blocked."""


@dataclass
class RoutePlan:
    payload_kg: float
    clearance_m: float
    cells: list[tuple[int, int]]
    points_m: np.ndarray  # (N, 2) cell centres, start to goal
    length_m: float
    travel_time_s: float
    regions_crossed: list[str]
    verdicts: dict[str, Verdict] = field(default_factory=dict)
    uncertain_is_obstacle: bool = True

    @property
    def obstacles(self) -> list[str]:
        """Deformable regions turned into obstacles by their verdict."""
        return [name for name, verdict in self.verdicts.items()
                if blocks(verdict, self.uncertain_is_obstacle)]

    def to_dict(self) -> dict:
        return {
            "payload_kg": self.payload_kg,
            "clearance_m": self.clearance_m,
            "length_m": self.length_m,
            "travel_time_s": self.travel_time_s,
            "regions_crossed": self.regions_crossed,
            "obstacles": self.obstacles,
            "uncertain_is_obstacle": self.uncertain_is_obstacle,
            "verdicts": {name: v.to_dict() for name, v in self.verdicts.items()},
            "points_m": self.points_m.round(4).tolist(),
        }


def assess_regions(terrain: TerrainMap, deformation: DeformationFn, payload_kg: float,
                   clearance_m: float = TURTLEBOT2_CLEARANCE_M) -> dict[str, Verdict]:
    """A verdict for every deformable region under the robot with `payload_kg`."""
    return {
        region.name: assess_estimate(deformation(region, float(payload_kg)), clearance_m)
        for region in terrain.regions if region.deformable
    }


def passable_cells(terrain: TerrainMap, blocked: set[str]) -> np.ndarray:
    """(nx, ny) bool: cells the robot may enter (not a wall, not a blocked region)."""
    passable = np.ones(terrain.shape, dtype=bool)
    for index, region in enumerate(terrain.regions):
        if region.kind == "wall" or region.name in blocked:
            passable[terrain.labels == index] = False
    return passable


def cell_speeds_m_s(terrain: TerrainMap) -> np.ndarray:
    speeds = np.full(terrain.shape, terrain.speed_m_s, dtype=float)
    for index, region in enumerate(terrain.regions):
        if region.speed_m_s is not None:
            speeds[terrain.labels == index] = region.speed_m_s
    return speeds


_STEPS = ((1, 0), (0, 1), (1, 1), (1, -1))


def grid_graph(terrain: TerrainMap, passable: np.ndarray):
    """8-connected graph of passable cells; edge weight = travel time in seconds.

    Half of each step is driven at each end cell's speed. A diagonal step needs both cells it
    cuts past to be passable, so the path never clips the corner of an obstacle.
    """
    import networkx as nx

    speeds = cell_speeds_m_s(terrain)
    graph = nx.Graph()
    nx_, ny_ = terrain.shape
    for i, j in zip(*np.nonzero(passable)):
        graph.add_node((int(i), int(j)))
    for i, j in list(graph.nodes):
        for di, dj in _STEPS:
            a, b = i + di, j + dj
            if not (0 <= a < nx_ and 0 <= b < ny_ and passable[a, b]):
                continue
            if di and dj and not (passable[a, j] and passable[i, b]):
                continue
            length_m = terrain.cell_m * math.hypot(di, dj)
            time_s = 0.5 * length_m / speeds[i, j] + 0.5 * length_m / speeds[a, b]
            graph.add_edge((i, j), (a, b), length_m=length_m, time_s=time_s)
    return graph


def plan_route(terrain: TerrainMap, deformation: DeformationFn, payload_kg: float,
               clearance_m: float = TURTLEBOT2_CLEARANCE_M,
               uncertain_is_obstacle: bool = True) -> RoutePlan:
    """Fastest route from the map's start to its goal, unsafe deformable regions blocked
    (and uncertain ones, unless `uncertain_is_obstacle` is false: then their point estimate
    decides)."""
    import networkx as nx

    verdicts = assess_regions(terrain, deformation, payload_kg, clearance_m)
    blocked = {name for name, verdict in verdicts.items()
               if blocks(verdict, uncertain_is_obstacle)}
    passable = passable_cells(terrain, blocked)
    start, goal = terrain.cell_of(terrain.start_m), terrain.cell_of(terrain.goal_m)
    for what, cell in (("start", start), ("goal", goal)):
        if not passable[cell]:
            region = terrain.region_at(cell)
            raise NoRouteError(f"the {what} lies on {region.name!r}, unsafe for payload "
                               f"{payload_kg:g} kg")
    graph = grid_graph(terrain, passable)
    try:
        cells = nx.shortest_path(graph, start, goal, weight="time_s")
    except nx.NetworkXNoPath:
        raise NoRouteError(
            f"no route from start to goal with payload {payload_kg:g} kg "
            f"(blocked: {sorted(blocked) or 'walls only'})"
        ) from None
    edges = list(zip(cells[:-1], cells[1:]))
    crossed: list[str] = []
    for cell in cells:
        region = terrain.region_at(cell)
        if region is not None and region.name not in crossed:
            crossed.append(region.name)
    return RoutePlan(
        payload_kg=float(payload_kg), clearance_m=clearance_m, cells=[tuple(c) for c in cells],
        points_m=np.array([terrain.centre_m(c) for c in cells]),
        length_m=float(sum(graph.edges[e]["length_m"] for e in edges)),
        travel_time_s=float(sum(graph.edges[e]["time_s"] for e in edges)),
        regions_crossed=crossed, verdicts=verdicts, uncertain_is_obstacle=uncertain_is_obstacle,
    )


def waypoints_m(plan: RoutePlan) -> np.ndarray:
    """The route's start, turning points and goal (cell centres where the heading changes)."""
    points = plan.points_m
    if len(points) <= 2:
        return points
    steps = np.diff(points, axis=0)
    turns = np.nonzero(np.any(np.abs(steps[1:] - steps[:-1]) > 1e-9, axis=1))[0] + 1
    return points[np.r_[0, turns, len(points) - 1]]


def format_route(plan: RoutePlan) -> str:
    lines = [f"payload {plan.payload_kg:g} kg, clearance {plan.clearance_m * 1000:.1f} mm"]
    for name, verdict in plan.verdicts.items():
        lines.append(f"  {name:<16} {verdict.label:<9} {verdict.reason}")
    crossed = ", ".join(plan.regions_crossed) or "hard floor only"
    lines.append(f"route: {len(plan.cells)} cells over {crossed}")
    corners = waypoints_m(plan)
    shown = " -> ".join(f"({x:.2f}, {y:.2f})" for x, y in corners[:12])
    lines.append(f"waypoints (m): {shown}{' -> ...' if len(corners) > 12 else ''}")
    lines.append(f"length {plan.length_m:.2f} m, travel time {plan.travel_time_s:.1f} s")
    return "\n".join(lines)


_KIND_COLOURS = {"floor": "#d9d9d9", "wall": "#404040", "foam": "#f4c542", "bridge": "#8c6d46"}


def plot_route(terrain: TerrainMap, plan: RoutePlan | None, path: str | Path) -> Path:
    """Write a PNG of the map (regions, blocked ones hatched) and the route; atomic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    path = Path(path)
    fig, ax = plt.subplots(figsize=(6, 6 * terrain.size_m[1] / max(terrain.size_m[0], 1e-9) + 0.8))
    ax.add_patch(Rectangle((0, 0), *terrain.size_m, color=_KIND_COLOURS["floor"], zorder=0))
    blocked = set(plan.obstacles) if plan else set()
    for region in terrain.regions:
        ax.add_patch(Rectangle(region.lower_m, *region.size_m, color=_KIND_COLOURS[region.kind],
                               hatch="xx" if region.name in blocked else None, ec="k", lw=0.5,
                               zorder=1))
        ax.text(region.lower_m[0] + region.size_m[0] / 2, region.lower_m[1] + region.size_m[1] / 2,
                region.name + (f" ({plan.verdicts[region.name].status})"
                               if region.name in blocked else ""), ha="center",
                va="center", fontsize=8, zorder=3)
    if plan is not None:
        ax.plot(plan.points_m[:, 0], plan.points_m[:, 1], "-", color="tab:blue", lw=2, zorder=2)
        ax.set_title(f"payload {plan.payload_kg:g} kg: {plan.length_m:.2f} m, "
                     f"{plan.travel_time_s:.1f} s")
    ax.plot(*terrain.start_m, "o", color="tab:green", ms=8, zorder=4, label="start")
    ax.plot(*terrain.goal_m, "X", color="tab:red", ms=10, zorder=4, label="goal")
    ax.set_xlim(0, terrain.size_m[0])
    ax.set_ylim(0, terrain.size_m[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    try:
        with outputs.atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


# -- physics-based deformation sources (FEM truth or closed forms) -------------------------

def bridge_width_m(region: Region) -> float:
    """A bridge board's width: `width_m` if the map gives it, else its footprint's width."""
    return float(region.params.get("width_m", region.width_m))


def closed_form_deformation(robot_mass_kg: float | None = None) -> DeformationFn:
    """Deformation from closed forms: Euler–Bernoulli sag for bridges, layered Boussinesq sink
    (Steinbrenner) for foam, worst wheel. The robot's weight sits at mid-span: for a point load
    on a simply supported span the maximum deflection is largest there.
    """
    from defonet.physics.indentation import layered_centre_sink_m
    from defonet.physics.loads import TURTLEBOT2_MASS_KG, WHEEL_CONTACT_PATCH_M, wheel_force_n
    from defonet.physics.materials import get_material
    from defonet.planning.closed_forms import robot_bridge_sag_m

    mass_kg = TURTLEBOT2_MASS_KG if robot_mass_kg is None else robot_mass_kg

    def deformation(region: Region, payload_kg: float) -> float:
        material = get_material(region.material)
        if region.kind == "bridge":
            return robot_bridge_sag_m(region.material, region.span_m, bridge_width_m(region),
                                      region.thickness_m, payload_kg, region.span_m / 2,
                                      mass_kg)[0]
        if region.kind == "foam":
            return max(
                layered_centre_sink_m(wheel_force_n(wheel, payload_kg, mass_kg), patch,
                                      region.thickness_m, material.youngs_modulus_pa,
                                      material.poisson_ratio)
                for wheel, patch in WHEEL_CONTACT_PATCH_M.items()
            )
        raise UserError(f"region {region.name!r} of kind {region.kind!r} does not deform")

    return deformation


def fem_deformation(robot_mass_kg: float | None = None) -> DeformationFn:
    """Deformation from the FEM: the robot at mid-span of a bridge (`physics.fem.solve`); each
    wheel kind pressed into the middle of a foam board (the rigid-wheel hyperfoam contact of
    `physics.fem.solve_wheel_path`); the worst wheel counts. Results are cached per (region,
    payload) since a map query repeats them.
    """
    from defonet.physics.fem import solve
    from defonet.physics.loads import TURTLEBOT2_MASS_KG, WHEEL_LOAD_SHARE, robot_weight_n
    from defonet.physics.loads import wheel_force_n as wheel_n
    from defonet.physics.scenes import BridgeScene, WheelOnFoamScene

    mass_kg = TURTLEBOT2_MASS_KG if robot_mass_kg is None else robot_mass_kg
    cache: dict[tuple[str, float], float] = {}

    def deformation(region: Region, payload_kg: float) -> float:
        key = (region.name, float(payload_kg))
        if key in cache:
            return cache[key]
        if region.kind == "bridge":
            scene = BridgeScene(region.span_m, bridge_width_m(region), region.thickness_m,
                                region.material, robot_weight_n(payload_kg, mass_kg),
                                region.span_m / 2)
            value = solve(scene).max_deflection_m
        elif region.kind == "foam":
            length_m, width_m = region.size_m
            value = max(
                solve(WheelOnFoamScene(length_m, width_m, region.thickness_m, region.material,
                                       wheel, wheel_n(wheel, payload_kg, mass_kg),
                                       length_m / 2)).max_deflection_m
                for wheel in WHEEL_LOAD_SHARE
            )
        else:
            raise UserError(f"region {region.name!r} of kind {region.kind!r} does not deform")
        cache[key] = float(value)
        return cache[key]

    return deformation


DEFORMATION_SOURCES = {"closed-form": closed_form_deformation, "fem": fem_deformation}
