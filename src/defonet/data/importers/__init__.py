"""Importers for deformation data made elsewhere, into defonet's dataset format.

- `tfrecord`: a dependency-free TFRecord / `tf.train.Example` reader and writer (CRC-checked).
- `physnet`: the Defo-Net authors' released COMSOL sweep (3D-PhysNet TFRecords).
- `comsol`: COMSOL regular-grid text exports of a parametric sweep.

`import_dataset(cfg)` runs the importer a config names (`conf/import_dataset.yaml`,
`source=tfrecord|comsol`); `src/import_dataset.py` is its command line.
"""

from __future__ import annotations

import time
from pathlib import Path

from defonet.errors import ConfigError

SOURCES = ("tfrecord", "comsol")


def _get(cfg, key: str, default=None):
    value = cfg.get(key, default) if hasattr(cfg, "get") else getattr(cfg, key, default)
    return default if value is None else value


def _required_path(cfg, key: str, label: str) -> Path:
    value = cfg.get(key) if hasattr(cfg, "get") else None
    if value in (None, "", "???"):
        raise ConfigError(f"{label} is required (e.g. {label}=path/to/file)")
    return Path(str(value))


def _columns(value):
    if value is None:
        return None
    if isinstance(value, (int, str)):
        value = [value]
    try:
        return tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(
            f"source.condition_columns must be null or a list of column numbers, got {value!r}"
        ) from None


def _physnet_options(source):
    from defonet.data.importers.physnet import PhysNetOptions

    return PhysNetOptions(
        resolution=int(_get(source, "resolution", 64)),
        pitch_m=float(_get(source, "pitch_m", 1.0 / 64)),
        origin_m=tuple(float(v) for v in _get(source, "origin_m", (0.0, 0.0, 0.0))),
        truncation_voxels=float(_get(source, "truncation_voxels", 3.0)),
        condition_feature=str(_get(source, "condition_feature", "label")),
        condition_columns=_columns(source.get("condition_columns")),
        val_fraction=float(_get(source, "val_fraction", 0.1)),
        seed=int(_get(source, "seed", 0)),
        compression=str(_get(source, "compression", "auto")),
        allow_unknown_keys=bool(_get(source, "allow_unknown_keys", False)),
    )


def _comsol_options(source):
    from defonet.data.importers.comsol import ComsolOptions

    header = source.get("header_lines", 9)
    resolution = source.get("expect_resolution", 64)
    column = source.get("undeformed_column")
    return ComsolOptions(
        header_lines=None if header is None else int(header),
        expect_resolution=None if resolution is None else int(resolution),
        undeformed_column=None if column is None else int(column),
        truncation_voxels=float(_get(source, "truncation_voxels", 3.0)),
        val_fraction=float(_get(source, "val_fraction", 0.1)),
        test_fraction=float(_get(source, "test_fraction", 0.2)),
        seed=int(_get(source, "seed", 0)),
    )


def import_dataset(cfg) -> dict:
    """Import the data `cfg` describes (keys: source.name, path, out, overwrite); returns a
    summary (out, counts per split, seconds)."""
    from defonet.data.dataset import check_dataset_out, open_dataset

    source = cfg.get("source")
    if source is None or source.get("name") not in SOURCES:
        raise ConfigError(f"source must be one of {list(SOURCES)} (e.g. source=tfrecord)")
    path = _required_path(cfg, "path", "path")
    out = _required_path(cfg, "out", "out")
    overwrite = bool(cfg.get("overwrite", False))
    check_dataset_out(out, overwrite)  # before reading anything: refused up front
    start = time.perf_counter()
    if source.name == "tfrecord":
        from defonet.data.importers.physnet import import_physnet, resolve_tfrecord_inputs

        inputs = resolve_tfrecord_inputs(path, source.get("split"))
        written = import_physnet(inputs, out, _physnet_options(source), overwrite=overwrite)
    else:
        from defonet.data.importers.comsol import import_comsol

        conditions = _required_path(source, "conditions", "source.conditions")
        undeformed = source.get("undeformed_path")
        written = import_comsol(
            path,
            conditions,
            out,
            _comsol_options(source),
            undeformed_path=undeformed,
            overwrite=overwrite,
        )
    seconds = time.perf_counter() - start
    dataset = open_dataset(written)
    return {
        "out": str(written),
        "samples": len(dataset),
        "splits": dict(dataset.manifest["splits"]),
        "seconds": round(seconds, 2),
    }
