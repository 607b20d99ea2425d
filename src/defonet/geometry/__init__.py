"""defonet.geometry: voxel grids, voxelisation, depth cameras and grid readouts."""

from defonet.geometry.camera import PinholeCamera
from defonet.geometry.depth import (
    KinectNoise,
    backproject,
    depth_to_occupancy,
    load_depth_image,
    partial_view_occupancy,
    points_to_occupancy,
    render_depth,
    save_depth_png,
)
from defonet.geometry.grid import GridSpec
from defonet.geometry.readout import (
    Deflection,
    max_deflection,
    max_deflection_voxels_torch,
    surface_heights_m,
)
from defonet.geometry.voxelize import VoxelGrids, voxelize_mesh

__all__ = [
    "Deflection",
    "GridSpec",
    "KinectNoise",
    "PinholeCamera",
    "VoxelGrids",
    "backproject",
    "depth_to_occupancy",
    "load_depth_image",
    "max_deflection",
    "max_deflection_voxels_torch",
    "partial_view_occupancy",
    "points_to_occupancy",
    "render_depth",
    "save_depth_png",
    "surface_heights_m",
    "voxelize_mesh",
]
