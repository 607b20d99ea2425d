"""The robot-facing predictor: depth image + material + load → deformed shape and verdict.

A robot stack needs nothing from training to use it:

```python
from defonet.predictor import Predictor
predictor = Predictor.from_checkpoint("models/bridge/generator.pt")
result = predictor.predict("depth.png", "camera.yaml", material="plywood", payload_kg=5,
                           load_position_m=0.3, roi=((0, -0.2, -0.1), (0.6, 0.2, 0.05)))
result.verdict.status, result.verdict.interval_m, result.max_deflection_m, result.timings_ms
```

A checkpoint calibrated on its validation split (models.calibration, docs/calibration.md)
gives every deflection a split-conformal interval and a three-way verdict: safe, unsafe or
uncertain (the interval straddles the clearance). An uncalibrated checkpoint gives the point
verdict and says that it has no interval.

The depth image goes through exactly the dataset's code path (`geometry.depth.load_depth_image`
then `depth_to_occupancy`: back-project → points inside the region of interest → occupancy on
the checkpoint's grid), so a
real Kinect frame and a synthetic training view are treated alike. The camera pose must be given
in the frame the model was trained in (left support at x = 0, top of the body at z = 0).

Max deflection is measured against the *observed* surface: per (x, y) column the highest
back-projected point is the undeformed top, the network's output gives the deformed top
(geometry.readout), and their largest difference is the sag. So the reference is the sensor
itself, not a second network pass.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defonet import outputs
from defonet import precision as precision_choice
from defonet.errors import UserError
from defonet.geometry.grid import GridSpec
from defonet.outputs import finite_or_none
from defonet.planning.safety import (
    TURTLEBOT2_CLEARANCE_M,
    Estimate,
    Verdict,
    assess,
    check_clearance_m,
)

Box = tuple[Sequence[float], Sequence[float]]
NO_CALIBRATION_NOTE = "; no calibrated interval (the checkpoint holds no calibration)"


@dataclass
class PredictionResult:
    """One prediction. Grids are `[ix, iy, iz]` arrays on `grid`."""

    grid: GridSpec
    input_occupancy: np.ndarray  # bool R³, what the depth view saw
    output: np.ndarray  # float32 R³: TSDF (voxel units) or occupancy probability
    output_kind: str  # "tsdf" | "occupancy"
    occupancy: np.ndarray  # bool R³, the predicted deformed body
    max_deflection_m: float
    max_deflection_voxels: float
    x_m: float
    y_m: float
    verdict: Verdict
    condition: dict
    n_points: int
    timings_ms: dict = field(default_factory=dict)
    #: (R, R) observed top height (m) and predicted deformed top height (m), NaN where unknown
    observed_top_m: np.ndarray | None = None
    predicted_top_m: np.ndarray | None = None

    def to_dict(self) -> dict:
        """JSON-able summary (no grids)."""
        return {
            "max_deflection_m": finite_or_none(self.max_deflection_m),
            "max_deflection_voxels": finite_or_none(self.max_deflection_voxels),
            "x_m": finite_or_none(self.x_m),
            "y_m": finite_or_none(self.y_m),
            "verdict": self.verdict.to_dict(),
            "condition": self.condition,
            "output_kind": self.output_kind,
            "grid": self.grid.to_dict(),
            "n_points": self.n_points,
            "input_voxels": int(self.input_occupancy.sum()),
            "predicted_voxels": int(self.occupancy.sum()),
            "timings_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
        }

    def summary(self) -> str:
        """A one-screen, human-readable summary."""
        cond = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in self.condition.items())
        lines = [
            f"condition      {cond}",
            f"depth points   {self.n_points} in ROI -> {int(self.input_occupancy.sum())} voxels "
            f"({self.grid.resolution}³, {self.grid.pitch_m * 100:.2f} cm)",
            f"prediction     {int(self.occupancy.sum())} occupied voxels ({self.output_kind})",
        ]
        if math.isfinite(self.max_deflection_m):
            lines.append(f"max deflection {self.max_deflection_m * 1000:.1f} mm "
                         f"({self.max_deflection_voxels:.2f} voxels) at x={self.x_m:.3f} m, "
                         f"y={self.y_m:.3f} m")
            interval = self.verdict.interval_m
            if interval is not None:
                high = (f"{interval[1] * 1000:.1f} mm" if math.isfinite(interval[1])
                        else "unbounded (too few calibration samples)")
                lines.append(f"interval       {interval[0] * 1000:.1f} mm to {high} "
                             f"({100 * self.verdict.confidence:.0f}%, split conformal)")
        else:
            lines.append("max deflection unknown (no column seen and predicted)")
        lines.append(f"verdict        {self.verdict.label}: {self.verdict.reason}")
        lines.append("timings        " + ", ".join(f"{k} {v:.1f} ms"
                                                   for k, v in self.timings_ms.items()))
        return "\n".join(lines)

    def surface_mesh(self):
        """The predicted surface as a trimesh (marching cubes on the occupancy, world metres)."""
        values = self.output if self.output_kind == "occupancy" else self.occupancy
        return surface_mesh(values, self.grid)


def surface_mesh(values: np.ndarray, grid: GridSpec, level: float = 0.5):
    """Marching cubes on an occupancy grid (bool, or probability at `level`), world metres.

    A TSDF model's surface is meshed from its occupancy too: a board thinner than a voxel may
    hold no voxel centre, so its TSDF need not cross zero, while its occupancy is never empty.
    """
    import trimesh
    from skimage.measure import marching_cubes

    volume = np.asarray(values, dtype=np.float32)
    if not volume.max() > level:
        raise UserError("the predicted grid holds no surface to export (nothing occupied)")
    # Pad with empty space so bodies touching the grid's faces still give closed surfaces.
    padded = np.pad(volume, 1, constant_values=0.0)
    verts, faces, _, _ = marching_cubes(padded, level=level)
    # padded index p ↔ voxel index p - 1, whose centre sits at origin + (i + 0.5) pitch
    verts_m = np.asarray(grid.origin_m) + (verts - 1 + 0.5) * grid.pitch_m
    # skimage winds faces towards increasing values (inwards here); flip for outward normals
    return trimesh.Trimesh(vertices=verts_m, faces=faces[:, ::-1], process=True)


def write_atomic(path: str | Path, data: bytes) -> Path:
    """Write bytes to a temporary sibling, then rename: readers never see half a file."""
    return outputs.write_bytes_atomic(path, data)


MESH_SUFFIXES = (".ply", ".glb", ".obj", ".stl")


def mesh_bytes(mesh, path: str | Path) -> bytes:
    suffix = Path(path).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise UserError(f"mesh {path}: unsupported format {suffix!r} (use {', '.join(MESH_SUFFIXES)})")
    data = mesh.export(file_type=suffix[1:])
    return data.encode() if isinstance(data, str) else bytes(data)


def json_bytes(data: Mapping) -> bytes:
    return (json.dumps(data, indent=1, allow_nan=False) + "\n").encode()


def observed_top_heights_m(points_m: np.ndarray, grid: GridSpec) -> np.ndarray:
    """(R, R) highest observed z per (x, y) column of the grid; NaN where no point fell."""
    r = grid.resolution
    heights = np.full(r * r, -np.inf)
    if len(points_m):
        # axis by axis and a flat column index: 1-D loops and ufunc.at's fast path
        i = np.floor((points_m[:, 0] - grid.origin_m[0]) / grid.pitch_m)
        j = np.floor((points_m[:, 1] - grid.origin_m[1]) / grid.pitch_m)
        ok = (i >= 0) & (i < r) & (j >= 0) & (j < r)
        np.maximum.at(heights, (i[ok] * r + j[ok]).astype(np.intp), points_m[ok, 2])
    heights[~np.isfinite(heights)] = np.nan
    return heights.reshape(r, r)


def check_roi(roi: Box | Sequence[float] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """ROI as (lower(3,), upper(3,)); accepts a flat [x0 y0 z0 x1 y1 z1] too."""
    if roi is None:
        return None
    flat = np.asarray(roi, dtype=float).reshape(-1)
    if flat.size != 6 or not np.all(np.isfinite(flat)):
        raise UserError(f"roi must be 6 numbers x0 y0 z0 x1 y1 z1 (metres), got {roi!r}")
    lower, upper = flat[:3], flat[3:]
    if not np.all(upper > lower):
        raise UserError(f"roi {flat.tolist()} is empty: need x1 > x0, y1 > y0, z1 > z0")
    return lower, upper


def deflection_readout(observed_top_m: np.ndarray, predicted_top_m: np.ndarray,
                       grid: GridSpec) -> tuple[float, float, float]:
    """(max sag m, x_m, y_m) over columns where both surfaces are known; NaN if none.

    The same rule as `geometry.readout.max_deflection` (and so as training and evaluation):
    interior columns only, then a 3×3 median of the sag map, so one ragged predicted column
    or a column holding a side face is not read as the body's sag."""
    from defonet.geometry.readout import (
        DEFAULT_SMOOTHING_VOXELS,
        interior_columns,
        max_of_median_smoothed,
    )

    sag = observed_top_m - predicted_top_m
    sag = np.where(interior_columns(np.isfinite(sag)), sag, np.nan)
    peak = max_of_median_smoothed(sag, DEFAULT_SMOOTHING_VOXELS)
    if peak is None:
        return math.nan, math.nan, math.nan
    sag_m, i, j = peak
    return sag_m, float(grid.centres_m(0)[i]), float(grid.centres_m(1)[j])


PRECISIONS = precision_choice.PRECISIONS


def network_architecture(loaded) -> dict | None:
    """What fixes a network's cost (its model description, grid, condition width and head),
    the precision cache's key; None for a model without a torch generator."""
    if not hasattr(loaded, "generator"):
        return None
    return {"model_cfg": loaded.model_cfg, "resolution": loaded.grid.resolution,
            "condition_dim": loaded.encoder.dim, "output_kind": loaded.output_kind}


def _tracking_uri() -> str:
    import os

    from defonet.tracking import DEFAULT_TRACKING_URI

    return os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI


class Predictor:
    """A loaded generator plus the depth path and the safety check around it.

    `precision="bf16"` runs the network under CPU bfloat16 autocast in channels-last layout: on
    an AMX CPU it is several times faster (reports/benchmark.md) and moves the TSDF by < 0.01
    voxel; without native bf16 units it is emulated and far slower, and with AVX512-BF16 alone
    it can be slower than fp32. The default `auto` measures both on this machine once and keeps
    the faster (`defonet.precision`); `self.precision` is the choice, `self.precision_source`
    why (given, measured, cached, no native bf16).
    """

    def __init__(self, loaded, clearance_m: float = TURTLEBOT2_CLEARANCE_M,
                 robot_mass_kg: float | None = None, precision: str = "auto"):
        if precision not in PRECISIONS:  # before any other work
            raise UserError(f"precision must be one of {list(PRECISIONS)}, got {precision!r}")
        self.loaded = loaded
        self.clearance_m = check_clearance_m(clearance_m)
        self.robot_mass_kg = robot_mass_kg
        self._fast_generator = None
        choice = precision_choice.choose(precision, network_architecture(loaded),
                                         self._probe_runner())
        self.precision, self.precision_source = choice.precision, choice.source
        self.precision_probe = choice.probe
        if self.precision != "bf16":
            self._fast_generator = None  # the probe's bf16 copy, not needed

    def _probe_runner(self):
        """One network call at a given precision on a board-like input grid and a mid-range
        condition (the probe's workload: dense 3-D convs cost the same whatever the values)."""

        def run(precision: str):
            if not hasattr(self, "_probe_input"):
                grid = np.zeros((1, *self.grid.shape), dtype=bool)
                grid[0, :, :, : max(1, self.grid.resolution // 3)] = True
                raw = [0.0 if code.field.kind == "categorical" else (code.low + code.high) / 2
                       for code in self.loaded.encoder.codes]
                self._probe_input = (grid, np.asarray([raw], dtype=np.float64))
            return self._network_at(precision, *self._probe_input)

        return run

    @classmethod
    def from_checkpoint(cls, path: str | Path, expect_model: str | None = None,
                        expect_grid: GridSpec | None = None,
                        clearance_m: float = TURTLEBOT2_CLEARANCE_M,
                        precision: str = "auto") -> Predictor:
        from defonet.models.checkpoint import load_generator
        from defonet.tracking.models import checkpoint_from_uri, is_model_uri

        if is_model_uri(path):  # a registry version or run: fetched, loaded as a file, removed
            import tempfile

            with tempfile.TemporaryDirectory(prefix="defonet-model-") as folder:
                fetched = checkpoint_from_uri(str(path), _tracking_uri(), Path(folder))
                return cls(load_generator(fetched, expect_model=expect_model,
                                          expect_grid=expect_grid),
                           clearance_m=clearance_m, precision=precision)
        path = Path(path)
        if not path.is_file():
            raise UserError(f"checkpoint not found: {path}")
        return cls(load_generator(path, expect_model=expect_model, expect_grid=expect_grid),
                   clearance_m=clearance_m, precision=precision)

    def network(self, input_occupancy: np.ndarray, raw: np.ndarray) -> np.ndarray:
        """The primary output (B, R, R, R) float32 for input grids and raw condition rows."""
        return self._network_at(self.precision, input_occupancy, raw)

    def _network_at(self, precision: str, input_occupancy: np.ndarray,
                    raw: np.ndarray) -> np.ndarray:
        if precision == "fp32" or not hasattr(self.loaded, "generator"):
            return np.asarray(self.loaded.predict(input_occupancy, raw), dtype=np.float32)
        import copy

        import torch

        encoded = torch.from_numpy(self.loaded.encoder.encode(raw))
        grids = torch.from_numpy(np.asarray(input_occupancy, dtype=np.float32)).unsqueeze(1)
        # channels-last lets oneDNN's bf16 3-D convs skip layout reorders (benchmark: ~2x)
        grids = grids.contiguous(memory_format=torch.channels_last_3d)
        if self._fast_generator is None:
            # a copy: `.to(memory_format)` converts in place, and the fp32 path (and the probe's
            # fp32 timing) must keep the layout the checkpoint was loaded in
            self._fast_generator = copy.deepcopy(self.loaded.generator).eval().to(
                memory_format=torch.channels_last_3d)
        head = "tsdf" if self.loaded.output_kind == "tsdf" else "logits"
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            out = self._fast_generator(grids, encoded, (head,))[head].float()
        return out.numpy() if head == "tsdf" else torch.sigmoid(out).numpy()

    @property
    def grid(self) -> GridSpec:
        return self.loaded.grid

    @property
    def condition_fields(self):
        return list(self.loaded.condition_fields)

    # -- conditions -----------------------------------------------------------------------
    def force_n(self, force_n: float | None, payload_kg: float | None,
                wheel: str | None = None) -> float:
        """The load the network is conditioned on: given, or the robot's weight (per wheel)."""
        if (force_n is None) == (payload_kg is None):
            raise UserError("give exactly one of force_n and payload_kg")
        if force_n is not None:
            force_n = float(force_n)
            if not (math.isfinite(force_n) and force_n >= 0):
                raise UserError(f"force_n must be a non-negative number, got {force_n!r}")
            return force_n
        from defonet.physics.loads import TURTLEBOT2_MASS_KG, robot_weight_n, wheel_force_n

        mass = TURTLEBOT2_MASS_KG if self.robot_mass_kg is None else self.robot_mass_kg
        payload_kg = float(payload_kg)
        if not (math.isfinite(payload_kg) and payload_kg >= 0):
            raise UserError(f"payload_kg must be a non-negative number, got {payload_kg!r}")
        if wheel is not None:
            return float(wheel_force_n(wheel, payload_kg, mass))
        return float(robot_weight_n(payload_kg, mass))

    def condition(self, material: str | None, force_n: float, load_position_m: float | None = None,
                  wheel: str | None = None, **extra) -> dict:
        """The named condition for the checkpoint's fields (inputs it has no field for are
        ignored). Foam models trained on one wheel's load need `wheel` to convert a payload."""
        given = {"material": material, "force_n": force_n, "load_position_m": load_position_m,
                 "wheel": wheel, **extra}
        names = [f.name for f in self.condition_fields]
        if "youngs_modulus_pa" in names:
            # A planks checkpoint: the plank in physical units, given or looked up by material
            # name in the table (an explicit thickness overrides the material's typical one).
            from defonet.physics.materials import plank_condition

            given.update(plank_condition(material, extra.get("youngs_modulus_pa"),
                                         extra.get("thickness_m")))
        elif extra.get("youngs_modulus_pa") is not None:
            # never dropped silently: the robot would believe the model took the plank's
            # stiffness into account
            raise UserError(f"this checkpoint is not conditioned on a Young's modulus (its "
                            f"fields: {names}); give --material instead")
        condition = {}
        for spec in self.condition_fields:
            value = given.get(spec.name)
            if value is None:
                raise UserError(f"this checkpoint needs condition {spec.name!r} "
                                f"(its fields: {names})")
            if spec.kind == "categorical":
                value = str(value)
                if value not in spec.categories:
                    raise UserError(f"{spec.name}={value!r} is not one the model was trained on: "
                                    f"{list(spec.categories)}")
            else:
                value = float(value)
            condition[spec.name] = value
        return condition

    def raw_conditions(self, condition: Mapping) -> np.ndarray:
        """(1, F) raw row; categories by index. Checked against the training range now."""
        from defonet.data.conditions import raw_row

        raw = raw_row(self.condition_fields, condition)[None, :]
        encoder = getattr(self.loaded, "encoder", None)
        if encoder is not None:
            encoder.encode(raw)  # raises a one-line UserError for out-of-range values
        return raw

    # -- depth → occupancy ----------------------------------------------------------------
    def read_depth(self, depth, camera):
        """(depth_m (H, W) float32 with NaN holes, PinholeCamera) from arrays or files."""
        from defonet.geometry.camera import PinholeCamera
        from defonet.geometry.depth import load_depth_image

        if isinstance(camera, str | Path):
            camera = PinholeCamera.from_yaml(camera)
        if isinstance(depth, str | Path):
            depth = load_depth_image(depth, camera)
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != (camera.height_px, camera.width_px):
            raise UserError(f"depth image has shape {depth.shape}, the camera is "
                            f"{camera.width_px}x{camera.height_px} px")
        return depth, camera

    def depth_to_grid(self, depth_m: np.ndarray, camera, roi=None) -> tuple[np.ndarray, np.ndarray]:
        """(the network's input grid, the observed surface points): `depth_to_occupancy`'s own
        steps, with the back-projected points kept for the readout (inside the ROI and grid)."""
        from defonet.geometry.depth import grid_points_and_occupancy, points_in_box

        box = check_roi(roi)
        lower, upper = (None, None) if box is None else box
        points, occupancy = grid_points_and_occupancy(depth_m, camera, self.grid, lower, upper)
        lower, upper = (self.grid.origin_m, self.grid.upper_m) if box is None else box
        observed = points_in_box(points, np.maximum(lower, self.grid.origin_m),
                                 np.minimum(upper, self.grid.upper_m))
        return occupancy, observed

    # -- prediction -----------------------------------------------------------------------
    def predict(self, depth, camera, material: str | None, force_n: float | None = None,
                payload_kg: float | None = None, load_position_m: float | None = None,
                roi=None, wheel: str | None = None, clearance_m: float | None = None,
                **extra) -> PredictionResult:
        """Predict the deformed body seen in `depth` under the given load."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        force = self.force_n(force_n, payload_kg, wheel)
        condition = self.condition(material, force, load_position_m, wheel, **extra)
        raw = self.raw_conditions(condition)
        clearance = self.clearance_m if clearance_m is None else check_clearance_m(clearance_m)
        t1 = time.perf_counter()
        depth_m, camera = self.read_depth(depth, camera)
        occupancy_in, points = self.depth_to_grid(depth_m, camera, roi)
        t2 = time.perf_counter()
        output = self.network(occupancy_in[None], raw)[0]
        t3 = time.perf_counter()
        result = self._readout(output, occupancy_in, points, condition, clearance)
        t4 = time.perf_counter()
        timings.update(conditions=1e3 * (t1 - t0), depth_to_grid=1e3 * (t2 - t1),
                       network=1e3 * (t3 - t2), readout=1e3 * (t4 - t3), total=1e3 * (t4 - t0))
        result.timings_ms = timings
        return result

    def verdict(self, sag_m: float, clearance_m: float, condition: Mapping) -> Verdict:
        """The safety verdict, three-way with the checkpoint's calibrated margin."""
        calibration = getattr(self.loaded, "calibration", None)  # duck-typed models: none
        if calibration is None:
            verdict = assess(sag_m, clearance_m)
            return dataclasses.replace(verdict, reason=verdict.reason + NO_CALIBRATION_NOTE)
        return assess(sag_m, clearance_m, calibration.half_width_m(sag_m, condition),
                      calibration.confidence)

    def estimate(self, sag_m: float, condition: Mapping) -> Estimate:
        """A deflection with this checkpoint's margin, for the route planner."""
        calibration = getattr(self.loaded, "calibration", None)  # duck-typed models: none
        if calibration is None:
            return Estimate(sag_m)
        return Estimate(sag_m, calibration.half_width_m(sag_m, condition),
                        calibration.confidence)

    def _readout(self, output, occupancy_in, points, condition, clearance) -> PredictionResult:
        from defonet.geometry.readout import surface_heights_m

        grid = self.grid
        predicted_top = np.asarray(surface_heights_m(output, grid, self.loaded.readout_kind),
                                   dtype=float)
        observed_top = observed_top_heights_m(points, grid)
        sag_m, x_m, y_m = deflection_readout(observed_top, predicted_top, grid)
        return PredictionResult(
            grid=grid, input_occupancy=occupancy_in, output=output,
            output_kind=self.loaded.output_kind,
            occupancy=np.asarray(self.loaded.occupancy(output), dtype=bool),
            max_deflection_m=sag_m, max_deflection_voxels=sag_m / grid.pitch_m,
            x_m=x_m, y_m=y_m, verdict=self.verdict(sag_m, clearance, condition),
            condition=condition,
            n_points=int(len(points)), observed_top_m=observed_top, predicted_top_m=predicted_top,
        )


@dataclass
class PayloadAssessment:
    payload_kg: float
    load_position_m: float | None
    result: PredictionResult

    def to_dict(self) -> dict:
        return {"payload_kg": self.payload_kg, "load_position_m": self.load_position_m,
                **self.result.to_dict()}


def assess_payloads(predictor: Predictor, depth, camera, material: str | None,
                    payloads_kg: Sequence[float], load_positions_m: Sequence[float | None],
                    roi=None, wheel: str | None = None, **extra) -> list[PayloadAssessment]:
    """Safe/unsafe for every payload × load position (paper §IV-A). One depth read. `extra`
    conditions (a planks model's youngs_modulus_pa, thickness_m) go to `Predictor.condition`."""
    depth_m, camera = predictor.read_depth(depth, camera)
    occupancy_in, points = predictor.depth_to_grid(depth_m, camera, roi)
    out = []
    for payload in payloads_kg:
        for position in load_positions_m:
            force = predictor.force_n(None, payload, wheel)
            condition = predictor.condition(material, force, position, wheel, **extra)
            raw = predictor.raw_conditions(condition)
            output = predictor.network(occupancy_in[None], raw)[0]
            result = predictor._readout(output, occupancy_in, points, condition,
                                        predictor.clearance_m)
            out.append(PayloadAssessment(float(payload), position, result))
    return out


def model_deformation(predictors: Mapping[str, Predictor], map_dir: str | Path,
                      fallback=None):
    """A `planning.route.DeformationFn` that asks a trained model where it can.

    `predictors` maps a region kind ("bridge", "foam") to its Predictor. A deformable region
    whose map entry carries a `view: {depth, camera, roi, load_position_m}` (paths relative to
    the map file) is predicted from that depth view: a bridge with the robot at
    `load_position_m` (default mid-span, the worst place), a foam board under each wheel kind
    (the worst counts, as in the paper). Other regions go to `fallback` (e.g. closed forms).
    An unknown result (NaN) stays NaN, which the safety check treats as unsafe. A calibrated
    checkpoint's margin comes along (an `Estimate`), so the planner sees uncertain verdicts.
    """
    map_dir = Path(map_dir)
    cache: dict[tuple[str, float], Estimate] = {}

    def deformation(region, payload_kg: float) -> float | Estimate:
        view = region.params.get("view")
        predictor = predictors.get(region.kind)
        if view is None or predictor is None:
            if fallback is None:
                raise UserError(f"region {region.name!r}: no depth view or no {region.kind} "
                                f"model, and no fallback")
            return fallback(region, payload_kg)
        key = (region.name, float(payload_kg))
        if key in cache:
            return cache[key]
        if not isinstance(view, Mapping) or "depth" not in view or "camera" not in view:
            raise UserError(f"map: region {region.name!r} view needs depth and camera paths")
        position = view.get("load_position_m",
                            region.span_m / 2 if region.kind == "bridge" else None)
        # Foam: the sink around each wheel's contact, predicted separately (paper §IV-B);
        # the board's thickness comes from the map, and so does a plank's where the map
        # gives it (a planks model's condition; a bridge model has no thickness field).
        wheels = ("castor", "side") if region.kind == "foam" else (None,)
        extra = ({"thickness_m": region.thickness_m}
                 if region.kind == "foam" or region.thickness_m is not None else {})
        results = [
            predictor.predict(map_dir / view["depth"], map_dir / view["camera"],
                              material=region.material, payload_kg=payload_kg,
                              load_position_m=position, roi=view.get("roi"),
                              wheel=wheel, **extra)
            for wheel in wheels
        ]
        sags = [r.max_deflection_m for r in results]
        worst = results[int(np.argmax(sags))] if not any(math.isnan(s) for s in sags) else None
        cache[key] = (Estimate(math.nan) if worst is None
                      else predictor.estimate(worst.max_deflection_m, worst.condition))
        return cache[key]

    return deformation
