"""Shared helpers for the predictor and CLI tests (no tests here).

- `tiny_checkpoint`: a real `generator.pt` (random weights, 16³) written by models.checkpoint.
- `FemOracle`: duck-types `LoadedGenerator` but answers with the FEM truth's TSDF for each
  condition, so predictor tests can check the depth path, the readout and the verdict against
  the physics, independent of how well some network was trained.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from defonet.data.conditions import build_encoder
from defonet.data.dataset import ConditionField
from defonet.geometry.camera import PinholeCamera
from defonet.geometry.depth import render_depth, save_depth_png
from defonet.geometry.grid import GridSpec
from defonet.physics.loads import robot_weight_n
from defonet.physics.scenes import BridgeScene
from factories import tiny_model_cfg

LENGTH_M, WIDTH_M, THICKNESS_M = 0.6, 0.4, 0.005
MATERIALS = ("aluminium", "plywood")
RESOLUTION = 16
FIELDS = [
    ConditionField("material", "categorical", "", MATERIALS),
    ConditionField("force_n", "continuous", "N"),
    ConditionField("load_position_m", "continuous", "m"),
]
#: Training range of the tiny models: the robot unloaded .. 5 kg, loads 0.1 .. 0.5 m.
TRAIN_MATRIX = np.array([[0, robot_weight_n(0.0), 0.1], [1, robot_weight_n(5.0), 0.5]])


def bridge(material: str = "plywood", force_n: float | None = None,
           load_position_m: float = 0.3) -> BridgeScene:
    force = robot_weight_n(0.0) if force_n is None else force_n
    return BridgeScene(LENGTH_M, WIDTH_M, THICKNESS_M, material, force, load_position_m)


def bridge_grid() -> GridSpec:
    lower, upper = bridge().bounds_m()
    return GridSpec.enclosing(np.asarray(lower) - [0, 0, 0.05], upper, RESOLUTION)




def camera() -> PinholeCamera:
    return PinholeCamera.kinect(position_m=(0.3, -0.8, 0.8), target_m=(0.3, 0.0, 0.0),
                                width_px=160, height_px=120)


def roi() -> tuple[tuple, tuple]:
    return (-0.02, -0.25, -0.03), (0.62, 0.25, 0.01)


def roi_flat() -> list[float]:
    return [*roi()[0], *roi()[1]]


def encoder():
    return build_encoder("continuous", FIELDS, TRAIN_MATRIX)


def write_view(folder: Path, name: str = "view") -> tuple[Path, Path]:
    """A depth PNG (mm) of the undeformed bridge and its camera YAML."""
    cam = camera()
    depth = render_depth(bridge().undeformed_mesh(), cam)
    png = save_depth_png(folder / f"{name}.png", depth)
    cam_yaml = folder / f"{name}_camera.yaml"
    cam_yaml.write_text(yaml.safe_dump(cam.to_dict()))
    return png, cam_yaml


def tiny_checkpoint(path: Path, grid: GridSpec | None = None, channels=(4, 8)) -> Path:
    import torch

    from defonet.models.checkpoint import save_generator
    from defonet.models.generator import build_generator

    grid = grid or bridge_grid()
    enc = encoder()
    model_cfg = tiny_model_cfg(grid.resolution, channels)
    torch.manual_seed(0)
    generator = build_generator(model_cfg, enc.dim)
    return save_generator(path, generator, model_cfg=model_cfg, encoder=enc, grid=grid,
                          output_kind="tsdf", condition_fields=FIELDS, extra={})


@lru_cache(maxsize=32)
def fem_truth(material: str, force_n: float, load_position_m: float):
    """(FEM max deflection m, deformed TSDF on the test grid) for one condition."""
    from defonet.geometry.voxelize import voxelize_mesh
    from defonet.physics.fem import solve

    solution = solve(bridge(material, force_n, load_position_m))
    tsdf = voxelize_mesh(solution.deformed_mesh, bridge_grid()).tsdf
    return float(solution.max_deflection_m), tsdf


class FemOracle:
    """A LoadedGenerator stand-in whose 'prediction' is the FEM truth (TSDF, voxel units)."""

    output_kind = "tsdf"
    readout_kind = "tsdf"
    model_name = "fem-oracle"
    n_parameters = 0

    def __init__(self):
        self.grid = bridge_grid()
        self.condition_fields = list(FIELDS)
        self.encoder = encoder()
        self.calls = 0

    def predict(self, input_occupancy, raw_conditions):
        assert input_occupancy.shape[1:] == self.grid.shape
        out = []
        for material_index, force_n, position_m in np.asarray(raw_conditions, dtype=float):
            self.calls += 1
            out.append(fem_truth(MATERIALS[int(material_index)], float(force_n),
                                 float(position_m))[1])
        return np.stack(out).astype(np.float32)

    def occupancy(self, output):
        return np.asarray(output) < 0.5


def run_cli(argv, capsys):
    """`defonet` in-process: (exit code, stdout, stderr)."""
    from defonet.cli import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err
