"""The foam dataset's plan: load paths of one wheel on one board, drawn up front.

A hyperelastic contact solve raises the wheel's force step by step, and every converged step
is a sample (`physics.fem.solve_wheel_path`), so the dataset is planned as paths: a board
(material, thickness), a wheel and where it stands (near a board end for some paths, so the
edge lies inside the contact-centred grid and the input is not the same flat slab every time),
and the robot payloads whose wheel forces the path visits, in ascending order. Splits are
drawn per path, so a test path is a board and wheel no training sample has seen. The paper's
cases (wheel × payload on the soft board's centre, conf/dataset/foam.yaml `cases`) are their
own test paths.
"""

from __future__ import annotations

import math

import numpy as np

from defonet.errors import ConfigError
from defonet.physics.loads import wheel_force_n
from defonet.physics.scenes import WheelOnFoamScene


def _section(cfg: dict, key: str) -> dict:
    value = cfg.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"dataset.{key} must be a mapping, got {value!r}")
    return value


def _number(block: dict, key: str, where: str) -> float:
    if key not in block:
        raise ConfigError(f"{where}.{key} is missing")
    try:
        return float(block[key])
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key} must be a number, got {block[key]!r}") from None


def _interval(block: dict, key: str, where: str) -> tuple[float, float]:
    value = block.get(key)
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key} must be [low, high], got {value!r}") from None
    if not low <= high:
        raise ConfigError(f"{where}.{key} must be [low, high] with low <= high, got {value!r}")
    return low, high


def plan_foam_paths(cfg: dict, n_samples: int, rng: np.random.Generator) -> list[list]:
    from defonet.data.simulate import SampleSpec

    board = _section(cfg, "board")
    load = _section(cfg, "load")
    length_m = _number(board, "length_m", "dataset.board")
    width_m = _number(board, "width_m", "dataset.board")
    thickness_range = _interval(board, "thickness_m", "dataset.board")
    payload_range = _interval(load, "payload_kg", "dataset.load")
    if payload_range[0] < 0:
        raise ConfigError(f"dataset.load.payload_kg must be >= 0, got {list(payload_range)}")
    per_path = int(_number(load, "forces_per_path", "dataset.load"))
    if per_path < 1:
        raise ConfigError(f"dataset.load.forces_per_path must be >= 1, got {per_path}")
    near_fraction = _number(load, "near_edge_fraction", "dataset.load")
    edge_range = _interval(load, "edge_distance_m", "dataset.load")
    physics_model = str(cfg["physics"]["model"])
    mesh = dict(cfg["fem"])
    window_m = float(mesh["window_m"])

    def scene(material, wheel, thickness_m, contact_x_m, force_n):
        return WheelOnFoamScene(length_m, width_m, thickness_m, material, wheel, force_n,
                                contact_x_m, physics_model=physics_model,
                                **mesh)

    from defonet.data.simulate import case_draws, case_stream, noise_stream

    case_rng = case_stream(rng)
    paths: list[dict] = []
    cases = cfg.get("cases") or {}
    if cases:
        split = cases.get("split", "test")
        # Each draw is its own path: the wheel a little off the board's centre (a robot never
        # stops exactly on its mark) and its own depth noise.
        draws, jitter_m = case_draws(cases, "contact_jitter_m")
        for material in cases.get("materials", cfg["materials"]):
            for wheel in cases.get("wheels", cfg["wheels"]):
                payloads = sorted(float(p) for p in cases.get("payload_kg", [0.0]))
                for draw in range(draws):
                    offset_m = float(case_rng.uniform(-jitter_m, jitter_m)) if jitter_m else 0.0
                    paths.append({"material": material, "wheel": wheel,
                                  "thickness_m": _number(cases, "thickness_m", "dataset.cases"),
                                  "contact_x_m": length_m / 2 + offset_m, "payloads": payloads,
                                  "split": split, "robot_case": True, "case_draw": draw})
    n_cases = sum(len(p["payloads"]) for p in paths)
    if n_cases > n_samples:
        raise ConfigError(f"dataset.n_samples={n_samples} is fewer than the {n_cases} fixed cases")
    remaining = n_samples - n_cases
    n_random = math.ceil(remaining / per_path)
    combos = _balanced_combos(cfg, n_random, rng)
    thicknesses = _stratified(thickness_range, n_random, rng)
    randoms = []
    for index in range(n_random):
        count = min(per_path, remaining - index * per_path)
        near_edge = bool(rng.random() < near_fraction)
        if near_edge:
            distance = float(rng.uniform(*edge_range))
            contact = distance if rng.random() < 0.5 else length_m - distance
        else:
            # Far enough from both ends that the simulated window holds no edge.
            contact = float(rng.uniform(min(window_m, length_m / 2),
                                        max(length_m - window_m, length_m / 2)))
        randoms.append({
            "material": combos[index][0], "wheel": combos[index][1],
            "thickness_m": thicknesses[index], "contact_x_m": contact,
            "payloads": sorted(float(p) for p in rng.uniform(*payload_range, size=count)),
            "robot_case": False, "near_edge": near_edge})
    for path, split in zip(randoms, _path_splits(cfg, combos, rng)):
        path["split"] = split
    prefix = cfg.get("name", "foam")
    planned, number = [], 0
    for path in paths + randoms:
        specs = []
        for payload in path["payloads"]:
            force = wheel_force_n(path["wheel"], payload)
            specs.append(SampleSpec(
                f"{prefix}-{number:05d}", path["split"],
                scene(path["material"], path["wheel"], path["thickness_m"], path["contact_x_m"],
                      force),
                payload, int(noise_stream(path, rng, case_rng).integers(0, 2**31 - 1)),
                path["robot_case"],
                {"case_draw": path["case_draw"]} if "case_draw" in path else {}))
            number += 1
        planned.append(specs)
    return planned


def _balanced_combos(cfg: dict, n_paths: int, rng: np.random.Generator) -> list[tuple[str, str]]:
    """Every (material, wheel) pair as often as the others (±1), in random order: drawn
    independently, a 20-path dataset once held 7 soft-foam paths to 15 firm ones, and the soft
    board is the one whose sinks decide the route."""
    pairs = [(str(m), str(w)) for m in cfg["materials"] for w in cfg["wheels"]]
    cycle = [pairs[i % len(pairs)] for i in range(n_paths)]
    return [cycle[i] for i in rng.permutation(n_paths)]


def _stratified(interval: tuple[float, float], n: int, rng: np.random.Generator) -> list[float]:
    """n values, one uniform draw in each of n equal slices of the interval, in random order
    (a one-dimensional Latin hypercube: no thickness range is left without a path)."""
    low, high = interval
    slices = (rng.permutation(n) + rng.random(n)) / max(n, 1)
    return [float(low + (high - low) * u) for u in slices]


def _path_splits(cfg: dict, combos: list[tuple[str, str]], rng: np.random.Generator) -> list[str]:
    """val, test or train per path. The val and test paths are taken round-robin over the
    (material, wheel) pairs, so a small held-out split is not all one board and wheel."""
    n_paths = len(combos)
    val_fraction = float(cfg.get("val_fraction", 0.15))
    test_fraction = float(cfg.get("test_fraction", 0.15))
    if not (0 <= val_fraction < 1 and 0 <= test_fraction < 1 and val_fraction + test_fraction < 1):
        raise ConfigError(f"dataset.val_fraction={val_fraction} and test_fraction="
                          f"{test_fraction} must be in [0, 1) and sum below 1")
    n_val = int(round(val_fraction * n_paths))
    n_test = int(round(test_fraction * n_paths))
    if n_paths >= 3:  # at least one path in each split once there are enough paths
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    shuffled = rng.permutation(n_paths)
    seen: dict[tuple[str, str], int] = {}
    turn = {}
    for index in shuffled:
        turn[int(index)] = seen[combos[index]] = seen.get(combos[index], -1) + 1
    order = sorted(shuffled.tolist(), key=lambda i: turn[i])
    splits = [""] * n_paths
    for rank, index in enumerate(order):
        splits[index] = "val" if rank < n_val else ("test" if rank < n_val + n_test else "train")
    return splits
