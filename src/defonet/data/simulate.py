"""Simulated datasets: scene sampling → FEM → voxel grids + one synthetic depth view.

Each sample pairs a *partial* input grid, made from one synthetic Kinect view of the UNDEFORMED
body (the same render → noise → back-project path a real depth image takes), with the full
deformed body voxelised three ways (fraction, binary, TSDF) and the FEM's continuous truth.

Determinism: every random choice (scene parameters, split, noise seed) is drawn up front in the
main process from one generator seeded by `seed`, so the parallel workers only compute. With
`record_timings: false` the same config and seed give byte-identical folders; with timings on,
only the `fem_seconds`/`sample_seconds` values in the manifest differ between runs.
"""

from __future__ import annotations

import logging
import math
import platform
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from defonet.data.dataset import SPLITS, ConditionField, Sample, check_dataset_out, write_dataset
from defonet.errors import ConfigError, DataError
from defonet.geometry.grid import GridSpec
from defonet.physics.beam import max_deflection_m as beam_max_deflection_m
from defonet.physics.fem import Solution, single_blas_thread, solve, solve_wheel_path
from defonet.physics.loads import (
    GRAVITY_M_S2,
    TURTLEBOT2_MASS_KG,
    robot_weight_n,
)
from defonet.physics.materials import Material, get_material
from defonet.physics.scenes import BridgeScene, WheelOnFoamScene

log = logging.getLogger(__name__)

#: Strain beyond which linear elasticity stops describing foam well (docs/physics.md).
LINEAR_STRAIN_LIMIT = 0.2


@dataclass
class SampleSpec:
    """Everything one worker needs to produce one sample (all drawn up front)."""

    name: str
    split: str
    scene: BridgeScene | WheelOnFoamScene
    payload_kg: float | None
    noise_seed: int
    robot_case: bool = False
    extra_meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ViewConfig:
    """Synthetic depth camera, placed relative to the centre of the body's top face."""

    offset_m: tuple[float, float, float]
    target_offset_m: tuple[float, float, float]
    width_px: int
    height_px: int
    noise: dict | None  # KinectNoise keyword arguments, or None for a noiseless view


# --- configuration ------------------------------------------------------------------------

def _plain(cfg) -> dict:
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(cfg, DictConfig):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    return dict(cfg)


def _get(cfg: dict, key: str, where: str = "dataset"):
    if key not in cfg:
        raise ConfigError(f"{where}.{key} is missing")
    return cfg[key]


def _range(cfg: dict, key: str, where: str) -> tuple[float, float]:
    value = _get(cfg, key, where)
    if not isinstance(value, (list, tuple)) or len(value) != 2 or float(value[0]) > float(value[1]):
        raise ConfigError(f"{where}.{key} must be [low, high] with low <= high, got {value!r}")
    return float(value[0]), float(value[1])


def grid_from_config(cfg: dict) -> GridSpec:
    grid = _get(cfg, "grid")
    try:
        return GridSpec(int(grid["resolution"]), tuple(grid["origin_m"]), float(grid["pitch_m"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"dataset.grid is malformed: {exc!r}") from None


def view_from_config(cfg: dict) -> ViewConfig:
    cam = _get(cfg, "camera")
    noise = _get(cfg, "noise")
    try:
        params = {k: v for k, v in noise.items() if k != "enabled"}
        return ViewConfig(tuple(float(v) for v in cam["offset_m"]),
                          tuple(float(v) for v in cam["target_offset_m"]),
                          int(cam["width_px"]), int(cam["height_px"]),
                          params if bool(noise["enabled"]) else None)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"dataset.camera is malformed: {exc!r}") from None


def is_planks(cfg: dict) -> bool:
    """A planks dataset: every sample's plank drawn from a range of moduli and thicknesses,
    conditioned on them in physical units instead of on a material name."""
    return _get(cfg, "scene") == "bridge" and "youngs_modulus_pa" in (_get(cfg, "body") or {})


def condition_fields(cfg: dict) -> list[ConditionField]:
    if is_planks(cfg):
        # The modulus spans two decades (2-210 GPa) and a plank's sag goes as 1/E: on a log
        # scale each decade gets the same share of the encoding.
        return [ConditionField("youngs_modulus_pa", "continuous", "Pa", scale="log"),
                ConditionField("thickness_m", "continuous", "m"),
                ConditionField("force_n", "continuous", "N"),
                ConditionField("load_position_m", "continuous", "m")]
    fields = [
        ConditionField("material", "categorical", categories=tuple(_get(cfg, "materials"))),
        ConditionField("force_n", "continuous", "N"),
    ]
    if _get(cfg, "scene") == "foam":
        # The grid is centred on the wheel's contact, so where on the board it stands is no
        # condition (a near board edge is in the input); the board's thickness is, as a
        # terrain map gives it and a top view cannot see it.
        fields += [ConditionField("wheel", "categorical", categories=tuple(_get(cfg, "wheels"))),
                   ConditionField("thickness_m", "continuous", "m")]
    else:
        fields.append(ConditionField("load_position_m", "continuous", "m"))
    return fields


# --- sampling (main process, deterministic) -------------------------------------------------

def plan_samples(cfg: dict, seed: int, rejected: dict | None = None) -> list[SampleSpec]:
    """Draw every sample's scene, split and noise seed from `seed` (no simulation yet)."""
    return [spec for path in plan_paths(cfg, seed, rejected) for spec in path]


def plan_paths(cfg: dict, seed: int, rejected: dict | None = None) -> list[list[SampleSpec]]:
    """Every sample, grouped into the load paths one FEM run produces (bridges: one sample
    per run; foam: a wheel pressed in through rising forces on one board). A planks dataset
    counts the draws its validity limits rejected into `rejected` (reason → count)."""
    scene_kind = _get(cfg, "scene")
    if scene_kind not in ("bridge", "foam"):
        raise ConfigError(f"dataset.scene must be 'bridge' or 'foam', got {scene_kind!r}")
    for name in _get(cfg, "materials"):
        get_material(name)
    n_samples = _int(cfg, "n_samples")
    if n_samples < 1:
        raise ConfigError(f"dataset.n_samples must be >= 1, got {n_samples}")
    rng = np.random.default_rng(seed)
    if scene_kind == "foam":
        from defonet.data.foam_paths import plan_foam_paths

        paths = plan_foam_paths(cfg, n_samples, rng)
        _check_categories(cfg, [spec for path in paths for spec in path])
        return paths
    return [[spec] for spec in _plan_bridges(cfg, n_samples, rng, rejected)]


def _int(cfg: dict, key: str, where: str = "dataset") -> int:
    value = _get(cfg, key, where)
    try:
        return int(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key} must be an integer, got {value!r}") from None


def case_stream(rng: np.random.Generator) -> np.random.Generator:
    """The paper cases' own random stream, spawned from the dataset's without advancing it:
    every jitter and the depth noise of every draw after the first come from it (the first
    draw's noise from the dataset's stream, where a case's noise always came from). More or
    fewer draws then never redraw the random samples, and a dataset without draws or jitter is
    the one it always was."""
    return rng.spawn(1)[0]


def noise_stream(case: dict, rng: np.random.Generator,
                 case_rng: np.random.Generator) -> np.random.Generator:
    """Where a sample's depth-noise seed comes from (see `case_stream`)."""
    return case_rng if case.get("robot_case") and case.get("case_draw", 0) > 0 else rng


def _plan_bridges(cfg: dict, n_samples: int, rng: np.random.Generator,
                  rejected: dict | None = None) -> list[SampleSpec]:
    case_rng = case_stream(rng)
    cases = _fixed_cases(cfg, case_rng)
    if len(cases) > n_samples:
        raise ConfigError(f"dataset.n_samples={n_samples} is fewer than the {len(cases)} fixed cases")
    if is_planks(cfg):
        randoms = _valid_planks(cfg, n_samples - len(cases), rng,
                                {} if rejected is None else rejected)
    else:
        randoms = [_random_case(cfg, rng) for _ in range(n_samples - len(cases))]
    splits = _assign_splits(cfg, randoms, rng)
    labelled = [(case, case["split"]) for case in cases] + list(zip(randoms, splits))
    prefix = _get(cfg, "name")
    specs = [_bridge_spec(cfg, f"{prefix}-{i:05d}", split, case,
                          int(noise_stream(case, rng, case_rng).integers(0, 2**31 - 1)))
             for i, (case, split) in enumerate(labelled)]
    _check_categories(cfg, specs)
    return specs


def _check_categories(cfg: dict, specs: list[SampleSpec]) -> None:
    """Every sample's categorical condition must be one of the dataset's declared categories."""
    for spec in specs:
        if spec.scene.material.name == "plank" and "held_out" in spec.extra_meta:
            continue  # a drawn plank has no category: its condition is its modulus
        if spec.scene.material.name not in cfg["materials"]:
            raise ConfigError(f"dataset.cases: material {spec.scene.material.name!r} is not in "
                              f"dataset.materials {list(cfg['materials'])}")
        if spec.scene.kind == "foam" and spec.scene.wheel not in cfg["wheels"]:
            raise ConfigError(f"dataset.cases: wheel {spec.scene.wheel!r} is not in "
                              f"dataset.wheels {list(cfg['wheels'])}")


def case_draws(block: dict, jitter_key: str) -> tuple[int, float]:
    """(draws per paper case, half-width m of the jitter of where its load stands), read from
    a dataset's `cases` block. Each draw is its own FEM sample with its own depth noise, so a
    table cell is an RMSE over draws, not one roll of the noise."""
    try:
        draws = int(block.get("draws", 1))
        jitter_m = float(block.get(jitter_key, 0.0))
    except (TypeError, ValueError):
        raise ConfigError(f"dataset.cases.draws must be an integer and dataset.cases."
                          f"{jitter_key} a number, got {block.get('draws')!r} and "
                          f"{block.get(jitter_key)!r}") from None
    if draws < 1 or not jitter_m >= 0:
        raise ConfigError(f"dataset.cases: need draws >= 1 and {jitter_key} >= 0, got "
                          f"{draws} and {jitter_m}")
    return draws, jitter_m


def _fixed_cases(cfg: dict, rng: np.random.Generator) -> list[dict]:
    """The paper's robot cases (e.g. Table I), always present, in their configured split:
    `cases.draws` of each, the load's position jittered by up to `cases.position_jitter_m`
    (a robot never stops exactly on its mark). A draw records its case's nominal position."""
    block = cfg.get("cases") or {}
    if not block:
        return []
    split = block.get("split", "test")
    if split not in SPLITS:
        raise ConfigError(f"dataset.cases.split must be one of {SPLITS}, got {split!r}")
    draws, jitter_m = case_draws(block, "position_jitter_m")
    cases = []
    lengths = block.get("length_m") or [None]
    for material in block.get("materials", cfg["materials"]):
        for length in lengths:
            for payload in block.get("payload_kg", [0.0]):
                for position in block.get("load_position_m", ["midspan"]):
                    for draw in range(draws):
                        cases.append({"material": material, "length_m": length,
                                      "payload_kg": float(payload),
                                      "position": _jittered(position, jitter_m, rng),
                                      "case_position": position, "case_draw": draw,
                                      "wheel": None, "robot_case": True, "split": split})
    return cases


def _jittered(position, jitter_m: float, rng: np.random.Generator):
    """A load position moved by up to ±jitter_m (`midspan` moves off the centre by as much);
    no jitter draws nothing."""
    if jitter_m == 0:
        return position
    return {"nominal": position, "offset_m": float(rng.uniform(-jitter_m, jitter_m))}


def _random_case(cfg: dict, rng: np.random.Generator) -> dict:
    body = _get(cfg, "body")
    load = _get(cfg, "load")
    # A drawn plank has no material name (its condition is its modulus and thickness).
    material = "plank" if is_planks(cfg) else str(rng.choice(list(cfg["materials"])))
    lengths = body.get("length_m")
    length = float(rng.choice(lengths)) if isinstance(lengths, (list, tuple)) else lengths
    plank = {}
    anchor = _anchor(cfg, rng) if is_planks(cfg) else None
    if anchor is not None:
        material = anchor
        plank["youngs_modulus_pa"] = get_material(anchor).youngs_modulus_pa
        plank["thickness_m"] = _thickness(_get(cfg, "cases"), anchor, "dataset.cases")
        plank["anchor"] = True
    elif is_planks(cfg):
        # log-uniform modulus: as many soft boards per decade as stiff plates
        low, high = _range(body, "youngs_modulus_pa", "dataset.body")
        if not low > 0:
            raise ConfigError(f"dataset.body.youngs_modulus_pa must be positive, got {low!r}")
        plank["youngs_modulus_pa"] = float(np.exp(rng.uniform(np.log(low), np.log(high))))
        low, high = _range(body, "thickness_m", "dataset.body")
        if not low > 0:
            raise ConfigError(f"dataset.body.thickness_m must be positive, got {low!r}")
        plank["thickness_m"] = float(rng.uniform(low, high))
    low, high = _range(load, "force_n", "dataset.load")
    force = float(rng.uniform(low, high))
    position_cfg = _get(load, "load_position_m", "dataset.load")
    if position_cfg == "midspan":
        position = "midspan"
    else:
        lo, hi = _range(load, "load_position_m", "dataset.load")
        position = float(rng.uniform(lo, hi))
    return {"material": material, "length_m": length, "force_n": force, "position": position,
            "wheel": None, "robot_case": False, **plank}


def _anchor(cfg: dict, rng: np.random.Generator) -> str | None:
    """The named plank (one of dataset.materials at its dataset.cases thickness) this draw
    takes, for a share `dataset.anchor_share` of the draws; None for a drawn plank. A share
    of 0 draws nothing, so the random stream stays that of a dataset without anchors."""
    share = float(cfg.get("anchor_share") or 0.0)
    if not 0 <= share < 1:
        raise ConfigError(f"dataset.anchor_share must be in [0, 1), got {share!r}")
    if share == 0 or rng.random() >= share:
        return None
    return str(rng.choice(list(_get(cfg, "materials"))))


#: The planks' validity limits (dataset.validity), in the order a draw is checked.
VALIDITY_REASONS = ("sag_above_max", "strain_above_max", "sag_below_min")


def _valid_planks(cfg: dict, count: int, rng: np.random.Generator,
                  rejected: dict) -> list[dict]:
    """`count` random planks inside the validity limits. A draw outside them is counted in
    `rejected` by reason and replaced by the next draw of the same generator, so the dataset
    stays a function of the seed."""
    limits = _get(cfg, "validity")
    try:
        max_sag_m = float(limits["max_deflection_m"])
        max_strain = float(limits["max_bending_strain"])
        min_sag_m = float(limits["min_deflection_voxels"]) * float(cfg["grid"]["pitch_m"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"dataset.validity is malformed: {exc!r}") from None
    if not 0 <= min_sag_m < max_sag_m or not max_strain > 0:
        raise ConfigError(f"dataset.validity: need 0 <= min_deflection_voxels x pitch < "
                          f"max_deflection_m and a positive max_bending_strain, got {limits!r}")
    for reason in VALIDITY_REASONS:
        rejected.setdefault(reason, 0)
    accepted: list[dict] = []
    # A limit that rejects nearly every draw is a config error, not an endless loop.
    attempts = 50 * count + 100
    while len(accepted) < count:
        if attempts == 0:
            raise ConfigError(f"dataset.validity rejects nearly every plank drawn "
                              f"({sum(rejected.values())} rejected for {len(accepted)} kept): "
                              f"widen the limits or narrow dataset.body's ranges")
        attempts -= 1
        case = _random_case(cfg, rng)
        reason = _validity_failure(cfg, case, max_sag_m, max_strain, min_sag_m)
        if reason is None:
            accepted.append(case)
        else:
            rejected[reason] += 1
    return accepted


def plank_sag_and_strain(cfg: dict, case: dict) -> tuple[float, float]:
    """(small-strain max sag m, peak bending strain) of a drawn plank by Euler-Bernoulli:
    the sag under the load patch; the strain at the point-load moment F a b / L, which
    bounds the patch's."""
    body = cfg["body"]
    length, width = float(body["length_m"]), float(body["width_m"])
    thickness, modulus = case["thickness_m"], case["youngs_modulus_pa"]
    position = length / 2 if case["position"] == "midspan" else float(case["position"])
    second_moment = width * thickness**3 / 12.0
    patch = float(_get(cfg["load"], "patch_m", "dataset.load")[0])
    sag_m, _ = beam_max_deflection_m(length, case["force_n"], position, modulus, second_moment,
                                     patch_length_m=patch, n_samples=401)
    moment = case["force_n"] * position * (length - position) / length
    return sag_m, moment * (thickness / 2) / (modulus * second_moment)


def _validity_failure(cfg, case, max_sag_m, max_strain, min_sag_m) -> str | None:
    sag_m, strain = plank_sag_and_strain(cfg, case)
    if sag_m > max_sag_m:
        return "sag_above_max"
    if strain > max_strain:
        return "strain_above_max"
    if sag_m < min_sag_m:
        return "sag_below_min"
    return None


def held_out_bands(cfg: dict, case: dict) -> list[str]:
    """The condition fields whose held-out band (dataset.held_out) holds this case's value."""
    bands = cfg.get("held_out") or {}
    hits = []
    for name in bands:
        low, high = _range(bands, name, "dataset.held_out")
        value = case.get(name)
        if value is not None and low <= float(value) <= high:
            hits.append(name)
    return hits


def _assign_splits(cfg: dict, cases: list[dict], rng: np.random.Generator) -> list[str]:
    val_fraction = float(_get(cfg, "val_fraction"))
    test_fraction = float(_get(cfg, "test_fraction"))
    if not (0 <= val_fraction < 1 and 0 <= test_fraction < 1 and val_fraction + test_fraction < 1):
        raise ConfigError(
            f"dataset.val_fraction={val_fraction} and test_fraction={test_fraction} must be in "
            "[0, 1) and sum below 1"
        )
    held_out = [float(v) for v in cfg.get("test_length_m") or []]
    splits = [""] * len(cases)
    free = []
    for i, case in enumerate(cases):
        if held_out and any(abs(case["length_m"] - h) < 1e-9 for h in held_out):
            splits[i] = "test"
        elif held_out_bands(cfg, case):
            splits[i] = "test"
        else:
            free.append(i)
    order = rng.permutation(len(free))
    n_val = int(round(val_fraction * len(free)))
    # With held-out lengths the test split is those lengths only (generalisation, paper §IV-C);
    # with held-out bands (planks) the bands and the named planks, so validation, and the
    # margin calibrated on it, comes from the training bands.
    n_test = 0 if held_out or cfg.get("held_out") else int(round(test_fraction * len(free)))
    for rank, j in enumerate(order):
        splits[free[j]] = "val" if rank < n_val else ("test" if rank < n_val + n_test else "train")
    return splits


def _bridge_spec(cfg: dict, name: str, split: str, case: dict, noise_seed: int) -> SampleSpec:
    body = cfg["body"]
    load = _get(cfg, "load")
    material = case["material"]
    payload = case.get("payload_kg")
    # Optional mesh settings (BridgeScene: elements_along/across/through).
    mesh = dict(cfg.get("fem") or {})
    length = float(case["length_m"] if case["length_m"] is not None else _first(body["length_m"]))
    extra_meta = {}
    if case.get("anchor"):
        # A named plank under a random load: the table's material at its cases thickness.
        thickness = float(case["thickness_m"])
        extra_meta.update(anchor=True, held_out=held_out_bands(cfg, case))
    elif "youngs_modulus_pa" in case:
        # A drawn plank: a material of its own, Poisson's ratio from dataset.body.
        thickness = float(case["thickness_m"])
        material = Material("plank", float(case["youngs_modulus_pa"]),
                            float(_get(body, "poisson_ratio", "dataset.body")),
                            float(_get(body, "density_kg_m3", "dataset.body")),
                            "drawn by the planks dataset (conf/dataset/planks.yaml)")
        extra_meta["held_out"] = held_out_bands(cfg, case)
    elif is_planks(cfg):
        # A named plank (the paper's): the table's material at its configured thickness.
        thickness = _thickness(_get(cfg, "cases"), material, "dataset.cases")
        extra_meta["held_out"] = held_out_bands(
            cfg, {"youngs_modulus_pa": get_material(material).youngs_modulus_pa,
                  "thickness_m": thickness})
    else:
        thickness = _thickness(body, material)
    force = robot_weight_n(payload) if case.get("force_n") is None else case["force_n"]
    position = _position_m(case["position"], length)
    if "case_draw" in case:
        extra_meta.update(case_draw=int(case["case_draw"]),
                          case_position_m=_position_m(case["case_position"], length))
    scene = BridgeScene(length, float(body["width_m"]), thickness, material, force, position,
                        load_patch_m=tuple(_get(load, "patch_m", "dataset.load")), **mesh)
    if payload is None:
        # Random samples: the payload a Turtlebot 2 would need for this force (robot-equivalent).
        payload = force / GRAVITY_M_S2 - TURTLEBOT2_MASS_KG
    return SampleSpec(name, split, scene, float(payload), noise_seed, bool(case["robot_case"]),
                      extra_meta)


def _position_m(position, length_m: float) -> float:
    """A case's load position in metres: a number, `midspan`, or a jittered one of these."""
    if isinstance(position, dict):
        return _position_m(position["nominal"], length_m) + position["offset_m"]
    return length_m / 2 if position == "midspan" else float(position)


def _first(value):
    return value[0] if isinstance(value, (list, tuple)) else value


def _thickness(body: dict, material: str, where: str = "dataset.body") -> float:
    thickness = _get(body, "thickness_m", where)
    if isinstance(thickness, dict):
        if material not in thickness:
            raise ConfigError(f"{where}.thickness_m has no entry for material {material!r}")
        return float(thickness[material])
    return float(thickness)


def check_fits_grid(specs: list[SampleSpec], grid: GridSpec, margin_voxels: float = 1.0) -> None:
    """Refuse a dataset whose bodies (plus room below for the sag) leave the grid. A foam
    board is larger than its contact-centred grid: there the contact point, the TSDF band
    above the top and room for the sink (3 cm, or the board's thickness) must fit."""
    room = np.array([0.0, 0.0, margin_voxels * grid.pitch_m])
    for spec in specs:
        if spec.scene.kind == "foam":
            depth = min(spec.scene.thickness_m, FOAM_SINK_ROOM_M)
            lower, upper = np.array([0.0, 0.0, -depth]), np.array([0.0, 0.0, 0.0]) + room
        else:
            lower, upper = spec.scene.bounds_m()
            lower = lower - room
        if not grid.contains(lower, upper):
            raise ConfigError(
                f"dataset.grid: the {spec.scene.kind} of sample {spec.name} needs "
                f"{np.round(lower, 4).tolist()}..{np.round(upper, 4).tolist()} m, outside the grid "
                f"{np.round(grid.origin_m, 4).tolist()}..{np.round(grid.upper_m, 4).tolist()} m"
            )


#: How deep below the top a foam grid must reach (the deepest sinks are ~2.5 cm).
FOAM_SINK_ROOM_M = 0.03


# --- one load path (worker) -----------------------------------------------------------------

def simulate_path(specs: list[SampleSpec], grid: GridSpec, view: ViewConfig,
                  truncation_voxels: float, record_timings: bool = True) -> list[Sample]:
    """FEM-solve one load path (foam) or one scene (bridge) into training `Sample`s."""
    # One BLAS thread in every process (main or joblib worker), so results do not depend on
    # how many threads a BLAS call happened to split over: part of the byte-identity promise.
    with single_blas_thread():
        began = time.perf_counter()
        if specs[0].scene.kind == "foam":
            solutions = solve_wheel_path(specs[0].scene, [s.scene.force_n for s in specs])
        else:
            solutions = [solve(spec.scene) for spec in specs]
        share = (time.perf_counter() - began) / len(specs)
        return [_sample(spec, solution, grid, view, truncation_voxels, record_timings, share)
                for spec, solution in zip(specs, solutions)]


def simulate_sample(spec: SampleSpec, grid: GridSpec, view: ViewConfig, truncation_voxels: float,
                    record_timings: bool = True) -> Sample:
    """FEM-solve one scene and turn it into a training `Sample`."""
    return simulate_path([spec], grid, view, truncation_voxels, record_timings)[0]


def _sample(spec: SampleSpec, solution: Solution, grid: GridSpec, view: ViewConfig,
            truncation_voxels: float, record_timings: bool, solve_seconds: float) -> Sample:
    from defonet.geometry.voxelize import voxelize_mesh

    start = time.perf_counter()
    _check_deformed_inside(spec, solution, grid)
    target = voxelize_mesh(solution.deformed_mesh, grid, truncation_voxels)
    lower, upper = spec.scene.bounds_m()
    undeformed = undeformed_grids(tuple(lower), tuple(upper), grid, truncation_voxels)
    partial = synthetic_view_occupancy(spec.scene, grid, view, spec.noise_seed)
    meta = sample_meta(spec, solution, grid)
    meta["fem_seconds"] = round(solution.seconds, 4) if record_timings else None
    meta["sample_seconds"] = (round(solve_seconds + time.perf_counter() - start, 4)
                              if record_timings else None)
    scene = spec.scene
    condition: dict[str, float | str] = {"material": scene.material.name,
                                         "force_n": float(scene.force_n)}
    if "held_out" in spec.extra_meta:  # a planks sample: the plank in physical units
        condition = {"youngs_modulus_pa": float(scene.material.youngs_modulus_pa),
                     "thickness_m": float(scene.thickness_m), "force_n": float(scene.force_n)}
    if scene.kind == "foam":
        condition.update(wheel=scene.wheel, thickness_m=float(scene.thickness_m))
    else:
        condition["load_position_m"] = float(scene.load_position_m)
    return Sample(
        name=spec.name, split=spec.split, input_occupancy=partial,
        target_fraction=target.fraction, target_binary=target.binary,
        undeformed_fraction=undeformed.fraction, undeformed_binary=undeformed.binary,
        condition=condition, target_tsdf=target.tsdf, undeformed_tsdf=undeformed.tsdf, meta=meta,
    )


@lru_cache(maxsize=16)
def undeformed_grids(lower_m: tuple, upper_m: tuple, grid: GridSpec, truncation_voxels: float):
    """Voxel grids of an unloaded box body; memoised, as a dataset has few distinct bodies."""
    from defonet.geometry.voxelize import voxelize_mesh
    from defonet.physics.scenes import box_mesh

    return voxelize_mesh(box_mesh(lower_m, upper_m), grid, truncation_voxels)


def camera_for_scene(scene, view: ViewConfig):
    """The synthetic camera, placed relative to what the scene is viewed at (a bridge's top
    centre, a foam wheel's contact point)."""
    from defonet.geometry.camera import PinholeCamera

    target = scene.view_target_m()
    return PinholeCamera.kinect(target + np.asarray(view.offset_m),
                                target + np.asarray(view.target_offset_m),
                                width_px=view.width_px, height_px=view.height_px)


def synthetic_view_occupancy(scene, grid: GridSpec, view: ViewConfig, noise_seed: int) -> np.ndarray:
    from defonet.geometry.depth import KinectNoise, partial_view_occupancy

    noise = KinectNoise(seed=noise_seed, **view.noise) if view.noise is not None else None
    return partial_view_occupancy(scene.undeformed_mesh(), camera_for_scene(scene, view), grid,
                                  noise=noise)


def _check_deformed_inside(spec: SampleSpec, solution: Solution, grid: GridSpec) -> None:
    if spec.scene.kind == "foam":
        if -solution.max_deflection_m < grid.origin_m[2] + grid.pitch_m:
            raise DataError(f"sample {spec.name}: the wheel sinks {solution.max_deflection_m:.4f} m,"
                            " below the grid; enlarge dataset.grid or lower the payload")
        return
    lower, upper = solution.deformed_mesh.bounds
    if not grid.contains(lower, upper):
        raise DataError(
            f"sample {spec.name}: the deformed {spec.scene.kind} (down to z = {lower[2]:.4f} m) "
            "leaves the grid; enlarge dataset.grid or lower dataset.load.force_n"
        )


def sample_meta(spec: SampleSpec, solution: Solution, grid: GridSpec) -> dict:
    scene = spec.scene
    material = scene.material
    meta = {
        "scene": scene.kind,
        "material": material.name,
        "force_n": float(scene.force_n),
        "payload_kg": round(float(spec.payload_kg), 6),
        "robot_case": spec.robot_case,
        "load_position_m": float(scene.load_position_m),
        "thickness_m": float(scene.thickness_m),
        "youngs_modulus_pa": float(material.youngs_modulus_pa),
        "poisson_ratio": float(material.poisson_ratio),
        "max_deflection_m": float(solution.max_deflection_m),
        "max_deflection_x_m": float(solution.max_deflection_x_m),
        "max_deflection_y_m": float(solution.max_deflection_y_m),
        "max_deflection_voxels": float(solution.max_deflection_m / grid.pitch_m),
        "n_unknowns": int(solution.n_unknowns),
        "max_strain": round(float(solution.max_strain), 6),
        "noise_seed": int(spec.noise_seed),
        "profile_x_m": [round(float(v), 6) for v in solution.profile_x_m],
        "profile_m": [round(float(v), 8) for v in solution.profile_m],
    }
    if scene.kind == "bridge":
        beam_m, beam_x_m = beam_max_deflection_m(
            scene.length_m, scene.force_n, scene.load_position_m, material.youngs_modulus_pa,
            scene.second_moment_m4, patch_length_m=scene.load_patch_m[0])
        meta.update(length_m=float(scene.length_m), width_m=float(scene.width_m),
                    load_patch_m=list(scene.load_patch_m),
                    second_moment_m4=float(scene.second_moment_m4),
                    beam_max_deflection_m=beam_m, beam_max_deflection_x_m=beam_x_m)
    else:
        contact = solution.contact or {}
        meta.update(
            wheel=scene.wheel, physics_model=scene.physics_model,
            board_length_m=float(scene.board_length_m), board_width_m=float(scene.board_width_m),
            edge_distance_m=round(scene.edge_distance_m, 6),
            contact_area_m2=round(float(contact.get("contact_area_m2", math.nan)), 9),
            contact_length_m=round(float(contact.get("contact_length_m", math.nan)), 6),
            contact_width_m=round(float(contact.get("contact_width_m", math.nan)), 6),
            newton_iterations=int(contact.get("newton_iterations", 0)),
            min_volume_ratio=round(float(contact.get("min_volume_ratio", math.nan)), 6),
            floor_reaction_n=round(float(contact.get("floor_reaction_n", math.nan)), 6))
    meta.update(spec.extra_meta)
    return meta


# --- the dataset ----------------------------------------------------------------------------

def simulate_dataset(dataset_cfg, out_dir, seed: int, n_jobs: int = 1, overwrite: bool = False,
                     progress: bool = True) -> Path:
    """Simulate the dataset described by `dataset_cfg` into `out_dir` (atomically)."""
    cfg = _plain(dataset_cfg)
    # Refused before the simulation, not after it (an existing folder, or one not ours).
    out_dir = check_dataset_out(out_dir, overwrite)
    if int(n_jobs) == 0:
        raise ConfigError("n_jobs must be non-zero (-1 = all cores)")
    grid = grid_from_config(cfg)
    view = view_from_config(cfg)
    truncation = float(_get(cfg, "truncation_voxels"))
    if not truncation > 0:
        raise ConfigError(f"dataset.truncation_voxels must be positive, got {truncation!r}")
    record_timings = bool(_get(cfg, "record_timings"))
    samples_per_shard = int(_get(cfg, "samples_per_shard"))
    rejected: dict[str, int] = {}
    paths = plan_paths(cfg, int(seed), rejected)
    check_fits_grid([spec for path in paths for spec in path], grid)
    fields = condition_fields(cfg)
    provenance = _provenance(cfg, seed, record_timings)
    if is_planks(cfg):
        # How many draws the validity limits replaced, by reason (docs/physics.md).
        provenance["rejected"] = dict(rejected)
        log.info("planks rejected and redrawn: " + ", ".join(
            f"{reason} {count}" for reason, count in rejected.items()))
    summary = _SummaryCollector(grid)
    start = time.perf_counter()
    samples = _run_parallel(paths, grid, view, truncation, record_timings, int(n_jobs), progress)
    path = write_dataset(out_dir, summary.watch(samples), grid, fields,
                         provenance=provenance,
                         samples_per_shard=samples_per_shard,
                         overwrite=overwrite)
    report = summary.report(time.perf_counter() - start, n_jobs)
    for line in report.splitlines():
        log.info(line)
    return path


def _run_parallel(paths, grid, view, truncation, record_timings, n_jobs, progress):
    """Samples in plan order; load paths in parallel over processes when n_jobs != 1."""
    if n_jobs == 1:
        results = (simulate_path(p, grid, view, truncation, record_timings) for p in paths)
    else:
        from joblib import Parallel, delayed
        from joblib.parallel import get_active_backend

        # Stream results as they come where the backend can (loky, dask); Ray's cannot.
        streams = getattr(get_active_backend()[0], "supports_return_generator", False)
        results = Parallel(n_jobs=n_jobs, return_as="generator" if streams else "list")(
            delayed(simulate_path)(p, grid, view, truncation, record_timings) for p in paths)
    if not progress:
        for batch in results:
            yield from batch
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("simulating"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TimeRemainingColumn())
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task("simulate", total=sum(len(p) for p in paths))
        for batch in results:
            bar.advance(task, len(batch))
            yield from batch


class _SummaryCollector:
    """Counts and deflection statistics gathered while samples stream to disk."""

    def __init__(self, grid: GridSpec):
        self.grid = grid
        self.metas: list[dict] = []
        self.splits: list[str] = []

    def watch(self, samples):
        for sample in samples:
            self.metas.append(sample.meta)
            self.splits.append(sample.split)
            yield sample

    def report(self, seconds: float, n_jobs: int) -> str:
        return summarise(self.metas, self.splits, self.grid, seconds, n_jobs)


def summarise(metas: list[dict], splits: list[str], grid: GridSpec, seconds: float | None = None,
              n_jobs: int = 1) -> str:
    """A short text summary: counts per split, deflection distribution, seconds per sample."""
    counts = {s: splits.count(s) for s in SPLITS if s in splits}
    deflection_m = np.array([m["max_deflection_m"] for m in metas])
    voxels = deflection_m / grid.pitch_m
    hist, edges = np.histogram(voxels, bins=np.arange(0, max(6, int(np.ceil(voxels.max())) + 1)))
    lines = [
        f"samples: {len(metas)} ({', '.join(f'{k} {v}' for k, v in counts.items())})",
        f"max deflection: {deflection_m.min():.4f}..{deflection_m.max():.4f} m = "
        f"{voxels.min():.2f}..{voxels.max():.2f} voxels (pitch {grid.pitch_m} m)",
        "voxels histogram: " + ", ".join(
            f"[{int(edges[i])},{int(edges[i + 1])}): {int(h)}" for i, h in enumerate(hist)),
    ]
    strains = np.array([m.get("max_strain", 0.0) for m in metas])
    beyond = int(np.sum(strains > LINEAR_STRAIN_LIMIT))
    finite_strain = all(m.get("physics_model") == "hyperelastic" for m in metas)
    lines.append(f"max strain: {strains.max():.3f}; {beyond} of {len(metas)} samples beyond "
                 f"{LINEAR_STRAIN_LIMIT:.0%} " + (
                     "(finite-strain hyperfoam: the law holds there)" if finite_strain else
                     "(linear elasticity is an approximation there)"))
    if metas and "newton_iterations" in metas[0]:
        iterations = [m["newton_iterations"] for m in metas]
        area_cm2 = [1e4 * m["contact_area_m2"] for m in metas]
        lines.append(f"wheel contact: area {min(area_cm2):.2f}..{max(area_cm2):.2f} cm², "
                     f"Newton iterations per sample {np.mean(iterations):.1f} "
                     f"(max {max(iterations)})")
    fem = [m["fem_seconds"] for m in metas if m.get("fem_seconds") is not None]
    per_sample = [m["sample_seconds"] for m in metas if m.get("sample_seconds") is not None]
    if fem:
        lines.append(f"seconds per sample (one worker): FEM {np.mean(fem):.3f}, end to end "
                     f"{np.mean(per_sample):.3f}; unknowns {int(np.mean([m['n_unknowns'] for m in metas]))}")
    if seconds is not None:
        lines.append(f"wall time {seconds:.1f} s with n_jobs={n_jobs} "
                     f"({seconds / max(1, len(metas)):.3f} s per sample)")
    return "\n".join(lines)


def _provenance(cfg: dict, seed: int, record_timings: bool) -> dict:
    import scipy
    import skfem
    import trimesh

    import defonet

    return {
        "generator": "defonet.data.simulate",
        "dataset_config": cfg,
        "seed": int(seed),
        "record_timings": record_timings,
        "versions": {"defonet": defonet.__version__, "numpy": np.__version__,
                     "scipy": scipy.__version__, "scikit-fem": skfem.__version__,
                     "trimesh": trimesh.__version__, "python": platform.python_version()},
    }


def simulate_from_config(cfg) -> Path:
    """Entry point behind `src/simulate.py`: the composed `conf/simulate.yaml`."""
    plain = _plain(cfg)
    dataset_cfg = dict(_get(plain, "dataset", "simulate"))
    if _get(plain, "n_samples", "simulate") is not None:
        dataset_cfg["n_samples"] = int(plain["n_samples"])
    out = _get(plain, "out", "simulate")
    if not out:
        raise ConfigError("out is empty: name the dataset folder to write (out=data/datasets/x)")
    from defonet.data.cluster import fem_backend

    n_jobs = int(_get(plain, "n_jobs", "simulate"))
    with fem_backend(_get(plain, "joblib_backend", "simulate"),
                     _get(plain, "cluster_address", "simulate"), n_jobs,
                     float(_get(plain, "cluster_connect_timeout_s", "simulate"))):
        return simulate_dataset(dataset_cfg, out, int(_get(plain, "seed", "simulate")),
                                n_jobs=n_jobs,
                                overwrite=bool(_get(plain, "overwrite", "simulate")),
                                progress=bool(_get(plain, "progress", "simulate")))


