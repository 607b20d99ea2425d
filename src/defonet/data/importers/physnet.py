"""Import the Defo-Net authors' released COMSOL sweep (3D-PhysNet TFRecords) into our format.

Each `tf.train.Example` holds (all as `bytes_list`, read off the published files):
- `pcl1`, `pcl2`: occupied voxel indices (x, y, z), uint8, shapes in `shape1` / `shape2`
  (int32 pairs N, 3). pcl1 is the undeformed body (the same object in every sample), pcl2 the
  COMSOL deformed result.
- `label` (float32 × `shapel`): the condition, min-max scaled to [0, 1]; `labelOrigin`: the
  same as sweep levels (1..20). `label_name`: the COMSOL output name.

Mapping onto `Sample`: input = undeformed = pcl1 (the authors feed the full undeformed grid, not
a depth view); target = pcl2. The files carry only binary occupancy, so `*_fraction` is the
binary grid as float and `*_tsdf` is DERIVED: a signed Euclidean distance transform of the
binary grid in voxel units, 0 at the centres of the outermost occupied voxels (see
`tsdf_from_binary`), truncated to ±truncation; `TSDF < 0.5` recovers the binary grid exactly.
The grid itself is not stored in the files: its resolution is configured (64 by default) and
indices outside it are an error; its metric size (`pitch_m`) is nominal.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
from scipy import ndimage

from defonet.data.dataset import SPLITS, ConditionField, Sample, write_dataset
from defonet.data.importers.options import SourceOptions
from defonet.data.importers.tfrecord import Feature, read_examples
from defonet.errors import DataError, UserError
from defonet.geometry.grid import GridSpec

PHYSNET_KEYS = frozenset(
    {"pcl1", "pcl2", "shape1", "shape2", "label", "labelOrigin", "shapel", "label_name"}
)
REQUIRED_KEYS = frozenset({"pcl1", "pcl2", "shape1", "shape2", "label"})


@dataclass(frozen=True)
class PhysNetOptions(SourceOptions):
    """How to read the files; conf/source/tfrecord.yaml is the one home of every value
    (`from_config`, `defaults`)."""

    resolution: int
    #: metres per voxel; the files carry none, so this only gives the grid a nominal size
    pitch_m: float
    origin_m: tuple[float, float, float]
    truncation_voxels: float
    #: which feature gives the raw condition: "label" ([0, 1]) or "labelOrigin" (sweep levels)
    condition_feature: str
    #: which label columns become condition fields: None = all (the raw condition as released),
    #: or e.g. (1, 2), the two the sweep varies (every value stays in meta["label"] regardless)
    condition_columns: tuple[int, ...] | None
    #: share of each file's train samples moved to "val" (by `seed`); the test file stays test
    val_fraction: float
    seed: int
    compression: str
    allow_unknown_keys: bool
    samples_per_shard: int = 64

    SOURCE: ClassVar[str] = "tfrecord"
    NOT_OPTIONS: ClassVar[tuple[str, ...]] = ("name", "split")

    @classmethod
    def normalised(cls, values: dict) -> dict:
        if isinstance(values.get("condition_columns"), int):  # one column, written bare
            return {**values, "condition_columns": [values["condition_columns"]]}
        return values

    def __post_init__(self) -> None:
        if self.condition_feature not in ("label", "labelOrigin"):
            raise UserError(
                "source.condition_feature must be 'label' or 'labelOrigin', "
                f"got {self.condition_feature!r}"
            )
        if not 0.0 <= self.val_fraction < 1.0:
            raise UserError(f"source.val_fraction must be in [0, 1), got {self.val_fraction!r}")
        if not self.truncation_voxels > 0:
            raise UserError(
                f"source.truncation_voxels must be positive, got {self.truncation_voxels!r}"
            )

    def grid(self) -> GridSpec:
        return GridSpec(self.resolution, tuple(self.origin_m), self.pitch_m)


@dataclass
class PhysNetRecord:
    """One decoded example, kept compact (voxel indices, not grids) until it is written."""

    name: str
    file_split: str
    source_file: str
    record: int
    undeformed_ijk: np.ndarray
    deformed_ijk: np.ndarray
    condition: np.ndarray
    label: np.ndarray
    label_origin: np.ndarray | None = None
    split: str = ""
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- grids


def occupancy_from_indices(ijk: np.ndarray, resolution: int) -> np.ndarray:
    """Boolean R³ grid with the listed (x, y, z) voxels set."""
    grid = np.zeros((resolution,) * 3, dtype=bool)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    return grid


def tsdf_from_binary(binary: np.ndarray, truncation_voxels: float = 3.0) -> np.ndarray:
    """Truncated signed distance (voxel units, + outside / − inside) derived from occupancy.

    The binary grids follow the conservative rule (a voxel is occupied when the body reaches into
    it), so the surface lies somewhere inside the outermost occupied voxels; we place it at their
    centres: they get 0, the empty voxels their distance to the nearest occupied centre (+1, +√2,
    ...), deeper occupied voxels one step less than their distance to the nearest empty centre
    (−1, ...). Then "TSDF < 0.5 voxel" — the occupancy rule of TSDF models (models.checkpoint) —
    gives back exactly the binary grid, with half a voxel of margin on both sides.
    """
    binary = np.asarray(binary, dtype=bool)
    if not binary.any():
        return np.full(binary.shape, truncation_voxels, dtype=np.float32)
    if binary.all():
        return np.full(binary.shape, -truncation_voxels, dtype=np.float32)
    # Only voxels within the truncation band can hold an untruncated value, so the transform
    # runs on the body's bounding box plus that band (8× less work for the PhysNet object).
    pad = int(np.ceil(truncation_voxels)) + 1
    occupied = np.argwhere(binary)
    lower = np.maximum(occupied.min(axis=0) - pad, 0)
    upper = np.minimum(occupied.max(axis=0) + pad + 1, binary.shape)
    box = tuple(slice(lo, hi) for lo, hi in zip(lower, upper))
    crop = binary[box]
    outside = ndimage.distance_transform_edt(~crop)
    inside = ndimage.distance_transform_edt(crop) - 1.0
    tsdf = np.full(binary.shape, truncation_voxels, dtype=np.float32)
    tsdf[box] = np.clip(np.where(crop, -inside, outside), -truncation_voxels, truncation_voxels)
    return tsdf


# --------------------------------------------------------------------------- decoding


def _only_bytes(features: dict[str, Feature], key: str, where: str) -> bytes:
    feature = features[key]
    if feature.kind != "bytes" or len(feature.values) != 1:
        raise DataError(
            f"{where}: feature {key!r} must be one bytes value, got {feature.kind} "
            f"× {len(feature.values)}"
        )
    return feature.values[0]


def _shape(features, key: str, where: str) -> tuple[int, ...]:
    raw = _only_bytes(features, key, where)
    if len(raw) % 4:
        raise DataError(f"{where}: feature {key!r} is not a list of int32")
    return tuple(int(v) for v in np.frombuffer(raw, dtype="<i4"))


def _voxel_indices(features, key: str, shape_key: str, resolution: int, where: str) -> np.ndarray:
    shape = _shape(features, shape_key, where)
    if len(shape) != 2 or shape[1] != 3:
        raise DataError(f"{where}: {shape_key}={list(shape)} is not (N, 3) voxel indices")
    raw = _only_bytes(features, key, where)
    count = shape[0] * 3
    # The authors wrote uint8; accept wider integers by the byte count per index.
    dtypes = {1: np.uint8, 2: "<u2", 4: "<i4", 8: "<i8"}
    width = len(raw) // count if count else 1
    if count == 0 or len(raw) % count or width not in dtypes:
        raise DataError(
            f"{where}: {key!r} holds {len(raw)} bytes, which does not fit {shape_key}={list(shape)}"
        )
    ijk = np.frombuffer(raw, dtype=dtypes[width]).reshape(shape).astype(np.int64)
    if ijk.min() < 0 or ijk.max() >= resolution:
        raise DataError(
            f"{where}: {key!r} has voxel index {int(ijk.max())} outside the {resolution}³ grid "
            f"(set source.resolution if the data uses another grid)"
        )
    return ijk


def _floats(features, key: str, where: str) -> np.ndarray:
    feature = features[key]
    if feature.kind == "float":
        return np.asarray(feature.values, dtype=np.float64)
    raw = _only_bytes(features, key, where)
    if len(raw) % 4:
        raise DataError(f"{where}: {key!r} is not float32 values")
    return np.frombuffer(raw, dtype="<f4").astype(np.float64)


def decode_physnet_example(
    features: dict[str, Feature],
    *,
    options: PhysNetOptions,
    source_file: Path,
    record: int,
    file_split: str,
) -> PhysNetRecord:
    where = f"{source_file.name} record {record}"
    unknown = sorted(set(features) - PHYSNET_KEYS)
    if unknown and not options.allow_unknown_keys:
        raise DataError(
            f"{where}: unknown feature keys {unknown} (expected {sorted(PHYSNET_KEYS)}; "
            f"set source.allow_unknown_keys=true to ignore them)"
        )
    missing = sorted(REQUIRED_KEYS - set(features))
    if missing:
        raise DataError(f"{where}: missing feature keys {missing}")
    label = _floats(features, "label", where)
    if "shapel" in features:
        expected = int(np.prod(_shape(features, "shapel", where)))
        if expected != label.size:
            raise DataError(f"{where}: label has {label.size} values, shapel says {expected}")
    label_origin = _floats(features, "labelOrigin", where) if "labelOrigin" in features else None
    if label_origin is not None and label_origin.size != label.size:
        raise DataError(f"{where}: labelOrigin has {label_origin.size} values, label {label.size}")
    if options.condition_feature == "labelOrigin" and label_origin is None:
        raise DataError(f"{where}: source.condition_feature=labelOrigin but the record has none")
    condition = label if options.condition_feature == "label" else label_origin
    name = f"{source_file.stem}-{record:05d}"
    if "label_name" in features:
        name = _only_bytes(features, "label_name", where).decode("utf-8", "replace")
    return PhysNetRecord(
        name=name,
        file_split=file_split,
        source_file=source_file.name,
        record=record,
        undeformed_ijk=_voxel_indices(features, "pcl1", "shape1", options.resolution, where),
        deformed_ijk=_voxel_indices(features, "pcl2", "shape2", options.resolution, where),
        condition=condition,
        label=label,
        label_origin=label_origin,
    )


def split_from_filename(path: Path) -> str:
    """ "train.tfrecord" → train, "test..." → test, "val..."/"valid..." → val."""
    stem = path.name.lower()
    for split, hints in (("train", ("train",)), ("test", ("test",)), ("val", ("val", "valid"))):
        if any(hint in stem for hint in hints):
            return split
    raise UserError(
        f"cannot tell the split of {path.name} from its name (train/val/test); pass it explicitly"
    )


def resolve_tfrecord_inputs(path: str | Path, split: str | None = None) -> list[tuple[Path, str]]:
    """A file, or a folder of `*.tfrecord` files, with the split of each (from its name)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix in (".tfrecord", ".tfrecords"))
        if not files:
            raise DataError(f"no *.tfrecord files in {path}")
    elif path.is_file():
        files = [path]
    else:
        raise DataError(f"tfrecord path not found: {path}")
    if split is not None and split not in SPLITS:
        raise UserError(f"source.split must be one of {list(SPLITS)} or null, got {split!r}")
    pairs = [(f, split or split_from_filename(f)) for f in files]
    order = {name: i for i, name in enumerate(SPLITS)}
    return sorted(pairs, key=lambda pair: (order[pair[1]], pair[0].name))


def read_physnet_records(
    inputs: Sequence[tuple[Path, str]], options: PhysNetOptions
) -> list[PhysNetRecord]:
    records: list[PhysNetRecord] = []
    for path, file_split in inputs:
        for number, features in enumerate(read_examples(path, options.compression)):
            records.append(
                decode_physnet_example(
                    features,
                    options=options,
                    source_file=path,
                    record=number,
                    file_split=file_split,
                )
            )
    if not records:
        raise DataError("the tfrecord input holds no records")
    widths = {r.condition.size for r in records}
    if len(widths) != 1:
        raise DataError(f"records disagree on the number of label values: {sorted(widths)}")
    return records


def assign_splits(records: list[PhysNetRecord], val_fraction: float, seed: int) -> None:
    """Keep each record's file split, but move `val_fraction` of train to val (seeded)."""
    train = [i for i, r in enumerate(records) if r.file_split == "train"]
    n_val = int(round(val_fraction * len(train)))
    chosen = set(np.random.default_rng(seed).permutation(train)[:n_val].tolist())
    for i, record in enumerate(records):
        record.split = "val" if i in chosen else record.file_split


def select_condition_columns(
    records: list[PhysNetRecord], columns: Sequence[int] | None
) -> list[int]:
    width = records[0].condition.size
    if columns is None:
        return list(range(width))
    chosen = [int(c) for c in columns]
    bad = [c for c in chosen if not 0 <= c < width]
    if bad or not chosen or len(set(chosen)) != len(chosen):
        raise UserError(
            f"source.condition_columns={chosen} must be distinct columns in 0..{width - 1}"
        )
    return chosen


def condition_fields_for(feature: str, columns: Sequence[int]) -> list[ConditionField]:
    unit = "" if feature == "label" else "level"
    return [ConditionField(f"{feature}_{k}", "continuous", unit) for k in columns]


def varying_label_columns(records: list[PhysNetRecord]) -> list[int]:
    matrix = np.stack([r.condition for r in records])
    return [k for k in range(matrix.shape[1]) if np.ptp(matrix[:, k]) > 0]


def _samples(
    records: list[PhysNetRecord],
    fields: list[ConditionField],
    columns: list[int],
    options: PhysNetOptions,
) -> Iterator[Sample]:
    resolution = options.resolution
    undeformed_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    for record in records:
        key = hashlib.sha1(record.undeformed_ijk.tobytes()).digest()
        if key not in undeformed_cache:
            grid = occupancy_from_indices(record.undeformed_ijk, resolution)
            undeformed_cache = {key: (grid, tsdf_from_binary(grid, options.truncation_voxels))}
        undeformed, undeformed_tsdf = undeformed_cache[key]
        target = occupancy_from_indices(record.deformed_ijk, resolution)
        meta = {
            "scene": "physnet",
            "source_file": record.source_file,
            "record": record.record,
            "file_split": record.file_split,
            "label": record.label.tolist(),
            "undeformed_voxels": int(undeformed.sum()),
            "target_voxels": int(target.sum()),
        }
        if record.label_origin is not None:
            meta["label_origin"] = record.label_origin.tolist()
        yield Sample(
            name=record.name,
            split=record.split,
            input_occupancy=undeformed,
            target_fraction=target.astype(np.float32),
            target_binary=target,
            undeformed_fraction=undeformed.astype(np.float32),
            undeformed_binary=undeformed,
            condition={f.name: float(record.condition[k]) for f, k in zip(fields, columns)},
            target_tsdf=tsdf_from_binary(target, options.truncation_voxels),
            undeformed_tsdf=undeformed_tsdf,
            meta=meta,
        )


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def import_physnet(
    inputs: Sequence[tuple[Path, str]],
    out_dir: str | Path,
    options: PhysNetOptions | None = None,
    overwrite: bool = False,
) -> Path:
    """Read TFRecord files (each with its split) and write one dataset to `out_dir`."""
    options = options or PhysNetOptions.defaults()
    records = read_physnet_records(inputs, options)
    names = [r.name for r in records]
    if len(set(names)) != len(names):  # label_name should be unique; fall back to file+record
        for r in records:
            r.name = f"{Path(r.source_file).stem}-{r.record:05d}"
    assign_splits(records, options.val_fraction, options.seed)
    columns = select_condition_columns(records, options.condition_columns)
    fields = condition_fields_for(options.condition_feature, columns)
    splits = {s: sum(r.split == s for r in records) for s in SPLITS}
    provenance = {
        "importer": "defonet.data.importers.physnet",
        "source_files": [
            {"name": p.name, "split": s, "sha256": _file_digest(p)} for p, s in inputs
        ],
        "options": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(options).items()},
        "varying_label_columns": varying_label_columns(records),
        "condition_columns": columns,
        "split_counts": splits,
        "val_from_train": {"fraction": options.val_fraction, "seed": options.seed},
        "input": "undeformed full grid (pcl1), as in the authors' code",
        "fraction": "binary occupancy as float (the files hold only occupied voxel indices)",
        "tsdf": f"derived: signed EDT of the binary grid, voxel units, 0 at the outermost "
        f"occupied voxel centres (tsdf < 0.5 == binary), "
        f"truncated to ±{options.truncation_voxels}",
        "grid_metric_size": "nominal (pitch_m from config; the files carry no units)",
    }
    return write_dataset(
        out_dir,
        _samples(records, fields, columns, options),
        options.grid(),
        fields,
        provenance=provenance,
        samples_per_shard=options.samples_per_shard,
        overwrite=overwrite,
    )
