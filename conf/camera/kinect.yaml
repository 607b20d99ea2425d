# A Kinect-v1-like depth camera (see defonet.geometry.camera.PinholeCamera.from_dict).
# Intrinsics of the 640x480 Kinect (fx = fy = 525 px) scaled 4x down to 160x120: the paper
# subsamples the depth image, and rendering stays at a few ms per view.
# Pose: either `world_from_camera` (4x4, camera frame x right, y down, z forward) or a look-at
# (`position_m`, `target_m`, `up`). World frame: x along the span, y across, z up.
width_px: 160
height_px: 120
fx: 131.25
fy: 131.25
cx: 79.5
cy: 59.5
# Side view of a plank lying along x (paper: camera placed transversally to the bridge),
# 1 m in front of it and 0.5 m above, looking at mid-span of a 0.6 m span.
position_m: [0.3, -1.0, 0.5]
target_m: [0.3, 0.0, 0.0]
up: [0.0, 0.0, 1.0]
