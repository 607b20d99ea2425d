"""The generator checkpoint a robot loads: weights plus everything needed to use them.

`generator.pt` is a plain `torch.save` of a dict of tensors and one JSON string, so it loads with
`torch.load(weights_only=True)` (no pickled code runs). The JSON holds the model config, the
fitted condition encoder, the grid spec, the output kind and the raw condition fields, so a
prediction encodes its condition and reads its output exactly as training did.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from defonet import outputs
from defonet.data.conditions import ConditionEncoder
from defonet.data.dataset import ConditionField
from defonet.errors import ConfigError, UserError, one_line
from defonet.filekinds import require_kind
from defonet.geometry.grid import GridSpec
from defonet.models.calibration import Calibration
from defonet.models.generator import Generator, GeneratorSpec, count_parameters

FORMAT = "defonet-generator"
FORMAT_VERSION = 1
OUTPUT_KINDS = ("occupancy", "tsdf")
#: A TSDF voxel counts as occupied when its centre lies within half a voxel of the surface or
#: inside: for a face-aligned surface that is exactly the dataset's conservative "any overlap".
TSDF_OCCUPIED_BELOW_VOXELS = 0.5


def atomic_torch_save(obj: dict, path: str | Path) -> None:
    """`torch.save` to a temporary sibling renamed into place (`outputs.atomic_path`). The bytes
    are built in memory first: torch's zip writer turns a failed write (a full disk) into a
    RuntimeError about stream positions, a plain write raises the OSError that says so."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    outputs.write_bytes_atomic(path, buffer.getvalue())


def _to_plain(value):
    """OmegaConf containers and numpy scalars → JSON-able Python values."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(value, (DictConfig, ListConfig)):
            return OmegaConf.to_container(value, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    if isinstance(value, dict):
        return {str(k): _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def save_generator(
    path: str | Path,
    generator: Generator,
    *,
    model_cfg: dict,
    encoder: ConditionEncoder,
    grid: GridSpec,
    output_kind: str,
    condition_fields: Sequence[ConditionField],
    extra: dict | None = None,
    calibration: Calibration | None = None,
) -> Path:
    """Write `path` atomically (temp name, then rename). `calibration` (optional) is the
    conformal margin of the max-deflection readout (`models.calibration`)."""
    if output_kind not in OUTPUT_KINDS:
        raise ValueError(f"output_kind must be one of {OUTPUT_KINDS}, got {output_kind!r}")
    path = Path(path)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_cfg": _to_plain(model_cfg),
        "encoder": encoder.to_dict(),
        "grid": grid.to_dict(),
        "output_kind": output_kind,
        "condition_fields": [f.to_dict() for f in condition_fields],
        "condition_dim": encoder.dim,
        "n_parameters": count_parameters(generator),
        "extra": _to_plain(extra or {}),
        "calibration": None if calibration is None else calibration.to_dict(),
    }
    state = {k: v.detach().cpu().clone() for k, v in generator.state_dict().items()}
    atomic_torch_save({"meta_json": json.dumps(meta, allow_nan=True), "state_dict": state}, path)
    return path


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """One digest of a network's weights, independent of how or where they were saved: the
    tensors in sorted name order, each as name, dtype, shape and its raw bytes (the machine's
    byte order: little-endian on every platform torch ships for). Two trainings that end in the same weights give the same digest; pickling,
    file paths and the checkpoint's metadata play no part."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def generator_weights_sha256(path: str | Path) -> str:
    """`weights_sha256` of the generator stored in a `generator.pt`."""
    return weights_sha256(_read(Path(path))["state_dict"])


@dataclass
class LoadedGenerator:
    generator: Generator
    encoder: ConditionEncoder
    grid: GridSpec
    output_kind: str
    condition_fields: list[ConditionField]
    model_cfg: dict
    extra: dict = field(default_factory=dict)
    path: Path | None = None
    #: the conformal margin of the max-deflection readout; None = never calibrated
    calibration: Calibration | None = None

    @property
    def model_name(self) -> str:
        return str(self.model_cfg.get("name", "unknown"))

    @property
    def n_parameters(self) -> int:
        return count_parameters(self.generator)

    @property
    def readout_kind(self) -> str:
        """The `geometry.readout` kind that reads this model's primary output."""
        return "tsdf" if self.output_kind == "tsdf" else "fraction"

    def _check_input(self, input_occupancy: np.ndarray, raw_conditions: np.ndarray):
        grids = np.asarray(input_occupancy)
        if grids.ndim == 3:
            grids = grids[None]
        if grids.shape[1:] != self.grid.shape:
            raise UserError(
                f"input occupancy has shape {grids.shape[1:]}, the model expects {self.grid.shape}"
            )
        conditions = np.asarray(raw_conditions, dtype=np.float64)
        if conditions.ndim == 1:
            conditions = conditions[None]
        if conditions.shape[0] != grids.shape[0]:
            raise UserError(
                f"{grids.shape[0]} input grids but {conditions.shape[0]} condition rows"
            )
        return grids, conditions

    # inference_mode, not no_grad: no autograd bookkeeping at all (slim 64³: 11.4 -> 10.2 ms
    # on the AVX2 EPYC); the outputs leave as numpy arrays.
    @torch.inference_mode()
    def _forward(self, input_occupancy: np.ndarray, raw_conditions: np.ndarray,
                 heads: tuple[str, ...] | None = None) -> dict:
        grids, conditions = self._check_input(input_occupancy, raw_conditions)
        encoded = torch.from_numpy(self.encoder.encode(conditions))
        if self.generator.training:  # a walk over every module: 0.1 ms a call, once is enough
            self.generator.eval()
        return self.generator(torch.from_numpy(grids.astype(np.float32)), encoded, heads)

    def predict_all(self, input_occupancy: np.ndarray, raw_conditions: np.ndarray) -> dict:
        """Every head: `occupancy` probability and, with the TSDF head, `tsdf` (voxel units)."""
        out = self._forward(input_occupancy, raw_conditions)
        result = {"occupancy": torch.sigmoid(out["logits"]).numpy().astype(np.float32)}
        if "tsdf" in out:
            result["tsdf"] = out["tsdf"].numpy().astype(np.float32)
        return result

    def predict(self, input_occupancy: np.ndarray, raw_conditions: np.ndarray) -> np.ndarray:
        """The primary output (B, R, R, R): occupancy probability or TSDF in voxel units (the
        other head is not computed: for a TSDF model its channel of the 64³ level and its
        sigmoid were ~2.5 ms of a prediction)."""
        if self.output_kind == "tsdf":
            out = self._forward(input_occupancy, raw_conditions, ("tsdf",))
            return out["tsdf"].numpy().astype(np.float32, copy=False)
        out = self._forward(input_occupancy, raw_conditions, ("logits",))
        return torch.sigmoid(out["logits"]).numpy().astype(np.float32, copy=False)

    def occupancy(self, output: np.ndarray) -> np.ndarray:
        """Binary grid from a primary output (threshold 0.5, or TSDF below half a voxel)."""
        output = np.asarray(output)
        if self.output_kind == "tsdf":
            return output < TSDF_OCCUPIED_BELOW_VOXELS
        return output >= 0.5


def _read(path: Path) -> dict:
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    require_kind(path, ("zip", "pickle"), "checkpoint", "a PyTorch checkpoint (generator.pt)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, wrong file type, unsafe pickle ...
        raise UserError(f"checkpoint {path} is unreadable (truncated or not a generator.pt): "
                        f"{one_line(exc)[:160]}") from None
    if not isinstance(payload, dict) or "meta_json" not in payload or "state_dict" not in payload:
        raise UserError(f"checkpoint {path} is not a defonet generator checkpoint")
    try:
        meta = json.loads(payload["meta_json"])
    except (TypeError, ValueError) as exc:
        raise UserError(f"checkpoint {path} has a malformed header: {exc}") from None
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise UserError(
            f"checkpoint {path} has format {meta.get('format')!r} v{meta.get('format_version')!r}, "
            f"expected {FORMAT!r} v{FORMAT_VERSION}"
        )
    return {"meta": meta, "state_dict": payload["state_dict"]}


def load_generator(
    path: str | Path,
    expect_model: str | None = None,
    expect_grid: GridSpec | None = None,
) -> LoadedGenerator:
    """Load `generator.pt`; refuse another model name or grid with a one-line `UserError`."""
    path = Path(path)
    payload = _read(path)
    try:
        return _build(path, payload, expect_model, expect_grid)
    except UserError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise UserError(f"checkpoint {path} has a malformed header ({type(exc).__name__}: "
                        f"{one_line(exc)[:160]})") from None


#: Generator keys added after format v1 was fixed, with the value a checkpoint written before
#: the key existed was trained with (the feature did not exist then). Not config defaults:
#: conf/model/*.yaml sets every key for new trainings.
LEGACY_GENERATOR_KEYS = {"downsampling": "strided", "tsdf_head": True, "truncation_voxels": 3.0,
                         "negative_slope": 0.2, "decoder_condition": False,
                         "decoder_coordinates": False, "head_kernel": 4}


def _with_legacy_keys(model_cfg: dict) -> dict:
    generator = model_cfg.get("generator")
    if not isinstance(generator, dict):
        return model_cfg
    return {**model_cfg, "generator": {**LEGACY_GENERATOR_KEYS, **generator}}


def _build(path: Path, payload: dict, expect_model: str | None,
           expect_grid: GridSpec | None) -> LoadedGenerator:
    meta = payload["meta"]
    grid = GridSpec.from_dict(meta["grid"])
    model_cfg = meta["model_cfg"]
    name = str(model_cfg.get("name", "unknown"))
    if expect_model is not None and name != expect_model:
        raise UserError(f"checkpoint {path} holds model {name!r}, expected {expect_model!r}")
    if expect_grid is not None and not _same_grid(grid, expect_grid):
        raise UserError(
            f"checkpoint {path} was trained on grid {grid.to_dict()}, this needs "
            f"{expect_grid.to_dict()}"
        )
    encoder = ConditionEncoder.from_dict(meta["encoder"])
    try:
        spec = GeneratorSpec.from_config(_with_legacy_keys(model_cfg), int(meta["condition_dim"]))
        generator = Generator(spec)
        generator.load_state_dict(payload["state_dict"], strict=True)
    except ConfigError as exc:
        raise UserError(f"checkpoint {path}: its model description is invalid: {exc}") from None
    except (RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise UserError(
            f"checkpoint {path} does not fit its model description (other size?): "
            f"{one_line(exc)[:160]}"
        ) from None
    generator.eval()
    return LoadedGenerator(
        generator=generator,
        encoder=encoder,
        grid=grid,
        output_kind=str(meta["output_kind"]),
        condition_fields=[ConditionField.from_dict(f) for f in meta["condition_fields"]],
        model_cfg=model_cfg,
        extra=dict(meta.get("extra", {})),
        path=path,
        calibration=_calibration(path, meta.get("calibration")),
    )


def _calibration(path: Path, data) -> Calibration | None:
    if data is None:  # checkpoints from before calibration, or trained without one
        return None
    try:
        return Calibration.from_dict(data)
    except UserError as exc:
        raise UserError(f"checkpoint {path}: {exc}") from None


def save_calibrated(source: str | Path, out: str | Path, calibration: Calibration) -> Path:
    """Copy checkpoint `source` to `out` with `calibration` in its header (weights and every
    other field unchanged); `out` may be `source` itself (rewritten atomically)."""
    payload = _read(Path(source))
    meta = {**payload["meta"], "calibration": calibration.to_dict()}
    atomic_torch_save({"meta_json": json.dumps(meta, allow_nan=True),
                        "state_dict": payload["state_dict"]}, Path(out))
    return Path(out)


def _same_grid(a: GridSpec, b: GridSpec) -> bool:
    return (
        a.resolution == b.resolution
        and np.isclose(a.pitch_m, b.pitch_m, rtol=1e-6)
        and np.allclose(a.origin_m, b.origin_m, atol=1e-9 + 1e-6 * a.pitch_m)
    )
