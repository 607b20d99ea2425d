"""defonet.geometry: voxel grids, voxelisation, depth cameras and grid readouts."""

from defonet.geometry.grid import GridSpec

__all__ = ["GridSpec"]
