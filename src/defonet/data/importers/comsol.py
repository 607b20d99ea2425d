"""Import a COMSOL regular-grid text export (a parametric sweep) into our dataset format.

The export the Defo-Net authors converted (Results > Export > Data, points on a regular grid,
spreadsheet format) looks like

    % Model:        bridge.mph                      ┐
    % ...                                           │ `header_lines` (9) lines starting with %
    % x   y   z   solid.disp (m) @ F=10  ...        ┘ the last one names the columns
    0.0005 0.0005 0.0005 NaN 0.0012 ...             rows: x y z v1 v2 ..., x fastest, then y, z

with one value column per sweep value and NaN where the grid point lies outside the body. Every
value column is one sample (its non-NaN points are the occupied voxels); the undeformed body is
one of the columns (`undeformed_column`, 0-based among the value columns) or a separate export
(`undeformed_path`). Conditions come from a small CSV or YAML file the user writes, one row per
sample column in order. Voxels are placed by their coordinates (not by row order), so an export
in another row order still lands right; the grid must be regular and cubic.

Only occupancy is known, so fraction = binary and the TSDF is derived from it (see
`physnet.tsdf_from_binary`). The input grid is the full undeformed body.
"""

from __future__ import annotations

import csv
import hashlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import yaml

from defonet.data.dataset import SPLITS, ConditionField, Sample, write_dataset
from defonet.data.importers.options import SourceOptions
from defonet.data.importers.physnet import tsdf_from_binary
from defonet.errors import DataError, UserError
from defonet.filekinds import require_kind
from defonet.geometry.grid import GridSpec

RESERVED_COLUMNS = ("name", "split")


@dataclass(frozen=True)
class ComsolOptions(SourceOptions):
    """How to read an export; conf/source/comsol.yaml is the one home of every value
    (`from_config`, `defaults`)."""

    header_lines: int | None  #: None: skip every leading line that starts with "%"
    expect_resolution: int | None  #: None accepts any cubic grid
    undeformed_column: int | None
    truncation_voxels: float
    #: used only when the conditions file has no `split` column
    val_fraction: float
    test_fraction: float
    seed: int
    samples_per_shard: int = 64

    SOURCE: ClassVar[str] = "comsol"
    NOT_OPTIONS: ClassVar[tuple[str, ...]] = ("name", "conditions", "undeformed_path")

    def __post_init__(self) -> None:
        for name in ("val_fraction", "test_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise UserError(f"source.{name} must be in [0, 1), got {value!r}")
        if self.val_fraction + self.test_fraction >= 1.0:
            raise UserError(
                "source.val_fraction + source.test_fraction must leave some train samples"
            )
        if self.header_lines is not None and self.header_lines < 0:
            raise UserError(f"source.header_lines must be >= 0 or null, got {self.header_lines!r}")


@dataclass
class ComsolExport:
    """The grid and the occupancy of every value column: columns has shape (C, R, R, R)."""

    grid: GridSpec
    occupancy: np.ndarray
    column_labels: list[str]
    source_file: str


# --------------------------------------------------------------------------- the export


def _header(path: Path, header_lines: int | None) -> tuple[int, str]:
    """Number of header lines and the last one (the column names, when present)."""
    lines: list[str] = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            if header_lines is None and not line.lstrip().startswith("%"):
                break
            lines.append(line)
            if header_lines is not None and len(lines) == header_lines:
                break
    if header_lines is not None and len(lines) < header_lines:
        raise DataError(
            f"{path}: has fewer than the {header_lines} header lines (source.header_lines)"
        )
    return len(lines), (lines[-1] if lines else "")


def _column_labels(header_line: str, n_values: int) -> list[str]:
    text = header_line.lstrip("%").strip()
    # COMSOL pads columns with runs of spaces; single spaces occur inside labels ("@ F=10").
    parts = [p.strip() for p in text.split("  ") if p.strip()]
    if len(parts) == n_values + 3:
        return parts[3:]
    return [f"v{k + 1}" for k in range(n_values)]


def _axis(coords: np.ndarray, axis: str, path: Path) -> tuple[float, float, int]:
    """(first centre, pitch, count) of a regular axis."""
    values = np.unique(coords)
    # Text exports round coordinates, so one grid line may print as 0.1 and 0.10000001.
    span = float(values[-1] - values[0])
    if values.size > 1:
        values = values[np.concatenate([[True], np.diff(values) > 1e-7 * span])]
    if values.size < 2:
        raise DataError(f"{path}: the grid has a single {axis} value; a 3-D regular grid is needed")
    steps = np.diff(values)
    pitch = float(np.median(steps))
    if np.max(np.abs(steps - pitch)) > 1e-3 * pitch:
        raise DataError(
            f"{path}: {axis} coordinates are not evenly spaced (not a regular grid export)"
        )
    return float(values[0]), pitch, int(values.size)


def read_comsol_export(path: str | Path, options: ComsolOptions | None = None) -> ComsolExport:
    """Parse a regular-grid export; malformed rows or grids are one-line DataErrors."""
    options = options or ComsolOptions.defaults()
    path = Path(path)
    if not path.is_file():
        raise DataError(f"COMSOL export not found: {path}")
    require_kind(path, ("text",), "COMSOL export", "a text grid export")
    n_header, header_line = _header(path, options.header_lines)
    try:
        table = np.loadtxt(path, skiprows=n_header, ndmin=2, comments="%", dtype=np.float64)
    except ValueError as exc:
        raise DataError(
            f"{path}: rows do not all hold the same numbers of columns or are not "
            f"numeric ({' '.join(str(exc).split())})"
        ) from None
    if table.shape[0] == 0 or table.shape[1] < 4:
        raise DataError(f"{path}: needs rows of x y z and at least one value column")
    xyz, values = table[:, :3], table[:, 3:]
    if not np.all(np.isfinite(xyz)):
        raise DataError(f"{path}: some x y z coordinates are not finite")
    axes = [_axis(xyz[:, k], name, path) for k, name in enumerate("xyz")]
    counts = [a[2] for a in axes]
    pitches = [a[1] for a in axes]
    if len(set(counts)) != 1:
        raise DataError(
            f"{path}: the grid is {'×'.join(map(str, counts))}; defonet grids are cubic"
        )
    if max(pitches) - min(pitches) > 1e-3 * max(pitches):
        raise DataError(f"{path}: grid spacing differs between axes ({pitches}); it must be equal")
    resolution = counts[0]
    if options.expect_resolution is not None and resolution != options.expect_resolution:
        raise DataError(
            f"{path}: the grid is {resolution}³, expected {options.expect_resolution}³ "
            f"(set source.expect_resolution to accept it)"
        )
    if table.shape[0] != resolution**3:
        raise DataError(
            f"{path}: {table.shape[0]} rows, a {resolution}³ grid needs {resolution**3}"
        )
    pitch = float(np.mean(pitches))
    first = np.array([a[0] for a in axes])
    # The grid's range is checked before coordinates become voxel indices (finite coordinates
    # far out, or a pitch far below a nanometre, would not fit an index).
    try:
        grid = GridSpec(resolution, tuple(first - pitch / 2), pitch)
    except UserError as exc:
        raise DataError(f"{path}: {exc}") from None
    ijk = np.rint((xyz - first) / pitch).astype(np.int64)
    flat = np.ravel_multi_index(ijk.T, (resolution,) * 3)
    if np.unique(flat).size != flat.size:
        raise DataError(f"{path}: some grid points appear twice")
    occupancy = np.zeros((values.shape[1], resolution**3), dtype=bool)
    occupancy[:, flat] = ~np.isnan(values.T)
    return ComsolExport(
        grid,
        occupancy.reshape((-1,) + (resolution,) * 3),
        _column_labels(header_line, values.shape[1]),
        path.name,
    )


# --------------------------------------------------------------------------- conditions


def _rows_from_csv(path: Path) -> list[dict]:
    require_kind(path, ("text", "empty"), "COMSOL conditions file", "CSV text")
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            if not reader.fieldnames:
                raise DataError(f"{path}: the conditions CSV has no header row")
            header = [name.strip() for name in reader.fieldnames]
            if any(not name for name in header) or len(set(header)) != len(header):
                raise DataError(f"{path}: the header {header} has a blank or repeated column")
            rows = []
            for number, row in enumerate(reader, start=2):
                # csv puts cells beyond the header under the key None, missing ones as None
                if None in row:
                    raise DataError(f"{path}: line {number} has more cells than the header")
                blank = [k for k, v in row.items() if v is None or not v.strip()]
                if blank:
                    raise DataError(f"{path}: line {number} has no value for {blank[0]!r}")
                rows.append({k.strip(): v.strip() for k, v in row.items()})
            return rows
    except (UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: not a UTF-8 CSV ({' '.join(str(exc).split())[:200]})") from None


def _rows_from_yaml(path: Path) -> tuple[list[dict], dict[str, dict]]:
    require_kind(path, ("text", "empty"), "COMSOL conditions file", "YAML text")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise DataError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    declared: dict[str, dict] = {}
    if isinstance(data, dict):
        for spec in data.get("fields", []) or []:
            if not isinstance(spec, dict) or "name" not in spec:
                raise DataError(f"{path}: each entry of 'fields' needs a name")
            declared[str(spec["name"])] = spec
        data = data.get("samples")
    if not isinstance(data, list) or not all(isinstance(row, dict) for row in data):
        raise DataError(
            f"{path}: expected a list of samples (mappings), or a mapping with 'samples'"
        )
    return data, declared


def _is_number(value) -> bool:
    if isinstance(value, bool):
        return False
    try:
        float(value)
    except (TypeError, ValueError, OverflowError):
        return False
    return True


def read_conditions(path: str | Path) -> tuple[list[dict], list[ConditionField]]:
    """Rows (one per sample column) and the condition fields: numbers → continuous, text →
    categorical. Columns `name` and `split` are reserved."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"conditions file not found: {path}")
    declared: dict[str, dict] = {}
    if path.suffix.lower() == ".csv":
        rows = _rows_from_csv(path)
    elif path.suffix.lower() in (".yaml", ".yml"):
        rows, declared = _rows_from_yaml(path)
    else:
        raise UserError(f"conditions file must be .csv or .yaml, got {path.name}")
    if not rows:
        raise DataError(f"{path}: no condition rows")
    names = [k for k in rows[0] if k not in RESERVED_COLUMNS]
    for number, row in enumerate(rows):
        if set(row) != set(rows[0]):
            raise DataError(
                f"{path}: row {number} has keys {sorted(row)}, row 0 has {sorted(rows[0])}"
            )
    fields = []
    for name in names:
        spec = declared.get(name, {})
        column = [row[name] for row in rows]
        numbers = [_is_number(v) for v in column]
        kind = spec.get("kind")
        if not kind and any(numbers) and not all(numbers):
            # A typo in a numeric column ("1O") must not turn it into categories silently.
            odd = column[numbers.index(False)]
            raise DataError(f"{path}: field {name!r} mixes numbers and text ({odd!r}); fix the "
                            f"value, or declare the field's kind in a YAML conditions file")
        kind = kind or ("continuous" if all(numbers) else "categorical")
        if kind == "continuous":
            bad = [v for v in column if not _is_number(v) or not math.isfinite(float(v))]
            if bad:
                raise DataError(f"{path}: field {name!r} is continuous but holds {bad[0]!r}")
            fields.append(ConditionField(name, "continuous", str(spec.get("unit", ""))))
        elif kind == "categorical":
            categories = spec.get("categories") or sorted({str(v) for v in column})
            fields.append(ConditionField(name, "categorical", "", tuple(map(str, categories))))
        else:
            raise DataError(f"{path}: field {name!r} has unknown kind {kind!r}")
    return rows, fields


def _splits(rows: list[dict], options: ComsolOptions, path: Path) -> list[str]:
    given = [row.get("split") for row in rows]
    if any(given):
        bad = sorted({str(s) for s in given if s not in SPLITS})
        if bad:
            raise DataError(f"{path}: split values {bad} are not in {list(SPLITS)}")
        return [str(s) for s in given]
    order = np.random.default_rng(options.seed).permutation(len(rows))
    n_test = int(round(options.test_fraction * len(rows)))
    n_val = int(round(options.val_fraction * len(rows)))
    splits = ["train"] * len(rows)
    for rank, i in enumerate(order):
        splits[i] = "test" if rank < n_test else "val" if rank < n_test + n_val else "train"
    return splits


# --------------------------------------------------------------------------- import


def _condition_value(field: ConditionField, value):
    return float(value) if field.kind == "continuous" else str(value)


def _samples(
    export: ComsolExport,
    undeformed: np.ndarray,
    sample_columns: Sequence[int],
    rows: list[dict],
    fields: list[ConditionField],
    splits: list[str],
    options: ComsolOptions,
) -> Iterator[Sample]:
    undeformed_tsdf = tsdf_from_binary(undeformed, options.truncation_voxels)
    stem = Path(export.source_file).stem
    for row, column, split in zip(rows, sample_columns, splits):
        target = export.occupancy[column]
        name = str(row.get("name") or f"{stem}-col{column:03d}")
        yield Sample(
            name=name,
            split=split,
            input_occupancy=undeformed,
            target_fraction=target.astype(np.float32),
            target_binary=target,
            undeformed_fraction=undeformed.astype(np.float32),
            undeformed_binary=undeformed,
            condition={f.name: _condition_value(f, row[f.name]) for f in fields},
            target_tsdf=tsdf_from_binary(target, options.truncation_voxels),
            undeformed_tsdf=undeformed_tsdf,
            meta={
                "scene": "comsol",
                "source_file": export.source_file,
                "column": int(column),
                "column_label": export.column_labels[column],
                "target_voxels": int(target.sum()),
                "undeformed_voxels": int(undeformed.sum()),
            },
        )


def _undeformed(
    export: ComsolExport, options: ComsolOptions, undeformed_path: Path | None
) -> tuple[np.ndarray, list[int]]:
    n_columns = export.occupancy.shape[0]
    if undeformed_path is not None:
        reference = read_comsol_export(undeformed_path, options)
        if reference.grid != export.grid:
            raise DataError(f"{undeformed_path}: its grid differs from {export.source_file}'s")
        column = options.undeformed_column or 0
        if not 0 <= column < reference.occupancy.shape[0]:
            raise UserError(
                f"source.undeformed_column={column} but {undeformed_path.name} has "
                f"{reference.occupancy.shape[0]} value columns"
            )
        return reference.occupancy[column], list(range(n_columns))
    if options.undeformed_column is None:
        raise UserError(
            "set source.undeformed_column (a value column of the export) or "
            "source.undeformed_path (a separate export of the undeformed body)"
        )
    column = options.undeformed_column
    if not 0 <= column < n_columns:
        raise UserError(
            f"source.undeformed_column={column} but the export has {n_columns} value "
            f"columns (0-based)"
        )
    return export.occupancy[column], [c for c in range(n_columns) if c != column]


def import_comsol(
    export_path: str | Path,
    conditions_path: str | Path,
    out_dir: str | Path,
    options: ComsolOptions | None = None,
    undeformed_path: str | Path | None = None,
    overwrite: bool = False,
) -> Path:
    """One dataset from a sweep export: one sample per value column (but the undeformed one)."""
    options = options or ComsolOptions.defaults()
    export_path, conditions_path = Path(export_path), Path(conditions_path)
    export = read_comsol_export(export_path, options)
    undeformed, sample_columns = _undeformed(
        export, options, Path(undeformed_path) if undeformed_path else None
    )
    if not undeformed.any():
        raise DataError(f"{export_path}: the undeformed body is empty (every value is NaN)")
    rows, fields = read_conditions(conditions_path)
    if len(rows) != len(sample_columns):
        besides = (
            "" if undeformed_path else f" besides undeformed column {options.undeformed_column}"
        )
        raise DataError(
            f"{conditions_path.name} has {len(rows)} condition rows but "
            f"{export_path.name} has {len(sample_columns)} sweep columns{besides}"
        )
    splits = _splits(rows, options, conditions_path)
    provenance = {
        "importer": "defonet.data.importers.comsol",
        "source_files": [
            {"name": p.name, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
            for p in [export_path, conditions_path]
            + ([Path(undeformed_path)] if undeformed_path else [])
        ],
        "options": asdict(options),
        "split_counts": {s: splits.count(s) for s in SPLITS},
        "input": "undeformed full grid",
        "fraction": "binary occupancy (non-NaN grid points) as float",
        "tsdf": f"derived: signed EDT of the binary grid, voxel units, truncated to "
        f"±{options.truncation_voxels}",
    }
    samples = _samples(export, undeformed, sample_columns, rows, fields, splits, options)
    return write_dataset(
        out_dir,
        samples,
        export.grid,
        fields,
        provenance=provenance,
        samples_per_shard=options.samples_per_shard,
        overwrite=overwrite,
    )
