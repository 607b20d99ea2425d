"""The dataset format (docs/architecture.md): a folder with `manifest.json` and checksummed shards.

```
<dataset>/
  manifest.json        grid, condition fields, per-sample metadata, shard checksums, provenance
  shard-00000.npz      arrays of up to `samples_per_shard` samples, no pickles
```

Per sample a shard holds (R = grid resolution):
- `input_bits`          partial input occupancy from one depth view, bit-packed (R³ bits)
- `target_fraction`     deformed body's volume fraction per voxel, float16 in [0, 1]
- `target_bits`         deformed body's binary grid (the dataset's binary rule), bit-packed
- `target_tsdf`         truncated signed distance of the deformed body, voxel units, float16
                        (positive outside, negative inside; may be absent for imported data)
- `undeformed_fraction` / `undeformed_bits` / `undeformed_tsdf`: the same for the full
                        undeformed body (the no-deformation baseline and the readout reference)
- `condition`           raw physical condition values, float32 (categorical fields hold the
                        index into their `categories`)

Shards are written as zip files with fixed timestamps, so the same content gives the same bytes.
A dataset is written to a marked staging sibling folder and renamed into place, so a crash never
leaves a half dataset where readers look, and only a defonet dataset is ever replaced
(defonet.outputs).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defonet import outputs
from defonet.errors import DataError, UserError, one_line
from defonet.filekinds import require_kind
from defonet.geometry.grid import GridSpec

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
#: The output-marker kind of a dataset folder (defonet.outputs).
DATASET_KIND = "dataset"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
#: Every sample belongs to one split. Training fits on train and picks its checkpoint (and
#: its calibrated margin, models.calibration) on val; the evaluation reports on test only.
SPLITS = ("train", "val", "test")
TEST_SPLIT = "test"

GRID_ARRAYS_BITS = ("input_bits", "target_bits", "undeformed_bits")
GRID_ARRAYS_FLOAT = ("target_fraction", "target_tsdf", "undeformed_fraction", "undeformed_tsdf")


@dataclass(frozen=True)
class ConditionField:
    """One raw condition value per sample: continuous (with a unit) or categorical."""

    name: str
    kind: str = "continuous"  # "continuous" | "categorical"
    unit: str = ""
    categories: tuple[str, ...] = ()
    #: "linear", or "log" for a positive quantity spread over decades (a Young's modulus of
    #: 2-210 GPa): its encoders then work on log(value), so each decade gets equal resolution
    scale: str = "linear"

    def to_dict(self) -> dict:
        out = {"name": self.name, "kind": self.kind, "unit": self.unit}
        if self.kind == "categorical":
            out["categories"] = list(self.categories)
        if self.scale != "linear":  # absent on linear fields: older manifests keep their bytes
            out["scale"] = self.scale
        return out

    @classmethod
    def from_dict(cls, data: dict) -> ConditionField:
        return cls(data["name"], data.get("kind", "continuous"), data.get("unit", ""),
                   tuple(data.get("categories", ())), data.get("scale", "linear"))


@dataclass
class Sample:
    """One training pair plus its truth. Grids are `[ix, iy, iz]` arrays of shape R³."""

    name: str
    split: str
    input_occupancy: np.ndarray
    target_fraction: np.ndarray
    target_binary: np.ndarray
    undeformed_fraction: np.ndarray
    undeformed_binary: np.ndarray
    condition: dict[str, float | str]
    target_tsdf: np.ndarray | None = None
    undeformed_tsdf: np.ndarray | None = None
    #: scene parameters and FEM truth (e.g. max_deflection_m, max_deflection_x_m, profile)
    meta: dict = field(default_factory=dict)


def _pack(grid: np.ndarray) -> np.ndarray:
    return np.packbits(np.asarray(grid, dtype=bool).reshape(-1))


def _unpack(bits: np.ndarray, resolution: int) -> np.ndarray:
    count = resolution**3
    return np.unpackbits(bits, axis=-1, count=count).astype(bool).reshape(
        bits.shape[:-1] + (resolution,) * 3
    )


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _write_npz_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like `np.savez_compressed`, but with fixed zip timestamps (byte-identical reruns)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, buffer.getvalue())


def _json_bytes(data: dict) -> bytes:
    return (json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def _condition_row(sample: Sample, fields: Sequence[ConditionField]) -> list[float]:
    row = []
    for spec in fields:
        if spec.name not in sample.condition:
            raise DataError(f"sample {sample.name!r} lacks condition field {spec.name!r}")
        value = sample.condition[spec.name]
        if spec.kind == "categorical":
            if value not in spec.categories:
                raise DataError(
                    f"sample {sample.name!r}: {spec.name}={value!r} is not one of {list(spec.categories)}"
                )
            row.append(float(spec.categories.index(value)))
        else:
            row.append(float(value))
    return row


def is_dataset_folder(folder: Path) -> bool:
    """A dataset written before output markers existed: its manifest names our format."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and "format_version" in manifest and "shards" in manifest


def check_dataset_out(out_dir: str | Path, overwrite: bool, setting: str = "out") -> Path:
    """Refuse before any work: an existing folder without overwrite, or one that is not ours."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise DataError(f"{setting}={out_dir}: the dataset folder already exists "
                        f"(pass overwrite=true to replace it)")
    return outputs.check_replaceable(out_dir, DATASET_KIND, setting, is_dataset_folder)


def write_dataset(
    out_dir: str | Path,
    samples: Iterable[Sample],
    grid: GridSpec,
    condition_fields: Sequence[ConditionField],
    provenance: dict | None = None,
    samples_per_shard: int = 64,
    overwrite: bool = False,
) -> Path:
    """Write a dataset atomically: into a marked staging sibling, then renamed to `out_dir`.
    An existing `out_dir` is replaced (with `overwrite`) only if it is a defonet dataset."""
    out_dir = check_dataset_out(out_dir, overwrite)
    with outputs.staged_folder(out_dir, DATASET_KIND, "out", is_dataset_folder) as staging:
        manifest = _write_shards(staging, samples, grid, condition_fields, samples_per_shard)
        manifest["provenance"] = provenance or {}
        (staging / MANIFEST).write_bytes(_json_bytes(manifest))
    return out_dir


def _write_shards(staging, samples, grid, condition_fields, samples_per_shard) -> dict:
    resolution = grid.resolution
    entries: list[dict] = []
    shards: list[dict] = []
    batch: list[Sample] = []

    def flush() -> None:
        if not batch:
            return
        name = f"shard-{len(shards):05d}.npz"
        arrays = _shard_arrays(batch, condition_fields, resolution)
        _write_npz_deterministic(staging / name, arrays)
        shards.append({"file": name, "count": len(batch), "sha256": _sha256(staging / name)})
        batch.clear()

    for sample in samples:
        if sample.input_occupancy.shape != grid.shape or sample.target_fraction.shape != grid.shape:
            raise DataError(f"sample {sample.name!r} grids are not {grid.shape}")
        entries.append({"name": sample.name, "split": sample.split, "shard": len(shards),
                        "index": len(batch), "condition": sample.condition, "meta": sample.meta})
        batch.append(sample)
        if len(batch) >= samples_per_shard:
            flush()
    flush()
    if not entries:
        raise DataError("no samples to write")
    splits: dict[str, int] = {}
    for entry in entries:
        splits[entry["split"]] = splits.get(entry["split"], 0) + 1
    return {
        "format_version": FORMAT_VERSION,
        "grid": grid.to_dict(),
        "condition_fields": [f.to_dict() for f in condition_fields],
        "splits": splits,
        "shards": shards,
        "samples": entries,
    }


def _shard_arrays(batch: list[Sample], fields, resolution: int) -> dict[str, np.ndarray]:
    zeros = np.zeros((resolution,) * 3, dtype=np.float32)
    arrays = {
        "input_bits": np.stack([_pack(s.input_occupancy) for s in batch]),
        "target_bits": np.stack([_pack(s.target_binary) for s in batch]),
        "undeformed_bits": np.stack([_pack(s.undeformed_binary) for s in batch]),
        "target_fraction": np.stack([s.target_fraction for s in batch]).astype(np.float16),
        "undeformed_fraction": np.stack([s.undeformed_fraction for s in batch]).astype(np.float16),
        "condition": np.asarray([_condition_row(s, fields) for s in batch], dtype=np.float32),
    }
    if all(s.target_tsdf is not None for s in batch):
        arrays["target_tsdf"] = np.stack([s.target_tsdf for s in batch]).astype(np.float16)
        arrays["undeformed_tsdf"] = np.stack(
            [s.undeformed_tsdf if s.undeformed_tsdf is not None else zeros for s in batch]
        ).astype(np.float16)
    return arrays


_SAMPLE_KEYS = ("name", "split", "shard", "index", "condition")


def _check_manifest(manifest: object, root: Path) -> None:
    """The manifest's shape, checked before anything reads it: one line for what is wrong, and
    no shard path that leaves the dataset folder."""
    def bad(what: str) -> DataError:
        return DataError(f"dataset {root}: manifest {what}")

    if not isinstance(manifest, dict):
        raise bad("is not a JSON object")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DataError(f"dataset {root}: format_version {manifest.get('format_version')!r} "
                        f"is not the supported {FORMAT_VERSION}")
    for key, kind in (("grid", dict), ("condition_fields", list), ("samples", list),
                      ("shards", list)):
        if not isinstance(manifest.get(key), kind):
            raise bad(f"key {key!r} is missing or not a {kind.__name__}")
    for shard in manifest["shards"]:
        name = shard.get("file") if isinstance(shard, dict) else None
        if not (isinstance(name, str) and name and Path(name).name == name
                and not name.startswith(".") and isinstance(shard.get("sha256"), str)):
            raise bad(f"shard entry {shard!r} must name a file inside the dataset folder "
                      f"(no path) with its sha256")
    counts = [shard.get("count") for shard in manifest["shards"]]
    if not all(_is_count(c) for c in counts):
        raise bad(f"shard counts {counts!r} must be whole numbers")
    for sample in manifest["samples"]:
        if not (isinstance(sample, dict) and all(k in sample for k in _SAMPLE_KEYS)):
            raise bad(f"sample entry lacks one of {list(_SAMPLE_KEYS)}")
        shard, index = sample["shard"], sample["index"]
        if not (_is_count(shard) and shard < len(counts) and _is_count(index)
                and index < counts[shard] and isinstance(sample["condition"], dict)):
            raise bad(f"sample {str(sample.get('name'))[:40]!r} points at shard {shard!r} row "
                      f"{index!r}, which the shard list ({len(counts)} shards of {counts}) "
                      f"does not hold")


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


class Dataset:
    """Read-only view of a dataset folder. Opening verifies the manifest and shard checksums."""

    def __init__(self, root: str | Path, verify: bool = True):
        self.root = Path(root)
        manifest_path = self.root / MANIFEST
        if not self.root.is_dir():
            raise DataError(f"dataset not found: {self.root}")
        if not manifest_path.is_file():
            raise DataError(f"dataset {self.root} has no {MANIFEST} (not a dataset, or incomplete)")
        require_kind(manifest_path, ("text", "empty"), "dataset manifest", "JSON text")
        raw = manifest_path.read_bytes()
        try:
            self.manifest = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DataError(f"dataset manifest {manifest_path} is not valid UTF-8 JSON: "
                            f"{exc}") from None
        _check_manifest(self.manifest, self.root)
        self.hash = hashlib.sha256(raw).hexdigest()
        try:
            self.grid = GridSpec.from_dict(self.manifest["grid"])
            self.condition_fields = [ConditionField.from_dict(f)
                                     for f in self.manifest["condition_fields"]]
        except (KeyError, TypeError, ValueError, UserError) as exc:
            raise DataError(f"dataset {self.root}: manifest grid or condition_fields is "
                            f"malformed ({one_line(exc)})") from None
        self.samples_meta: list[dict] = self.manifest["samples"]
        self._cache: dict[int, dict[str, np.ndarray]] = {}
        if verify:
            self.verify()

    def __len__(self) -> int:
        return len(self.samples_meta)

    @property
    def has_tsdf(self) -> bool:
        return bool(self.manifest["shards"]) and "target_tsdf" in self._shard(0)

    def verify(self) -> None:
        for shard in self.manifest["shards"]:
            path = self.root / shard["file"]
            if not path.is_file():
                raise DataError(f"dataset {self.root}: shard {shard['file']} is missing")
            if _sha256(path) != shard["sha256"]:
                raise DataError(f"dataset {self.root}: shard {shard['file']} is corrupt (checksum mismatch)")

    def _shard(self, number: int) -> dict[str, np.ndarray]:
        if number not in self._cache:
            path = self.root / self.manifest["shards"][number]["file"]
            try:
                with np.load(path, allow_pickle=False) as archive:
                    self._cache[number] = {key: archive[key] for key in archive.files}
            except Exception as exc:  # noqa: BLE001 - decoding untrusted bytes: zip, zlib,
                # npy header and EOF errors all mean the same thing to the user
                raise DataError(f"dataset {self.root}: shard {path.name} is unreadable: "
                                f"{type(exc).__name__}: {one_line(exc)[:200]}") from None
        return self._cache[number]

    def indices(self, split: str | None = None) -> list[int]:
        return [i for i, s in enumerate(self.samples_meta) if split is None or s["split"] == split]

    def condition_matrix(self, indices: Sequence[int] | None = None) -> np.ndarray:
        indices = range(len(self)) if indices is None else indices
        rows = []
        try:
            for i in indices:
                entry = self.samples_meta[i]
                rows.append(self._shard(entry["shard"])["condition"][entry["index"]])
            return np.asarray(rows, dtype=np.float32).reshape(len(rows),
                                                              len(self.condition_fields))
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            raise self._mismatch(exc) from None

    def _mismatch(self, exc: Exception) -> DataError:
        return DataError(f"dataset {self.root}: a shard does not hold what the manifest says "
                         f"({type(exc).__name__}: {one_line(exc)[:200]})")

    def arrays(self, index: int) -> dict[str, np.ndarray]:
        """The grids of one sample as float32/bool arrays of shape R³ (TSDFs when present)."""
        try:
            return self._arrays(index)
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            raise self._mismatch(exc) from None

    def _arrays(self, index: int) -> dict[str, np.ndarray]:
        entry = self.samples_meta[index]
        shard = self._shard(entry["shard"])
        row = entry["index"]
        resolution = self.grid.resolution
        out = {
            "input": _unpack(shard["input_bits"][row], resolution),
            "target_binary": _unpack(shard["target_bits"][row], resolution),
            "undeformed_binary": _unpack(shard["undeformed_bits"][row], resolution),
            "target_fraction": shard["target_fraction"][row].astype(np.float32),
            "undeformed_fraction": shard["undeformed_fraction"][row].astype(np.float32),
            "condition": shard["condition"][row].astype(np.float32),
        }
        if "target_tsdf" in shard:
            out["target_tsdf"] = shard["target_tsdf"][row].astype(np.float32)
            out["undeformed_tsdf"] = shard["undeformed_tsdf"][row].astype(np.float32)
        return out

    def sample(self, index: int) -> Sample:
        entry = self.samples_meta[index]
        arrays = self.arrays(index)
        return Sample(
            name=entry["name"], split=entry["split"], input_occupancy=arrays["input"],
            target_fraction=arrays["target_fraction"], target_binary=arrays["target_binary"],
            undeformed_fraction=arrays["undeformed_fraction"],
            undeformed_binary=arrays["undeformed_binary"], condition=dict(entry["condition"]),
            target_tsdf=arrays.get("target_tsdf"), undeformed_tsdf=arrays.get("undeformed_tsdf"),
            meta=dict(entry["meta"]),
        )


def open_dataset(root: str | Path, expect_grid: GridSpec | None = None) -> Dataset:
    """Open a dataset, refusing one whose grid resolution differs from `expect_grid`."""
    dataset = Dataset(root)
    if expect_grid is not None and dataset.grid.resolution != expect_grid.resolution:
        raise DataError(
            f"dataset {root} has a {dataset.grid.resolution}³ grid, the model expects "
            f"{expect_grid.resolution}³"
        )
    return dataset
