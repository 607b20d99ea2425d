"""Small files in the Defo-Net authors' 3D-PhysNet layout (ZLIB TFRecords of tf.train.Example),
written by the tests themselves: a bar that sags in its middle with the second sweep level."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from defonet.data.importers.tfrecord import encode_example, write_records


def box_indices(lower, upper) -> np.ndarray:
    axes = [np.arange(lo, hi) for lo, hi in zip(lower, upper)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def physnet_example(level_a: int, level_b: int, name: str, extra: dict | None = None) -> bytes:
    """An example in the authors' layout: the bar sags in its middle by `level_b // 3` voxels."""
    undeformed = box_indices((2, 4, 5), (10, 7, 8))
    sag = level_b // 3
    deformed = undeformed.copy()
    middle = (deformed[:, 0] >= 4) & (deformed[:, 0] < 8)
    deformed[middle, 2] -= sag
    label_origin = np.array([1, level_a, level_b, 1], dtype=np.float32)
    label = np.where([False, True, True, False], (label_origin - 1) / 19, 1).astype(np.float32)
    features = {
        "pcl1": undeformed.astype(np.uint8).tobytes(),
        "pcl2": deformed.astype(np.uint8).tobytes(),
        "shape1": np.array(undeformed.shape, dtype="<i4").tobytes(),
        "shape2": np.array(deformed.shape, dtype="<i4").tobytes(),
        "label": label.tobytes(),
        "labelOrigin": label_origin.tobytes(),
        "shapel": np.array([4], dtype="<i4").tobytes(),
        "label_name": name.encode(),
    }
    features.update(extra or {})
    return encode_example(features)


def write_physnet_dir(folder: Path) -> Path:
    """train.tfrecord (10 examples) and test.tfrecord (3) in `folder`; indices fit a 12³ grid."""
    folder.mkdir(parents=True, exist_ok=True)
    train = [physnet_example(a, b, f"3D_output{a}_{b}") for a in (1, 5, 9, 13, 17) for b in (2, 8)]
    test = [physnet_example(a, 5, f"3D_output{a}_5") for a in (3, 11, 19)]
    write_records(folder / "train.tfrecord", train)
    write_records(folder / "test.tfrecord", test)
    return folder
