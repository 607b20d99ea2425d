"""Depth camera, rendering, noise, depth files, back-projection and the partial-view grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

import defonet.geometry.depth as depth_io
from defonet.errors import ConfigError, UserError
from defonet.geometry.camera import PinholeCamera
from defonet.geometry.grid import GridSpec
from defonet.geometry.voxelize import voxelize_mesh

ROOT = Path(__file__).resolve().parents[1]
LOWER = np.array([0.0, -0.15, -0.02])
UPPER = np.array([0.6, 0.15, 0.0])
GRID = GridSpec(32, (-0.05, -0.35, -0.35), 0.7 / 32)


def plank() -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=UPPER - LOWER)
    box.apply_translation((LOWER + UPPER) / 2)
    return box


def side_camera(width_px=160, height_px=120) -> PinholeCamera:
    return PinholeCamera.kinect(
        (0.3, -1.0, 0.5), (0.3, 0.0, 0.0), width_px=width_px, height_px=height_px
    )


def test_kinect_camera_looks_at_its_target_and_roundtrips():
    cam = side_camera()
    pixel = cam.project(cam.to_camera(np.array([[0.3, 0.0, 0.0]])))[0]
    assert np.allclose(pixel, [cam.cx, cam.cy])
    # image 'up' is world +z: a point above the target projects to a smaller v (rows go down)
    above = cam.project(cam.to_camera(np.array([[0.3, 0.0, 0.1]])))[0]
    assert above[1] < cam.cy and abs(above[0] - cam.cx) < 1e-9
    again = PinholeCamera.from_dict(cam.to_dict())
    assert again.to_dict() == cam.to_dict()
    assert cam.fx == pytest.approx(525.0 / 4)


def test_camera_yaml_example_and_bad_fields(tmp_path):
    cam = PinholeCamera.from_yaml(ROOT / "conf" / "camera" / "kinect.yaml")
    assert (cam.width_px, cam.height_px) == (160, 120)
    assert np.allclose(cam.position_m, [0.3, -1.0, 0.5])
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "width_px: 160\nheight_px: 120\nfx: -3\nposition_m: [0, 0, 1]\ntarget_m: [0, 0, 0]\n"
        "up: [0, 1, 0]\n"
    )
    with pytest.raises(ConfigError, match="fx"):
        PinholeCamera.from_yaml(bad)
    bad.write_text("focal: 3\n")
    with pytest.raises(ConfigError, match="focal"):
        PinholeCamera.from_yaml(bad)
    with pytest.raises(UserError, match="not found"):
        PinholeCamera.from_yaml(tmp_path / "missing.yaml")


def test_resized_camera_scales_pixel_coordinates():
    full, small = side_camera(640, 480), side_camera(640, 480).resized(160, 120)
    points = full.to_camera(np.array([[0.1, 0.0, 0.0], [0.5, 0.1, -0.02]]))
    assert np.allclose((full.project(points) + 0.5) / 4, small.project(points) + 0.5)


def test_top_down_depth_of_a_plane_is_the_camera_height():
    cam = PinholeCamera.kinect((0.3, 0.0, 0.8), (0.3, 0.0, 0.0), up=(1.0, 0.0, 0.0))
    depth = depth_io.render_depth(plank(), cam.resized(80, 60))
    assert np.isfinite(depth).mean() > 0.05
    assert np.allclose(depth[np.isfinite(depth)], 0.8, atol=1e-6)


def test_backprojected_points_lie_on_the_visible_faces():
    cam = side_camera()
    points = depth_io.backproject(depth_io.render_depth(plank(), cam), cam)
    assert len(points) > 500
    on_top = np.abs(points[:, 2] - UPPER[2]) < 1e-3
    on_front = np.abs(points[:, 1] - LOWER[1]) < 1e-3
    assert np.all(on_top | on_front)  # the camera sees the top and the near side only
    assert on_top.sum() > 100 and on_front.sum() > 10
    assert np.all(points >= LOWER - 1e-6) and np.all(points <= UPPER + 1e-6)


def test_partial_view_is_inside_the_full_binary_grid():
    mesh = trimesh.creation.box(extents=(0.6, 0.3, 0.1))
    mesh.apply_translation((0.3, 0.0, -0.05))
    occupancy = depth_io.partial_view_occupancy(mesh, side_camera(), GRID)
    full = voxelize_mesh(mesh, GRID).binary
    assert occupancy.sum() > 20
    assert (occupancy & full).sum() / occupancy.sum() > 0.99
    assert occupancy.sum() < full.sum()  # a partial view, not the whole body


def test_roi_segments_the_body_from_the_floor():
    floor = trimesh.creation.box(extents=(2.0, 2.0, 0.02))
    floor.apply_translation((0.3, 0.0, -0.3))
    scene = trimesh.util.concatenate([plank(), floor])
    cam = side_camera()
    depth = depth_io.render_depth(scene, cam)
    everything = depth_io.depth_to_occupancy(depth, cam, GRID)
    body = depth_io.depth_to_occupancy(depth, cam, GRID, LOWER - 0.01, UPPER + 0.01)
    floor_k = int(GRID.to_voxel([0, 0, -0.3])[2])
    assert everything[:, :, floor_k - 1 : floor_k + 1].any()
    assert not body[:, :, : floor_k + 2].any() and body.any()
    with pytest.raises(UserError, match="roi"):
        depth_io.points_to_occupancy(depth_io.backproject(depth, cam), GRID, [5, 5, 5], [6, 6, 6])
    with pytest.raises(UserError, match="roi"):
        depth_io.points_to_occupancy(depth_io.backproject(depth, cam), GRID, [0, 0, 0], None)


def _plank_on_floor() -> trimesh.Trimesh:
    # below the grid, so every floor point is culled; small enough that no camera below has a
    # floor vertex behind it (the renderer drops such triangles rather than clipping them)
    floor = trimesh.creation.box(extents=(1.2, 1.2, 0.02))
    floor.apply_translation((0.3, 0.4, -0.5))
    return trimesh.util.concatenate([plank(), floor])


@pytest.mark.parametrize("cam", [
    side_camera(),
    # looking straight down the z axis: rays with zero x or y components (parallel slabs)
    PinholeCamera.kinect((0.3, 0.0, 1.0), (0.3, 0.0, 0.0), up=(1.0, 0.0, 0.0),
                         width_px=81, height_px=61),
    # the camera inside the grid's box, so rays start in it (near depth 0)
    PinholeCamera.kinect((0.3, -0.3, 0.05), (0.3, 1.0, -0.5), width_px=120, height_px=90),
], ids=["side", "top-down", "inside-the-grid"])
def test_grid_points_are_exactly_the_backprojected_points_in_the_grid(cam):
    """The ray-box cull drops only points outside the grid; the kept ones are bit-identical."""
    depth = depth_io.render_depth(_plank_on_floor(), cam)
    offset = 1e-3 * GRID.pitch_m
    every = depth_io.backproject(depth, cam, offset)
    culled = depth_io.grid_points_m(depth, cam, GRID, offset)
    in_grid = depth_io.inside_box(every, np.asarray(GRID.origin_m), GRID.upper_m)
    assert in_grid.sum() > 50 and (~in_grid).sum() > 50  # the scene has both kinds
    kept = {row.tobytes() for row in culled}
    assert {row.tobytes() for row in every[in_grid]} <= kept  # none of the grid's lost
    assert kept <= {row.tobytes() for row in every}  # nothing invented, bit for bit
    margin = depth_io.GRID_CULL_MARGIN_VOXELS * GRID.pitch_m
    assert depth_io.inside_box(culled, np.asarray(GRID.origin_m) - 1.01 * margin,
                               GRID.upper_m + 1.01 * margin).all()
    for lower, upper in ((None, None), (LOWER - 0.01, UPPER + 0.01)):
        reference = depth_io.points_to_occupancy(every, GRID, lower, upper)
        assert np.array_equal(depth_io.depth_to_occupancy(depth, cam, GRID, lower, upper),
                              reference)


def test_an_empty_roi_or_grid_is_explained_with_every_point_of_the_frame():
    cam = side_camera()
    depth = depth_io.render_depth(_plank_on_floor(), cam)
    total = len(depth_io.backproject(depth, cam))
    # the floor lies in this roi but outside the grid
    with pytest.raises(UserError, match=f"inside the voxel grid \\({total} points"):
        depth_io.depth_to_occupancy(depth, cam, GRID, [-1, -1, -0.52], [1, 1, -0.48])
    with pytest.raises(UserError, match=f"inside the roi .*\\({total} points"):
        depth_io.depth_to_occupancy(depth, cam, GRID, [5, 5, 5], [6, 6, 6])


def test_kinect_noise_is_seeded_and_follows_the_quadratic_model():
    depth = np.full((200, 200), 2.0, dtype=np.float32)
    noisy = depth_io.KinectNoise(seed=3, dropout_probability=0.1).apply(depth)
    again = depth_io.KinectNoise(seed=3, dropout_probability=0.1).apply(depth)
    assert np.array_equal(noisy, again, equal_nan=True)
    assert np.isnan(noisy).mean() == pytest.approx(0.1, abs=0.01)
    assert np.nanstd(noisy) == pytest.approx(1.43e-3 * 4.0, rel=0.05)
    assert abs(np.nanmean(noisy) - 2.0) < 1e-4
    assert not np.array_equal(
        noisy, depth_io.KinectNoise(seed=4, dropout_probability=0.1).apply(depth), equal_nan=True
    )


def test_png_in_millimetres_roundtrips_and_gives_the_same_grid(tmp_path):
    mesh, cam = plank(), side_camera()
    depth = depth_io.render_depth(mesh, cam)
    path = depth_io.save_depth_png(tmp_path / "view.png", depth)
    loaded = depth_io.load_depth_image(path, camera=cam)
    assert loaded.dtype == np.float32
    assert np.array_equal(np.isnan(loaded), np.isnan(depth))
    assert np.nanmax(np.abs(loaded - depth)) <= 0.0005 + 1e-6
    # a grid whose voxel boundaries do not coincide with the plank's faces (1 mm quantisation
    # would move points across such a boundary)
    grid = GridSpec(32, (-0.05, -0.35, -0.34), 0.7 / 32)
    from_png = depth_io.depth_to_occupancy(loaded, cam, grid)
    synthetic = depth_io.partial_view_occupancy(mesh, cam, grid)
    assert (from_png != synthetic).sum() <= 0.01 * synthetic.sum()
    np.save(tmp_path / "view.npy", depth)
    assert np.array_equal(depth_io.load_depth_image(tmp_path / "view.npy"), depth, equal_nan=True)


def test_invalid_pixels_become_nan(tmp_path):
    millimetres = np.array([[0, 1000, 20000], [1500, 65535, 30]], dtype=np.uint16)
    Image.fromarray(millimetres).save(tmp_path / "d.png")
    depth = depth_io.load_depth_image(tmp_path / "d.png")
    assert np.allclose(depth[[0, 1], [1, 0]], [1.0, 1.5])
    assert np.isnan(depth[0, 0]) and np.isnan(depth[0, 2]) and np.isnan(depth[1, 1])
    assert np.isnan(depth[1, 2])  # 3 cm: closer than any depth camera measures


@pytest.mark.parametrize("case", ["8bit", "rgb", "int_npy", "3d_npy", "size", "all_invalid", "ext"])
def test_bad_depth_files_are_one_line_user_errors(tmp_path, case):
    cam = side_camera()
    if case == "8bit":
        path = tmp_path / "d.png"
        Image.fromarray(np.full((120, 160), 9, np.uint8)).save(path)
    elif case == "rgb":
        path = tmp_path / "d.png"
        Image.fromarray(np.full((120, 160, 3), 9, np.uint8)).save(path)
    elif case == "int_npy":
        path = tmp_path / "d.npy"
        np.save(path, np.full((120, 160), 1000, np.uint16))
    elif case == "3d_npy":
        path = tmp_path / "d.npy"
        np.save(path, np.ones((120, 160, 1), np.float32))
    elif case == "size":
        path = tmp_path / "d.npy"
        np.save(path, np.ones((100, 160), np.float32))
    elif case == "all_invalid":
        path = tmp_path / "d.png"
        Image.fromarray(np.zeros((120, 160), np.uint16)).save(path)
    else:
        path = tmp_path / "d.jpg"
        path.write_bytes(b"x")
    with pytest.raises(UserError) as info:
        depth_io.load_depth_image(path, camera=cam)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize("view", ["side", "top"])
def test_framing_camera_sees_the_whole_body(view):
    lower, upper = np.array([0.0, -0.15, -0.006]), np.array([1.3, 0.15, 0.0])
    body = trimesh.creation.box(extents=upper - lower)
    body.apply_translation((lower + upper) / 2)
    cam = PinholeCamera.kinect_framing(lower, upper, view=view)
    corners = trimesh.bounds.corners(np.stack([lower, upper]))
    pixels = cam.project(cam.to_camera(corners))
    assert np.all((pixels >= 0) & (pixels <= [cam.width_px - 1, cam.height_px - 1]))
    points = depth_io.backproject(depth_io.render_depth(body, cam), cam)
    # the top face is seen from end to end
    top = points[np.abs(points[:, 2]) < 1e-4]
    assert top[:, 0].min() < 0.03 and top[:, 0].max() > 1.27
    with pytest.raises(ConfigError, match="view"):
        PinholeCamera.kinect_framing(lower, upper, view="oblique")


def test_camera_from_hydra_config_and_rejects_mirrored_pose():
    from omegaconf import OmegaConf

    cfg = OmegaConf.create(
        {
            "width_px": 80,
            "height_px": 60,
            "position_m": [0.3, -1.0, 0.5],
            "target_m": [0.3, 0.0, 0.0],
        }
    )
    cam = PinholeCamera.from_dict(cfg)
    assert cam.fx == pytest.approx(525.0 / 8) and cam.cx == pytest.approx(39.5)
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ConfigError, match="rigid"):
        PinholeCamera(80, 60, 60.0, 60.0, 39.5, 29.5, mirrored)
