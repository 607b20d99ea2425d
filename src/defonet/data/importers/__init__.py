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


def _required_path(cfg, key: str, label: str) -> Path:
    value = cfg.get(key) if hasattr(cfg, "get") else None
    if value in (None, "", "???"):
        raise ConfigError(f"{label} is required (e.g. {label}=path/to/file)")
    return Path(str(value))


def import_dataset(cfg) -> dict:
    """Import the data `cfg` describes (keys: source.name, path, out, overwrite); returns a
    summary (out, counts per split, seconds)."""
    from defonet.data.dataset import check_dataset_out, open_dataset

    source = cfg.get("source")
    if source is None or source.get("name") not in SOURCES:
        raise ConfigError(f"source must be one of {list(SOURCES)} (e.g. source=tfrecord)")
    path = _required_path(cfg, "path", "path")
    out = _required_path(cfg, "out", "out")
    overwrite = bool(cfg.overwrite)
    check_dataset_out(out, overwrite)  # before reading anything: refused up front
    start = time.perf_counter()
    if source.name == "tfrecord":
        from defonet.data.importers.physnet import (
            PhysNetOptions,
            import_physnet,
            resolve_tfrecord_inputs,
        )

        inputs = resolve_tfrecord_inputs(path, source.get("split"))
        written = import_physnet(inputs, out, PhysNetOptions.from_config(source),
                                 overwrite=overwrite)
    else:
        from defonet.data.importers.comsol import ComsolOptions, import_comsol

        conditions = _required_path(source, "conditions", "source.conditions")
        undeformed = source.get("undeformed_path")
        written = import_comsol(
            path,
            conditions,
            out,
            ComsolOptions.from_config(source),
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
